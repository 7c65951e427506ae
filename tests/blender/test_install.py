"""The add-on installs, enables and brings a working scientific stack, in every Blender."""
import ast
import importlib
import json
import os
import pathlib
import subprocess
import sys

import bpy
import numpy as np
import pytest

PINS = {"scipy": "1.15.3", "scikit_learn": "1.7.2", "joblib": "1.5.2", "threadpoolctl": "3.6.0"}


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
    from sklearn.manifold import MDS
    graph = sparse.csr_matrix(np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]]))
    n, labels = csgraph.connected_components(graph, directed=True, connection="strong")
    assert n == 1
    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    coords = MDS(n_components=2, dissimilarity="precomputed", random_state=0, n_init=4).fit_transform(dist)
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
    for dist, version in PINS.items():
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
    assert info["versions"] == ["1.15.3", "1.7.2"]
    assert info["numpy"] == np.__version__
    assert np.__version__.startswith("1.24." if bpy.app.version < (4, 4, 0) else "1.26.")
