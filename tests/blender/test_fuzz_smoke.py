"""A small, seeded run of tools/fuzz.py (the full run is `make fuzz`):
garbled BVH files, random core inputs and random CLI command lines must give
only the documented errors, and never change the source data."""
import importlib
import importlib.util
import pathlib

import pytest

bpy = pytest.importorskip("bpy")

ROOT = pathlib.Path(__file__).resolve().parents[2]
SEED = 20240610


@pytest.fixture(scope="module")
def fuzz():
    spec = importlib.util.spec_from_file_location("keypose_fuzz", ROOT / "tools" / "fuzz.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fuzz_smoke_has_no_findings(fuzz, addon_module, tmp_path):
    base = addon_module.__name__
    cli = importlib.import_module(base + ".cli")
    compat = importlib.import_module(base + ".compat")
    out = tmp_path / "fuzz ü.json"
    result = fuzz.run(SEED, bvh=200, core=60, cli_cases=60, cli=cli, compat=compat, out=str(out))
    assert result["seed"] == SEED and result["count"] == 320
    assert result["counts"] == {"bvh": 200, "core": 60, "cli": 60}
    assert result["findings"] == [], result["findings"][:5]
    # the cases reach every stage: successes and documented errors both occur
    outcomes = result["outcomes"]
    assert outcomes.get("bvh:BVHError", 0) > 0 and outcomes.get("core:ok", 0) > 0
    assert outcomes.get("cli:exit0", 0) > 0 and outcomes.get("cli:exit2", 0) > 0
    assert out.read_text(encoding="utf-8").startswith("{")


def test_fuzz_detects_an_escaping_exception(fuzz, monkeypatch):
    """The harness itself can fail: a core function that raises TypeError is a finding."""
    import keypose_addon.core.graph as graph

    def broken(*a, **k):
        raise TypeError("boom")

    monkeypatch.setattr(graph, "build_motion_graph", broken)
    result = fuzz.run(1, bvh=0, core=5, cli_cases=0, quiet=True)
    assert result["findings"] and "undocumented exception in graph" in result["findings"][0]["problem"]
