"""Security basics of the add-on package: it asks only for file access, never
opens the network, never evaluates code or unpickles data (checked on the
syntax tree of every module, so comments and strings do not count)."""
import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "keypose_addon"
SOURCES = sorted(PACKAGE.rglob("*.py"))

NETWORK = {"socket", "urllib", "urllib2", "urllib3", "http", "requests", "httpx", "aiohttp", "ftplib",
           "smtplib", "telnetlib", "xmlrpc", "websocket", "websockets", "ssl", "asyncio"}
UNPICKLE = {"pickle", "cPickle", "_pickle", "marshal", "shelve", "dill", "cloudpickle", "joblib"}


def _manifest():
    text = (ROOT / "blender_manifest.toml").read_text(encoding="utf-8")
    try:
        import tomllib
    except ImportError:          # Python < 3.11 (never the case in Blender 4.2+)
        tomllib = None
    if tomllib is not None:
        return tomllib.loads(text)
    section = re.search(r"^\[permissions\]\s*\n(.*?)(?=^\[|\Z)", text, re.M | re.S)
    keys = re.findall(r"^(\w+)\s*=", section.group(1), re.M) if section else []
    return {"permissions": {k: "" for k in keys}}


def test_sources_found():
    assert len(SOURCES) >= 20 and PACKAGE / "core" / "graph.py" in SOURCES


def test_manifest_permissions_are_files_only():
    perms = _manifest().get("permissions", {})
    assert list(perms) == ["files"], perms
    assert str(perms["files"]).strip(), "the files permission needs its reason"


def _trees():
    for path in SOURCES:
        yield path, ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _imported(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node, alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node, node.module
        elif isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute)):
            name = node.func.id if isinstance(node.func, ast.Name) else node.func.attr
            if name in ("__import__", "import_module") and node.args and isinstance(node.args[0], ast.Constant):
                yield node, str(node.args[0].value)


def _where(path, node):
    return f"{path.relative_to(ROOT)}:{node.lineno}"


def test_no_network_modules():
    found = [f"{_where(p, n)} imports {name}" for p, t in _trees() for n, name in _imported(t)
             if name.split(".")[0] in NETWORK]
    assert not found, found


def test_no_unpickling_modules():
    found = [f"{_where(p, n)} imports {name}" for p, t in _trees() for n, name in _imported(t)
             if name.split(".")[0] in UNPICKLE]
    assert not found, found


def test_no_eval_exec_compile():
    found = []
    for path, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if name in ("eval", "exec", "execfile") or (isinstance(f, ast.Name) and name == "compile"):
                    found.append(f"{_where(path, node)} calls {name}()")
    assert not found, found


def test_no_pickle_loading_through_numpy():
    found = []
    for path, tree in _trees():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                for kw in node.keywords:
                    if kw.arg == "allow_pickle" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                        found.append(f"{_where(path, node)} passes allow_pickle")
    assert not found, found


@pytest.mark.parametrize("snippet, check", [
    ("import socket", test_no_network_modules),
    ("from urllib.request import urlopen", test_no_network_modules),
    ("import pickle", test_no_unpickling_modules),
    ("x = eval('1')", test_no_eval_exec_compile),
    ("import numpy as np\nnp.load('a', allow_pickle=True)", test_no_pickle_loading_through_numpy),
])
def test_the_checks_catch_offenders(tmp_path, monkeypatch, snippet, check):
    bad = tmp_path / "keypose_addon" / "bad.py"
    bad.parent.mkdir()
    bad.write_text(snippet)
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    monkeypatch.setitem(globals(), "SOURCES", [bad])
    with pytest.raises(AssertionError):
        check()
