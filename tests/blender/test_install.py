"""The add-on installs, enables and brings a working scientific stack, in every Blender."""
import ast
import importlib
import json
import os
import pathlib
import shutil
import subprocess
import sys

import bpy
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_blends" / "fighter.blend"

# What the zip bundles for each Python that Blender ships (tools/fetch_wheels.py):
# Blender 4.2 - 5.0 run Python 3.11, Blender 5.1+ Python 3.13.
PINS = {
    (3, 11): {"scipy": "1.15.3", "scikit_learn": "1.7.2", "joblib": "1.5.2", "threadpoolctl": "3.6.0"},
    (3, 13): {"scipy": "1.16.3", "scikit_learn": "1.7.2", "joblib": "1.5.2", "threadpoolctl": "3.6.0"},
}


def blenders_numpy_line():
    """The NumPy series each Blender line ships (and its bpy wheel pulls)."""
    if bpy.app.version < (4, 4, 0):
        return ("1.24.",)
    if bpy.app.version < (5, 1, 0):
        return ("1.26.",)
    return ("2.",)


def test_addon_is_enabled_from_installed_copy(addon_module, addon_name, addon_root, addon_mode):
    assert addon_name in bpy.context.preferences.addons
    here = pathlib.Path(addon_module.__file__).resolve()
    assert here.parent == addon_root.resolve()
    repo = pathlib.Path(__file__).resolve().parents[2]
    assert repo not in here.parents, "tests must run against the installed add-on, not the checkout"
    # The same package keeps bl_info for Blender 3.4-4.1, where it is a legacy
    # add-on (Blender 4.2+ drops it from an extension's module, so read the source).
    tree = ast.parse(here.read_text())
    bl_info = next(ast.literal_eval(node.value) for node in tree.body
                   if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "bl_info")
    assert bl_info["name"] == "KeyPose Motion Graph"
    assert tuple(bl_info["blender"]) <= (3, 4, 0)
    if addon_mode == "extension":
        assert addon_name == "bl_ext.user_default.keypose_motion_graph"


def test_core_runs_inside_blender(addon_module):
    """The installed core imports and computes with scipy/sklearn inside Blender."""
    database = importlib.import_module(addon_module.__name__ + ".core.database")
    bvh = importlib.import_module(addon_module.__name__ + ".core.bvh")
    assert issubclass(bvh.BVHError, ValueError)
    skeleton = database.Skeleton(names=("hips", "knee", "foot"), parents=(-1, 0, 1),
                                 offsets=((0, 0, 1.0), (0, 0, -0.5), (0, 0, -0.5)))
    # knee bent 90 degrees about X: the shin (pointing -Z) swings to +Y
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (1, 3, 1))
    quat[0, 1] = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]
    pos = database.forward_kinematics(skeleton, quat)
    np.testing.assert_allclose(pos[0, 2], [0.0, 0.5, 0.5], atol=1e-12)

    import scipy.sparse.csgraph as csgraph
    import scipy.sparse as sparse
    graph = sparse.csr_matrix(np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]]))
    n, labels = csgraph.connected_components(graph, directed=True, connection="strong")
    assert n == 1
    # the map's own MDS call (sklearn.manifold.MDS, whose arguments differ across versions)
    latent = importlib.import_module(addon_module.__name__ + ".core.latent")
    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 2.0]])
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    coords, _stress, _iters = latent.smacof_map(dist, seed=0)
    embedded = np.linalg.norm(coords[:, None] - coords[None], axis=-1)
    np.testing.assert_allclose(embedded, dist, atol=0.05)


def _extension_site_packages():
    base = pathlib.Path(bpy.utils.user_resource("EXTENSIONS")) / ".local"
    found = sorted(base.glob("lib/python*/site-packages"))
    assert found, f"Blender installed no wheels under {base}"
    return found[0]


def test_bundled_wheels_work_with_blenders_numpy(addon_mode):
    """Blender unpacked the zip's wheels; they import on Blender's own numpy."""
    if addon_mode != "extension":
        pytest.skip("legacy add-on: Blender 3.4 uses Debian's system scipy/scikit-learn, no wheels")
    site = _extension_site_packages()
    pins = PINS[sys.version_info[:2]]
    for dist, version in pins.items():
        assert (site / f"{dist}-{version}.dist-info").is_dir(), f"{dist} {version} not installed in {site}"
    assert not list(site.glob("numpy*")), "numpy must come from Blender, never from the add-on"
    # A fresh interpreter with the extension's site-packages first: the
    # scipy/sklearn that load are the bundled ones, numpy is Blender's pin.
    code = (
        "import sys, json; sys.path.insert(0, sys.argv[1]);"
        "import numpy, scipy, sklearn, scipy.spatial, sklearn.manifold;"
        "print(json.dumps({'numpy': numpy.__version__, 'scipy': scipy.__file__, 'sklearn': sklearn.__file__,"
        " 'versions': [scipy.__version__, sklearn.__version__]}))"
    )
    out = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True, text=True,
                         env={**os.environ, "PYTHONNOUSERSITE": "1"}, timeout=120)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert pathlib.Path(info["scipy"]).is_relative_to(site)
    assert pathlib.Path(info["sklearn"]).is_relative_to(site)
    assert info["versions"] == [pins["scipy"], pins["scikit_learn"]]
    assert info["numpy"] == np.__version__
    assert np.__version__.startswith(blenders_numpy_line())
    # the wheels of the other Python line were left in the zip, not installed
    assert len(list(site.glob("scipy-*.dist-info"))) == 1


