"""Blender test harness: the add-on is installed the way a user installs it.

Two modes, chosen once per session:

* ``extension`` (Blender 4.2+, the bpy venvs): the built zip for this platform
  (``dist/keypose_motion_graph-*-linux_x64.zip``, ``make build``) goes through
  ``bpy.ops.extensions.package_install_files`` into a throw-away user
  resource folder (``BLENDER_USER_RESOURCES``, set before bpy is imported, so
  nothing lands in ~/.config).  Blender installs the bundled wheels too.
  The add-on is ``bl_ext.user_default.keypose_motion_graph``.
* ``legacy`` (Blender < 4.2, e.g. Debian's 3.4 through tools/blender_pytest.py):
  ``keypose_addon/`` is copied to ``<tmp>/addons/keypose_addon`` with
  ``BLENDER_USER_SCRIPTS=<tmp>`` and enabled with ``addon_enable``.

``KEYPOSE_ADDON_MODE=legacy|extension`` forces a mode (legacy also works on
4.2+ and needs no zip); ``KEYPOSE_EXTENSION_ZIP`` points at another zip.

Fixtures: ``addon_module`` (the installed add-on package; import submodules
relative to ``addon_module.__name__``, not the repository's ``keypose_addon``,
which in extension mode is a different copy), ``addon_name``, ``addon_mode``,
``addon_root`` (folder the add-on was installed to), ``clean_scene`` (empty
home file, add-on still enabled), ``fight_dir`` (../shared/mocap/bandai_fight
or skip).
"""
from __future__ import annotations

import atexit
import importlib
import importlib.util
import os
import pathlib
import platform
import shutil
import sys
import tempfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
LEGACY_MODULE = "keypose_addon"

_TMP = pathlib.Path(tempfile.mkdtemp(prefix="keypose-blender-"))
atexit.register(shutil.rmtree, _TMP, True)

if "bpy" not in sys.modules:
    # bpy as a module reads its user folders when it is first imported.
    os.environ["BLENDER_USER_RESOURCES"] = str(_TMP / "resources")
import bpy  # noqa: E402


