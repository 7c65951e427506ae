"""The CLI on bad input: every bad input is one `keypose: error: ...` line on
stderr with exit code 2 (no traceback), and the input .blend is never changed.

Most cases call ``cli.main(argv)`` in-process (fast); one runs the real
command line with non-ASCII paths.  The input is a small synthetic scene
(_scene_guard.make_walker) saved under a folder with spaces and non-ASCII
characters.
"""
import contextlib
import hashlib
import importlib
import io
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import _scene_guard as guard  # noqa: E402
from test_cli import error_lines, run_cli  # noqa: E402
from test_compat import TINY_BVH  # noqa: E402


@pytest.fixture(scope="module")
def files(tmp_path_factory, addon_module):
    compat = importlib.import_module(addon_module.__name__ + ".compat")
    root = tmp_path_factory.mktemp("cli") / "dir with space ü 漢字"
    root.mkdir()
    bpy.ops.wm.read_homefile(use_empty=True)
    rng = np.random.default_rng(1)
    guard.make_walker(compat, values_hook=lambda b, c, v: v + rng.normal(scale=0.05, size=v.shape),
                      markers=guard.DEFAULT_MARKERS + ((0, 118, "kick.090"),))
    blend = root / "walk ü.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    one_type = root / "one type.blend"
    for m in list(bpy.context.scene.timeline_markers):
        if not m.name.startswith("punch"):
            bpy.context.scene.timeline_markers.remove(m)
    bpy.ops.wm.save_as_mainfile(filepath=str(one_type))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    bpy.context.scene.collection.objects.link(bpy.data.objects["Cube"])
    no_arm = root / "no armature.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(no_arm))
    (root / "not a blend.blend").write_text("hello")
    (root / "empty ü").mkdir()
    (root / "bad").mkdir()
    (root / "bad" / "x ü.bvh").write_text("HIERARCHY\nROOT")
    (root / "diff").mkdir()
    (root / "diff" / "a.bvh").write_text(TINY_BVH)
    (root / "diff" / "b.bvh").write_text(TINY_BVH.replace("Spine", "Chest"))
    (root / "ok ü").mkdir()
    (root / "ok ü" / "take ü.bvh").write_text(TINY_BVH)
    (root / "kp.json").write_text("{not json")
    (root / "kp list.json").write_text("[1, 2]")
    return {"root": root, "blend": blend, "one_type": one_type, "no_arm": no_arm}


