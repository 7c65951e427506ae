"""`cli suggest`: key poses proposed as a key-pose JSON that feeds back into --keyposes."""
import json

import pytest

bpy = pytest.importorskip("bpy")

from test_cli import SAMPLE, error_lines, run_cli  # noqa: E402


def test_suggest_on_the_sample_blend(tmp_path):
    out = tmp_path / "s.json"
    proc = run_cli("suggest", "--blend", SAMPLE, "--out", out, "--min-confidence", "0.5")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "suggest:" in proc.stdout
    table = json.loads(out.read_text())
    entries = [e for v in table.values() for e in v]
    marked = [e for e in entries if not e["suggested"]]
    suggested = [e for e in entries if e["suggested"]]
    assert marked and suggested
    assert all(e["confidence"] >= 0.5 and e["type"] != "unknown" for e in suggested)
    assert all(name.endswith(".bvh") for name in table)
    for entries in table.values():
        frames = [e["frame"] for e in entries]
        assert frames == sorted(frames) and len(set(frames)) == len(frames)


def test_suggestions_feed_back_as_key_poses(tmp_path, fight_dir):
    table = json.loads((fight_dir / "keyposes.json").read_text())
    few = {name: entries[:2] for name, entries in sorted(table.items())[:6]}
    (tmp_path / "few.json").write_text(json.dumps(few))
    out = tmp_path / "s.json"
    proc = run_cli("suggest", "--bvh-dir", fight_dir, "--keyposes", tmp_path / "few.json", "--out", out,
                   "--min-confidence", "0.6", "--min-spacing", "0.3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(out.read_text())
    n = sum(len(v) for v in got.values())
    assert n > sum(len(v) for v in few.values())
    report = tmp_path / "r.json"
    proc = run_cli("import-bvh", "--bvh-dir", fight_dir, "--keyposes", out, "--report", report)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(report.read_text())["import"]["markers"] == n


def test_suggest_needs_out():
    proc = run_cli("suggest", "--blend", SAMPLE)
    assert proc.returncode == 2
    lines = error_lines(proc)
    assert len(lines) == 1 and "--out" in lines[0], proc.stderr