def _load_parent_conftest():
    # tests/conftest.py holds require_mocap(); load it under a private name
    # (both files are called conftest, so a plain import would be ambiguous).
    spec = importlib.util.spec_from_file_location("_keypose_tests_conftest", ROOT / "tests" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_PARENT = _load_parent_conftest()


def _manifest_id() -> str:
    text = (ROOT / "blender_manifest.toml").read_text()
    try:
        import tomllib
        return tomllib.loads(text)["id"]
    except ImportError:  # Python < 3.11 never runs the extension mode
        import re
        return re.search(r'^id\s*=\s*"([^"]+)"', text, re.M).group(1)


def _mode() -> str:
    forced = os.environ.get("KEYPOSE_ADDON_MODE", "").strip().lower()
    if forced in ("legacy", "extension"):
        return forced
    if forced:
        raise pytest.UsageError(f"KEYPOSE_ADDON_MODE must be 'legacy' or 'extension', not {forced!r}")
    return "extension" if bpy.app.version >= (4, 2, 0) else "legacy"


def _platform_tag() -> str:
    system = {"darwin": "macos", "win32": "windows"}.get(sys.platform, sys.platform.rstrip("0123456789"))
    machine = platform.machine().lower()
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(machine, machine)
    return f"{system}_{machine}"


def _extension_zip() -> pathlib.Path:
    override = os.environ.get("KEYPOSE_EXTENSION_ZIP")
    if override:
        return pathlib.Path(override).resolve()
    tag = _platform_tag()
    found = sorted((ROOT / "dist").glob(f"{_manifest_id()}-*-{tag}.zip"))
    if not found:
        raise pytest.UsageError(f"no extension zip for {tag} in {ROOT / 'dist'}: run `make build` first")
    return found[-1]


def _enabled(name: str) -> bool:
    return name in bpy.context.preferences.addons


def _enable(name: str) -> None:
    result = bpy.ops.preferences.addon_enable(module=name)
    if "FINISHED" not in result or not _enabled(name):
        raise RuntimeError(f"could not enable add-on {name!r} (addon_enable returned {result})")


def _install_extension():
    zip_path = _extension_zip()
    name = f"bl_ext.user_default.{_manifest_id()}"
    result = bpy.ops.extensions.package_install_files(
        repo="user_default", filepath=str(zip_path), enable_on_install=True)
    # The operator reports FINISHED even for a missing or broken file, so
    # the add-on list is the real check.
    if not _enabled(name):
        raise RuntimeError(f"installing {zip_path.name} did not enable {name} (operator returned {result}); "
                           f"enabled add-ons: {sorted(a.module for a in bpy.context.preferences.addons)}")
    root = pathlib.Path(bpy.utils.user_resource("EXTENSIONS")) / "user_default" / _manifest_id()
    return name, root, zip_path


def _install_legacy():
    scripts = _TMP / "scripts"
    target = scripts / "addons" / LEGACY_MODULE
    shutil.copytree(ROOT / LEGACY_MODULE, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    os.environ["BLENDER_USER_SCRIPTS"] = str(scripts)
    os.environ["BLENDER_USER_CONFIG"] = str(_TMP / "config")   # never touch the real preferences
    bpy.utils.refresh_script_paths()
    # pytest.ini puts the repository first on sys.path; the installed copy must win.
    addons_dir = str(scripts / "addons")
    if addons_dir in sys.path:
        sys.path.remove(addons_dir)
    sys.path.insert(0, addons_dir)
    for mod in [m for m in sys.modules if m == LEGACY_MODULE or m.startswith(LEGACY_MODULE + ".")]:
        del sys.modules[mod]
    _enable(LEGACY_MODULE)
    return LEGACY_MODULE, target, None


_INSTALL = {}


def _installed():
    if not _INSTALL:
        mode = _mode()
        name, root, source = _install_extension() if mode == "extension" else _install_legacy()
        module = importlib.import_module(name)
        where = pathlib.Path(module.__file__).resolve().parent
        if where != root.resolve():
            raise RuntimeError(f"{name} was imported from {where}, not from the installed copy in {root}")
        _INSTALL.update(mode=mode, name=name, root=root, module=module, source=source)
    return _INSTALL


def pytest_report_header(config):
    return (f"blender {bpy.app.version_string}, add-on mode {_mode()}, "
            f"user folders in {_TMP}")


@pytest.fixture(scope="session", autouse=True)
def _keypose_addon_installed():
    return _installed()


@pytest.fixture(scope="session")
def addon_mode(_keypose_addon_installed) -> str:
    return _keypose_addon_installed["mode"]


@pytest.fixture(scope="session")
def addon_name(_keypose_addon_installed) -> str:
    return _keypose_addon_installed["name"]


@pytest.fixture(scope="session")
def addon_root(_keypose_addon_installed) -> pathlib.Path:
    return _keypose_addon_installed["root"]


@pytest.fixture(scope="session")
def addon_module(_keypose_addon_installed):
    return _keypose_addon_installed["module"]


@pytest.fixture
def clean_scene(addon_name):
    """An empty scene with the add-on enabled; yields bpy.context.scene."""
    bpy.ops.wm.read_homefile(use_empty=True)
    if not _enabled(addon_name):
        _enable(addon_name)
    yield bpy.context.scene


@pytest.fixture(scope="session")
def fight_dir() -> pathlib.Path:
    return _PARENT.require_mocap(_PARENT.FIGHT)


def pytest_sessionfinish(session, exitstatus):
    """After a Rigify rig was generated, bpy as a module takes minutes to
    exit (idle, in its own teardown): end the process with pytest's status
    once everything is flushed and the throw-away folders are gone."""
    if "rigify" not in sys.modules:
        return

    def _exit():
        shutil.rmtree(_TMP, True)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(exitstatus))

    atexit.register(_exit)
