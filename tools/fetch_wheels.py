#!/usr/bin/env python3
"""Download the wheels the extension bundles, one folder per Blender platform.

    python3 tools/fetch_wheels.py [--dest build/wheels] [--platform linux-x64 ...]

Blender (4.2+) ships numpy itself, so numpy is NEVER bundled.  One zip per
platform serves every Blender line: it carries wheels for both Pythons that
Blender ships, and Blender installs only the ones matching its own Python
(and derives the extension's supported Pythons from the wheel names):

* CPython 3.11 (Blender 4.2 - 5.0, NumPy 1.24 - 1.26): scipy 1.15.3 and
  scikit-learn 1.7.2, the newest releases that still accept NumPy 1.24
  (scipy 1.16 needs NumPy >= 1.25.2).
* CPython 3.13 (Blender 5.1+, NumPy 2.x): scipy 1.16.3 (NumPy >= 1.25.2,
  < 2.6: covers the 2.5 that bpy 5.3 pulls; 1.15.3 warns from NumPy 2.5 on)
  and scikit-learn 1.7.2.  Newer scipy cp313 wheels are tagged for glibc
  2.27/2.28 only; 1.16.3 still has a manylinux2014 (glibc 2.17) build.

Their pure-Python dependencies are pinned with them.  Each download is
``pip download --only-binary=:all: --no-deps`` for one CPython and one wheel
platform tag.  A wheel already present is not fetched again, so reruns are
instant.
"""
from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Python line -> compiled pins (keep tools/setup_env.sh's venvs on the same pins).
PINNED = {
    "3.11": ("scipy==1.15.3", "scikit-learn==1.7.2"),
    "3.13": ("scipy==1.16.3", "scikit-learn==1.7.2"),
}
PURE = ("joblib==1.5.2", "threadpoolctl==3.6.0")   # py3-none-any, same file on every platform

# Blender platform -> the wheel platform tag pip matches against.  pip 23
# accepts older macOS tags for a newer one (macosx_12_0 takes macosx_10_13)
# but does not widen a manylinux tag, so Linux names the manylinux2014 tag
# the pinned wheels carry (glibc 2.17, below Blender's own 2.28 floor).  On
# macOS arm64 scipy has no wheel below macOS 12.
PLATFORMS = {
    "linux-x64": "manylinux_2_17_x86_64",
    "windows-x64": "win_amd64",
    "macos-arm64": "macosx_12_0_arm64",
    "macos-x64": "macosx_12_0_x86_64",
}


def _have(dest: pathlib.Path, requirement: str, python: str | None) -> bool:
    name, version = requirement.split("==")
    stem = name.replace("-", "_")
    abi = f"cp{python.replace('.', '')}-" if python else ""
    return any(dest.glob(f"{stem}-{version}-{abi}*.whl"))


def download(requirements, dest: pathlib.Path, platform_tag: str | None, python: str | None) -> None:
    """``python`` None: pure wheels (py3-none-any), fetched once for every Python."""
    missing = [r for r in requirements if not _have(dest, r, python)]
    if not missing:
        return
    dest.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:", "--no-deps",
           "--python-version", python or min(PINNED), "--implementation", "cp", "--dest", str(dest)]
    if platform_tag:
        cmd += ["--platform", platform_tag]
    cmd += missing
    print("fetch_wheels:", " ".join(missing), "->", dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest)
    subprocess.run(cmd, check=True)
    still = [r for r in missing if not _have(dest, r, python)]
    if still:
        raise SystemExit(f"fetch_wheels: pip did not produce wheels for {', '.join(still)} in {dest}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dest", type=pathlib.Path, default=ROOT / "build" / "wheels")
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                        help="Blender platform(s) to fetch (default: all)")
    args = parser.parse_args(argv)
    dest = args.dest.resolve()
    for platform in args.platform or list(PLATFORMS):
        folder = dest / platform
        for python, pins in PINNED.items():
            download(pins, folder, PLATFORMS[platform], python)
        download(PURE, folder, None, None)
        if any(folder.glob("numpy-*.whl")):
            raise SystemExit(f"fetch_wheels: numpy must never be bundled, found one in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