def test_installed_cli_generates_on_the_sample(addon_module, tmp_path):
    """The installed add-on's own CLI entry: open the sample, stance -> kick."""
    cli = importlib.import_module(addon_module.__name__ + ".cli")
    report = tmp_path / "report.json"
    try:
        code = cli.main(["generate", "--blend", str(SAMPLE), "--from", "stance", "--to", "kick",
                         "--report", str(report), "--quiet"])
    finally:
        bpy.ops.wm.read_homefile(use_empty=True)
    assert code == 0
    motion = json.loads(report.read_text())["motions"][0]
    assert motion["from"].startswith("stance") and motion["to"].startswith("kick")
    assert motion["frames"] > 10


# Run in a fresh Blender: a shadowing package is put first on sys.path, the
# add-on is installed and enabled the user's way, and its CLI entry is called.
_SHADOWED = r"""
import json, os, sys
args = sys.argv[sys.argv.index("--") + 1:]
shadow, mode, source, sample = args[:4]
import bpy, addon_utils
sys.path.insert(0, shadow)
if mode == "extension":
    bpy.ops.extensions.package_install_files(repo="user_default", filepath=source, enable_on_install=True)
    name = "bl_ext.user_default.keypose_motion_graph"
else:
    name = "keypose_addon"
    addon_utils.enable(name, default_set=True)
import importlib
module = importlib.import_module(name)
code = importlib.import_module(name + ".cli").main(["build", "--blend", sample])
print("RESULT " + json.dumps({
    "enabled": name in bpy.context.preferences.addons,
    "message_panel": hasattr(bpy.types, "KEYPOSE_PT_dependencies"),
    "operators": hasattr(bpy.types, "KEYPOSE_OT_build_graph"),
    "main_panel": hasattr(bpy.types, "KEYPOSE_PT_main"),
    "cli_code": code,
}))
sys.stdout.flush()
os._exit(0)
"""


@pytest.mark.parametrize("package, body, expected", [
    ("scipy", "__version__ = '1.8.0'\n", "scipy 1.8.0 from {shadow} is not supported"),
    ("sklearn", "raise ImportError('DLL load failed while importing _openmp_helpers')\n",
     "scikit-learn cannot be imported from {shadow}"),
])
def test_a_wrong_package_in_front_gives_one_clear_line(package, body, expected, tmp_path, addon_mode,
                                                        _keypose_addon_installed):
    shadow = tmp_path / "other_addon_site"
    (shadow / package).mkdir(parents=True)
    (shadow / package / "__init__.py").write_text(body)
    script = tmp_path / "shadowed.py"
    script.write_text(_SHADOWED)
    env = {**os.environ, "PYTHONNOUSERSITE": "1"}
    if addon_mode == "extension":
        env["BLENDER_USER_RESOURCES"] = str(tmp_path / "resources")
        source = _keypose_addon_installed["source"]
    else:
        scripts = tmp_path / "scripts"
        shutil.copytree(ROOT / "keypose_addon", scripts / "addons" / "keypose_addon",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        env.update(BLENDER_USER_SCRIPTS=str(scripts), BLENDER_USER_CONFIG=str(tmp_path / "config"))
        source = scripts
    binary = getattr(bpy.app, "binary_path", "") or ""
    if binary and os.path.basename(binary).startswith("blender") and os.path.isfile(binary):
        cmd = [binary, "-b", "--factory-startup", "--python", str(script)]
    else:                              # bpy as a module
        cmd = [sys.executable, str(script)]
    cmd += ["--", str(shadow), addon_mode, str(source), str(SAMPLE)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    text = out.stdout + out.stderr
    assert "Traceback" not in text, text[-3000:]
    result = json.loads(next(line for line in out.stdout.splitlines() if line.startswith("RESULT "))[7:])
    # enabled with only the message panel: nothing half-registered
    assert result == {"enabled": True, "message_panel": True, "operators": False, "main_panel": False,
                      "cli_code": 2}, text[-3000:]
    want = expected.format(shadow=shadow)
    console = [line for line in out.stdout.splitlines() if line.startswith("KeyPose Motion Graph cannot start")]
    assert console and want in console[0], text[-3000:]
    cli_error = [line for line in out.stderr.splitlines() if line.startswith("keypose: error:")]
    assert len(cli_error) == 1 and want in cli_error[0] and "restart Blender" in cli_error[0], text[-3000:]


def test_cli_runs_as_a_script_outside_the_checkout(tmp_path):
    """`blender -b --python keypose_addon/cli.py -- ...` runs cli.py as a plain
    script (no package context); with bpy as a module, `python cli.py --` is
    the same path.  Run from another folder so nothing relies on the cwd."""
    binary = getattr(bpy.app, "binary_path", "") or ""
    if binary and os.path.basename(binary).startswith("blender") and os.path.isfile(binary):
        cmd = [binary, "-b", "--factory-startup", "--python", str(ROOT / "keypose_addon" / "cli.py")]
    else:
        cmd = [sys.executable, str(ROOT / "keypose_addon" / "cli.py")]
    report = tmp_path / "r.json"
    out = subprocess.run(cmd + ["--", "generate", "--blend", str(SAMPLE), "--from", "stance", "--to", "kick",
                                "--report", str(report), "--quiet"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    motion = json.loads(report.read_text())["motions"][0]
    assert motion["to"].startswith("kick") and motion["frames"] > 10
