"""Run pytest inside a real Blender and exit with pytest's exit code.

    blender --background --factory-startup --python tools/blender_pytest.py -- tests/blender [pytest args]

Blender ignores a script's exceptions for its own exit status, so the code
is passed on explicitly.  After flushing, ``os._exit`` ends the process
with pytest's code without running Blender's exit path (which can crash
or print errors on unregister and would then mask the test result).
The working directory becomes the repository root so pytest.ini applies.
``KEYPOSE_ADDON_MODE`` defaults to ``legacy`` here: a Blender binary older
than 4.2 only loads the add-on as a legacy add-on (tests/blender/conftest.py).
"""
import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> int:
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else ["tests/blender"]
    os.chdir(ROOT)
    import bpy

    if bpy.app.version < (4, 2, 0):
        os.environ.setdefault("KEYPOSE_ADDON_MODE", "legacy")
    try:
        import pytest
    except ImportError as exc:
        # Exit 77 = tier skipped (Makefile): a missing tool, not a failing test.
        print(f"SKIP: pytest is not importable in Blender {bpy.app.version_string} "
              f"({exc}); apt-get install python3-pytest python3-hypothesis", flush=True)
        return 77
    # No cache dir writes from a Blender run into the checkout; -p no:cacheprovider
    # also keeps two concurrent runs from racing on .pytest_cache.
    return int(pytest.main(["-p", "no:cacheprovider", *args]))


if __name__ == "__main__":
    try:
        code = main()
    except BaseException as exc:  # noqa: BLE001 - any failure must become a non-zero exit
        import traceback
        traceback.print_exc()
        code = exc.code if isinstance(exc, SystemExit) and isinstance(exc.code, int) else 3
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