@pytest.fixture(scope="module")
def cli(addon_module):
    return importlib.import_module(addon_module.__name__ + ".cli")


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def call(cli, *argv):
    """cli.main in-process: (exit code, stdout, stderr); a traceback fails the test."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def one_error(cli, *argv, match):
    import re
    code, out, err = call(cli, *argv)
    lines = [line for line in err.splitlines() if line.startswith("keypose:")]
    assert code == 2, (code, out[-500:], err[-2000:])
    assert len(lines) == 1, err
    assert "Traceback" not in err + out
    assert re.search(match, lines[0]), lines[0]
    return lines[0]


GEN = ("generate", "--from", "punch", "--to", "guard")


@pytest.mark.parametrize("extra, match", [
    (("--threshold", "1e-9"), r"no transitions under threshold 1e-09 .*a threshold of [0-9.e-]+ or more"),
    (("--threshold", "-1"), r"--threshold must be a positive number \(m\^2 per weighted point\), not -1\.0"),
    (("--threshold", "nan"), r"--threshold must be a positive number .*not nan"),
    (("--threshold", "inf"), r"--threshold must be a positive number .*not inf"),
    (("--threshold", "abc"), r"argument --threshold: invalid float value: 'abc'"),
    (("--window", "0"), r"--window must be 2 to 60 frames, not 0"),
    (("--window", "1000"), r"--window must be 2 to 60 frames, not 1000"),
    (("--frames", "-5"), r"frames must be a whole number >= 2 .* not -5"),
    (("--frames", "1"), r"frames must be a whole number >= 2"),
    (("--frames", "abc"), r"argument --frames: invalid int value: 'abc'"),
    (("--frames", "100000"), r"100000 frames for one segment is more than the 20000 .*split the request"),
    (("--armature", "Nope"), r"--armature: no armature object named 'Nope'"),
    (("--via", "uppercut"), r"Unknown key pose 'uppercut': not a marker name nor a type \(types: guard, kick, "
                            r"punch\)"),
    (("--keyposes", "x.json"), r"--keyposes needs --bvh-dir"),
], ids=lambda v: "_".join(v) if isinstance(v, tuple) else None)
def test_generate_bad_options(cli, files, extra, match):
    before = digest(files["blend"])
    one_error(cli, *GEN, "--blend", files["blend"], *extra, match=match)
    assert digest(files["blend"]) == before


def test_lost_key_pose_names_a_replacement(cli, files):
    one_error(cli, "generate", "--blend", files["blend"], "--from", "kick.090", "--to", "guard",
              match=r"key pose 'kick.090' is not on the graph after pruning; .*\(e.g. 'kick', same type")


@pytest.mark.parametrize("which, argv, match", [
    ("not_blend", ("--blend", "{root}/not a blend.blend"), r"--blend: cannot open .*not a blend\.blend: "),
    ("missing", ("--blend", "{root}/nope ü.blend"), r"--blend: no such file: .*nope ü\.blend"),
    ("no_armature", ("--blend", "{root}/no armature.blend"), r"no armature with actions in the scene"),
    ("empty_dir", ("--bvh-dir", "{root}/empty ü"), r"No \.bvh files in folder .*empty ü"),
    ("missing_dir", ("--bvh-dir", "{root}/gone"), r"No such file or folder: .*gone"),
    ("malformed", ("--bvh-dir", "{root}/bad"), r"x ü\.bvh: unexpected end of file"),
    ("malformed_scaled", ("--bvh-dir", "{root}/bad", "--scale", "0.01"), r"x ü\.bvh: unexpected end of file"),
    ("skeleton", ("--bvh-dir", "{root}/diff"), r"b\.bvh: bones differ from a\.bvh \(missing Spine; extra Chest\)"),
    ("bad_json", ("--bvh-dir", "{root}/ok ü", "--keyposes", "{root}/kp.json"), r"Cannot read key poses from .*kp\.json"),
    ("no_json", ("--bvh-dir", "{root}/ok ü", "--keyposes", "{root}/none.json"), r"--keyposes: no such file: .*none\.json"),
    ("json_list", ("--bvh-dir", "{root}/ok ü", "--keyposes", "{root}/kp list.json"), r"kp list\.json: expected \{file name"),
    ("scale_text", ("--bvh-dir", "{root}/ok ü", "--scale", "abc"), r"--scale must be 'auto' or a number, not 'abc'"),
    ("scale_zero", ("--bvh-dir", "{root}/ok ü", "--scale", "0"), r"scale must be positive, not 0"),
    ("keyposes_alone", ("--keyposes", "{root}/kp.json", "--blend", "{root}/walk ü.blend"), r"--keyposes needs --bvh-dir"),
])
def test_build_bad_inputs(cli, files, which, argv, match):
    argv = [a.format(root=files["root"]) for a in argv]
    one_error(cli, "build", *argv, match=match)


def test_generate_usage_errors(cli, files):
    b = files["blend"]
    one_error(cli, "generate", "--blend", b, match=r"generate needs --from and --to \(or --all-pairs\)")
    one_error(cli, "generate", "--blend", b, "--from", "punch", match=r"generate needs --from and --to")
    one_error(cli, "generate", "--blend", b, "--all-pairs", "--from", "x", match=r"--all-pairs takes no --from")
    one_error(cli, "generate", "--blend", files["one_type"], "--all-pairs",
              match=r"--all-pairs needs at least two key-pose types, found \['punch'\]")
    one_error(cli, "import-bvh", match=r"import-bvh needs BVH files or --bvh-dir")
    one_error(cli, "frobnicate", match=r"invalid choice: 'frobnicate'")


def test_outputs_into_bad_places(cli, files, tmp_path):
    b = files["blend"]
    # a report path that is a folder
    one_error(cli, *GEN, "--blend", b, "--report", tmp_path, match=r"Is a directory")
    # missing folders are created for --out, --report, --bvh
    out = tmp_path / "new ü" / "deeper" / "out.blend"
    report = tmp_path / "new ü" / "r 漢.json"
    code, _out, err = call(cli, *GEN, "--blend", b, "--out", out, "--report", report)
    assert code == 0, err
    assert out.stat().st_size > 0 and json.loads(report.read_text(encoding="utf-8"))["motions"]


def test_success_keeps_the_input_blend_and_its_sources(cli, files, tmp_path, addon_module):
    compat = importlib.import_module(addon_module.__name__ + ".compat")
    before = digest(files["blend"])
    bpy.ops.wm.open_mainfile(filepath=str(files["blend"]))
    sums = guard.scene_checksum(compat)
    out = tmp_path / "o ü.blend"
    code, _o, err = call(cli, *GEN, "--blend", files["blend"], "--out", out)
    assert code == 0, err
    assert digest(files["blend"]) == before
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert guard.scene_checksum(compat) == sums
    assert len([a for a in bpy.data.actions if guard.is_generated(a)]) == 1


def test_real_command_line_with_non_ascii_paths(files, tmp_path):
    out = tmp_path / "résultat 漢" / "o.blend"
    proc = run_cli(*GEN, "--blend", files["blend"], "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.is_file()
    proc = run_cli("build", "--bvh-dir", files["root"] / "bad")
    assert proc.returncode == 2
    lines = error_lines(proc)
    assert len(lines) == 1 and "x ü.bvh: unexpected end of file" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
