"""The headless CLI, run the way a user runs it: `python -m keypose_addon.cli`
with bpy as a module, `blender -b --python keypose_addon/cli.py --` with a
Blender binary (Debian's 3.4)."""
import json
import os
import pathlib
import subprocess
import sys
import time

import pytest

bpy = pytest.importorskip("bpy")

ROOT = pathlib.Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_blends" / "fighter.blend"


def cli_command():
    binary = getattr(bpy.app, "binary_path", "") or ""
    if binary and os.path.basename(binary).startswith("blender") and os.path.isfile(binary):
        return [binary, "-b", "--factory-startup", "--python", str(ROOT / "keypose_addon" / "cli.py"), "--"]
    return [sys.executable, "-m", "keypose_addon.cli"]


def run_cli(*args, timeout=300):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    t = time.perf_counter()
    proc = subprocess.run(cli_command() + [str(a) for a in args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    proc.seconds = time.perf_counter() - t
    return proc


def error_lines(proc):
    return [line for line in proc.stderr.splitlines() if line.startswith("keypose:")]


def test_help_lists_the_commands():
    proc = run_cli("--help")
    assert proc.returncode == 0, proc.stderr
    for word in ("import-bvh", "build", "generate", "demo", "--all-pairs"):
        assert word in proc.stdout


@pytest.mark.parametrize("args, message", [
    (("generate", "--bvh-dir", "/nonexistent/folder", "--from", "a", "--to", "b"), "No such file or folder"),
    (("generate", "--blend", "/nonexistent.blend", "--from", "a", "--to", "b"), "no such file"),
    (("frobnicate",), "invalid choice"),
    (("generate", "--blend", SAMPLE, "--from", "stance"), "needs --from and --to"),
    (("generate", "--blend", SAMPLE, "--from", "stance", "--to", "uppercut"), "Unknown key pose 'uppercut'"),
    (("generate", "--blend", SAMPLE, "--from", "stance", "--to", "kick", "--transition-cost", "-3"),
     "transition cost must be 0 or more frames"),
])
def test_bad_input_is_one_line_and_nonzero(args, message):
    proc = run_cli(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = error_lines(proc)
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout


def test_generate_on_the_sample_writes_blend_bvh_report_and_map(tmp_path):
    out, bvh, report, png = (tmp_path / n for n in ("out.blend", "out.bvh", "r.json", "map.png"))
    proc = run_cli("generate", "--blend", SAMPLE, "--from", "stance", "--via", "punch", "--to", "guard",
                   "--out", out, "--bvh", bvh, "--report", report, "--map", png, "--transition-cost", "6",
                   "--no-foot-lock", "--blend-mode", "crossfade")
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(report.read_text())
    (motion,) = data["motions"]
    assert (motion["from"], motion["via"], motion["to"]) == ("stance", ["punch"], "guard")
    assert motion["transition_cost"] == 6.0
    assert motion["foot_lock"] is False and motion["blend_mode"] == "crossfade"
    assert motion["frames"] > 10 and motion["segments"]
    for key in ("frames", "frames_kept", "nodes", "edges", "transitions", "key_poses", "key_poses_reachable",
                "threshold", "window"):
        assert key in data["graph"]
    assert set(data["timings_s"]) >= {"read", "distance", "graph", "map", "search", "synthesis", "write"}
    assert data["map"]["points"] == data["graph"]["key_poses"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = bvh.read_text()
    assert text.startswith("HIERARCHY") and f"Frames: {motion['frames']}" in text
    # the saved file has the result, sources untouched
    bpy.ops.wm.open_mainfile(filepath=str(out))
    results = [a for a in bpy.data.actions if "keypose_report" in a.keys()]
    assert [a.name for a in results] == [motion["action"]]
    assert json.loads(results[0]["keypose_report"])["frames"] == motion["frames"]


def test_all_pairs_on_the_fight_set(fight_dir, tmp_path):
    report = tmp_path / "r.json"
    proc = run_cli("generate", "--bvh-dir", fight_dir, "--keyposes", fight_dir / "keyposes.json", "--all-pairs",
                   "--report", report, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(report.read_text())
    motions = data["motions"]
    assert len(motions) == 56 and not [m for m in motions if "error" in m]
    types = data["graph"]["types"]
    assert len(types) == 8
    pairs = {(m["from"].split(".")[0], m["to"].split(".")[0]) for m in motions}
    assert pairs == {(a, b) for a in types for b in types if a != b}
    for m in motions:
        assert m["frames"] >= 2 and m["segments"]
        assert set(m) >= {"from", "to", "via", "frames", "segments", "key_poses_passed", "unspecified_types",
                          "transitions", "max_joint_jump_m", "foot_skate_m_s"}
        # the defaults: feet locked, inertialized blends, the measured transition cost
        assert m["foot_lock"] is True and m["blend_mode"] == "inertialize" and m["transition_cost"] == 20.0
    skate = sum(m["quality_vs_source"]["foot_skate_m_s"][0] for m in motions) / len(motions)
    source = motions[0]["quality_vs_source"]["foot_skate_m_s"][1]
    assert skate <= min(source, 0.325 / 2)
    assert data["import"] == {"armature": "bandai_fight", "importer": "KEYPOSE", "actions": 11, "markers": 114,
                              "scale": 0.01, "warnings": [], "fps": 30.0, "resampled": [],
                              "rate": "30 fps (the most common rate of the files, taken by a scene without "
                                      "animation; the scene was at 24 fps); no file resampled"}
    # speed goal (< 60 s) is checked in tools/bench_blender.py; shown here for the log
    print(f"all-pairs wall time {proc.seconds:.1f} s, timings {data['timings_s']}")


def test_build_without_key_poses_makes_the_graph_and_says_so(fight_dir, tmp_path):
    """``build`` on capture nobody has marked yet: the graph only, exit 0,
    the warning in the report, and no map file (nothing to map)."""
    report, png = tmp_path / "r.json", tmp_path / "map.png"
    proc = run_cli("build", "--bvh-dir", fight_dir, "--report", report, "--map", png, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(report.read_text())
    g = data["graph"]
    assert g["key_poses"] == 0 and g["transitions"] > 100 and g["frames_kept"] > 0.9 * g["frames"], g
    assert data["map"] == {"points": 0} and not png.exists()
    assert data["warnings"][0].startswith("No key poses: the motion graph is built, but generating needs key poses")
    assert any("--map: no key poses to map" in w for w in data["warnings"])
    assert "No key poses" in proc.stdout + proc.stderr        # the summary says it too


def test_demo_writes_every_file(tmp_path):
    proc = run_cli("demo", "--out-dir", tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("demo.blend", "latent_map.png", "motion_graph.png", "demo_contact_sheet.png", "demo.bvh",
                 "report.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "report.json").read_text())
    (motion,) = data["motions"]
    assert [motion["from"], *motion["via"], motion["to"]][0] == "stance"
    assert motion["to"].startswith("guard")
    assert "stance" in proc.stdout and "frames" in proc.stdout
    from keypose_addon.core.pictures import read_png
    sheet = read_png(tmp_path / "demo_contact_sheet.png")
    assert sheet.shape[0] >= 100 and sheet.shape[1] >= 4 * sheet.shape[0]
