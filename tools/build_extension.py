#!/usr/bin/env python3
"""Build the Blender extension zips (one per platform) into dist/.

    python3 tools/build_extension.py [--bpy-python .venvs/bpy-4.5/bin/python]
                                     [--update-manifest] [--no-fetch]

The add-on package lives in ``keypose_addon/`` but an extension zip must have
the add-on at its top level, so the build copies ``keypose_addon/*``, the
top-level ``blender_manifest.toml`` and the bundled wheels into
``build/stage/`` and runs Blender's own ``blender_ext.py build
--split-platforms`` there, then ``blender_ext.py validate`` on every zip.
``blender_ext.py`` is found inside the bpy wheel of a project venv.

The manifest's ``wheels`` list must name exactly the wheels in build/wheels
(tools/fetch_wheels.py); ``--update-manifest`` rewrites it when the pins move.
"""
from __future__ import annotations

import argparse
import glob
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import fetch_wheels  # noqa: E402

MANIFEST = ROOT / "blender_manifest.toml"
ADDON = ROOT / "keypose_addon"
STAGE = ROOT / "build" / "stage"
WHEELS = ROOT / "build" / "wheels"
DIST = ROOT / "dist"
BPY_VENVS = ("bpy-4.5", "bpy-5.0", "bpy-4.2", "bpy-5.3", "bpy-5.2")


