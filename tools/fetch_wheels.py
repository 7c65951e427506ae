#!/usr/bin/env python3
"""Download the wheels the extension bundles, one folder per Blender platform.

    python3 tools/fetch_wheels.py [--dest build/wheels] [--platform linux-x64 ...]

Blender (4.2+) ships numpy itself, so numpy is NEVER bundled; scipy and
scikit-learn are pinned to the newest releases that still run on Blender
4.2's numpy 1.24, and their pure-Python dependencies are pinned with them.
Each download is ``pip download --only-binary=:all: --no-deps`` for CPython
3.11 (the Python of Blender 4.2 - 5.0) and one wheel platform tag.  A wheel
already present is not fetched again, so reruns are instant.
"""
from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

PINNED = ("scipy==1.15.3", "scikit-learn==1.7.2")
PURE = ("joblib==1.5.2", "threadpoolctl==3.6.0")   # py3-none-any, same file on every platform

# Blender platform -> the wheel platform tag pip matches against.  pip 23
# accepts older macOS tags for a newer one (macosx_12_0 takes macosx_10_13)
# but does not widen a manylinux tag, so Linux names the manylinux2014 tag
# the pinned wheels carry (glibc 2.17, below Blender's own 2.28 floor).  On
# macOS arm64 scipy 1.15 has no wheel below macOS 12.
PLATFORMS = {
    "linux-x64": "manylinux_2_17_x86_64",
    "windows-x64": "win_amd64",
    "macos-arm64": "macosx_12_0_arm64",
    "macos-x64": "macosx_12_0_x86_64",
}
PYTHON_VERSION = "3.11"


def _have(dest: pathlib.Path, requirement: str) -> bool:
    name, version = requirement.split("==")
    stem = name.replace("-", "_")
    return any(dest.glob(f"{stem}-{version}-*.whl"))


def download(requirements, dest: pathlib.Path, platform_tag: str | None) -> None:
    missing = [r for r in requirements if not _have(dest, r)]
    if not missing:
        return
    dest.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:", "--no-deps",
           "--python-version", PYTHON_VERSION, "--implementation", "cp", "--dest", str(dest)]
    if platform_tag:
        cmd += ["--platform", platform_tag]
    cmd += missing
    print("fetch_wheels:", " ".join(missing), "->", dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest)
    subprocess.run(cmd, check=True)
    still = [r for r in missing if not _have(dest, r)]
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
        download(PINNED, folder, PLATFORMS[platform])
        download(PURE, folder, None)
        if any(folder.glob("numpy-*.whl")):
            raise SystemExit(f"fetch_wheels: numpy must never be bundled, found one in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