def find_blender_ext(bpy_python: str | None) -> tuple[str, str]:
    """(python, blender_ext.py) from the bpy wheel of a project venv."""
    candidates = [bpy_python] if bpy_python else [str(ROOT / ".venvs" / v / "bin" / "python") for v in BPY_VENVS]
    for python in candidates:
        if not python or not os.path.exists(python):
            continue
        out = subprocess.run([python, "-c", "import bpy, os; print(os.path.dirname(bpy.__file__))"],
                             capture_output=True, text=True)
        if out.returncode != 0:
            continue
        # After `import bpy` the name is Blender's own package
        # (.../bpy/<ver>/scripts/modules/bpy); the CLI sits beside it in
        # scripts/addons_core.  Walk up so either layout is found.
        here = pathlib.Path(out.stdout.strip().splitlines()[-1])
        for base in (here, *here.parents):
            found = sorted(glob.glob(str(base / "scripts" / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"))
                           + glob.glob(str(base / "*" / "scripts" / "addons_core" / "bl_pkg" / "cli"
                                           / "blender_ext.py")))
            if found:
                return python, found[-1]
    raise SystemExit("build_extension: no bpy venv with blender_ext.py found (tried "
                     + ", ".join(c for c in candidates if c) + "); run `make env` first")


def _validator(python: pathlib.Path):
    if not python.exists():
        return None
    try:
        return find_blender_ext(str(python))
    except SystemExit:
        return None


def _blender_line(blender_ext: str) -> str:
    """'.../bpy/5.3/scripts/addons_core/...' -> 'Blender 5.3'."""
    parts = pathlib.Path(blender_ext).parts
    return "Blender " + parts[parts.index("scripts") - 1] if "scripts" in parts else blender_ext


def wheel_list() -> list[str]:
    names = sorted({p.name for p in WHEELS.glob("*/*.whl")})
    if not names:
        raise SystemExit(f"build_extension: no wheels in {WHEELS}; run tools/fetch_wheels.py")
    bad = [n for n in names if n.lower().startswith("numpy-")]
    if bad:
        raise SystemExit(f"build_extension: numpy must never be bundled ({bad})")
    return [f"./wheels/{n}" for n in names]


_WHEELS_RE = re.compile(r"^wheels\s*=\s*\[.*?\]\s*$", re.S | re.M)


def manifest_with_wheels(text: str, wheels: list[str]) -> str:
    block = "wheels = [\n" + "".join(f'  "{w}",\n' for w in wheels) + "]"
    if not _WHEELS_RE.search(text):
        raise SystemExit(f"build_extension: {MANIFEST.name} has no `wheels = [...]` list")
    return _WHEELS_RE.sub(block, text, count=1)


def stage(wheels: list[str], update_manifest: bool) -> None:
    text = MANIFEST.read_text()
    declared = tomllib.loads(text).get("wheels", [])
    if declared != wheels:
        if update_manifest:
            MANIFEST.write_text(manifest_with_wheels(text, wheels))
            print(f"build_extension: updated the wheels list of {MANIFEST.name}")
        else:
            raise SystemExit(
                f"build_extension: {MANIFEST.name} lists other wheels than build/wheels holds\n"
                f"  manifest:    {declared}\n  build/wheels: {wheels}\n"
                "rerun with --update-manifest (python3 tools/build_extension.py --update-manifest) and commit")
    if STAGE.exists():
        shutil.rmtree(STAGE)
    shutil.copytree(ADDON, STAGE, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*"))
    shutil.copy2(MANIFEST, STAGE / MANIFEST.name)
    (STAGE / "wheels").mkdir()
    for whl in sorted(WHEELS.glob("*/*.whl")):
        target = STAGE / "wheels" / whl.name
        if not target.exists():
            shutil.copy2(whl, target)


def check_zip(path: pathlib.Path, platform: str, manifest: dict) -> None:
    """The zip has the add-on at its top level and only its platform's wheels."""
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        generated = tomllib.loads(zf.read("blender_manifest.toml").decode()).get("build", {}).get("generated", {})
    problems = []
    if "__init__.py" not in names:
        problems.append("no top-level __init__.py")
    if not any(n.startswith("core/") for n in names):
        problems.append("no core/ package")
    if any("__pycache__" in n or n.endswith(".pyc") for n in names):
        problems.append("contains __pycache__/.pyc")
    wheels = sorted(os.path.basename(n) for n in names if n.startswith("wheels/"))
    for lib in ("joblib", "threadpoolctl"):
        if not any(w.startswith(lib + "-") for w in wheels):
            problems.append(f"no {lib} wheel")
    # every Blender line's Python needs its own compiled scipy / scikit-learn
    for python, pins in fetch_wheels.PINNED.items():
        abi = "cp" + python.replace(".", "")
        for pin in pins:
            stem = pin.split("==")[0].replace("-", "_") + "-" + pin.split("==")[1] + "-" + abi + "-"
            if not any(w.startswith(stem) for w in wheels):
                problems.append(f"no {pin} wheel for Python {python}")
    declared = sorted({w.split("-")[2] for w in wheels if w.split("-")[2].startswith("cp")})
    if declared != sorted("cp" + p.replace(".", "") for p in fetch_wheels.PINNED):
        problems.append(f"compiled wheels for {declared}, expected one set per Python in {sorted(fetch_wheels.PINNED)}")
    if any(w.startswith("numpy-") for w in wheels):
        problems.append("bundles numpy")
    if generated.get("platforms") != [platform]:
        problems.append(f"generated platforms {generated.get('platforms')} != [{platform!r}]")
    if problems:
        raise SystemExit(f"build_extension: {path.name}: " + "; ".join(problems))
    print(f"  {path.name}: {len(names)} files, {len(wheels)} wheels, {path.stat().st_size / 1e6:.1f} MB")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bpy-python", help="python of a venv with bpy (default: .venvs/bpy-4.5, -5.0, -4.2)")
    parser.add_argument("--update-manifest", action="store_true",
                        help="rewrite the manifest's wheels list from build/wheels")
    parser.add_argument("--no-fetch", action="store_true", help="do not run tools/fetch_wheels.py first")
    args = parser.parse_args(argv)

    if not args.no_fetch:
        fetch_wheels.main([])
    python, blender_ext = find_blender_ext(args.bpy_python)
    wheels = wheel_list()
    stage(wheels, args.update_manifest)
    manifest = tomllib.loads(MANIFEST.read_text())

    DIST.mkdir(exist_ok=True)
    prefix = f"{manifest['id']}-{manifest['version']}"
    for old in DIST.glob(f"{manifest['id']}-*.zip"):
        old.unlink()
    subprocess.run([python, blender_ext, "build", "--split-platforms",
                    "--source-dir", str(STAGE), "--output-dir", str(DIST)], check=True)
    # Each Blender line validates with its own rules: check with every
    # validator the project venvs hold (one per Python line at least).
    validators = [(python, blender_ext)] + [
        found for found in (_validator(ROOT / ".venvs" / v / "bin" / "python") for v in BPY_VENVS)
        if found and found[1] != blender_ext]
    print("build_extension: validating with " + ", ".join(_blender_line(v[1]) for v in validators))
    for platform in manifest["platforms"]:
        path = DIST / f"{prefix}-{platform.replace('-', '_')}.zip"
        if not path.exists():
            raise SystemExit(f"build_extension: blender_ext.py did not write {path}")
        for check_python, check_ext in validators:
            subprocess.run([check_python, check_ext, "validate", str(path)], check=True, stdout=subprocess.DEVNULL)
        check_zip(path, platform, manifest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
