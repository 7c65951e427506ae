"""The enable-time check of the scientific stack: a wrong or broken scipy /
scikit-learn in front of the bundled one is named in one line, with what to do."""
import pathlib
import subprocess
import sys
import textwrap

import pytest

from keypose_addon import dependencies

ROOT = pathlib.Path(__file__).resolve().parents[2]


def run_check(shadow: pathlib.Path | None):
    """dependencies.problem() in a fresh interpreter, ``shadow`` first on sys.path."""
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT)!r})
        {'sys.path.insert(0, ' + repr(str(shadow)) + ')' if shadow else ''}
        from keypose_addon import dependencies
        print(dependencies.problem())
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    return out.stdout.strip().splitlines()[-1]


def fake_package(folder: pathlib.Path, module: str, body: str) -> pathlib.Path:
    (folder / module).mkdir(parents=True)
    (folder / module / "__init__.py").write_text(body)
    return folder


def test_the_real_stack_passes():
    assert dependencies.check() == []
    assert dependencies.problem() is None


def test_an_old_scipy_in_front_is_named_with_the_fix(tmp_path):
    shadow = fake_package(tmp_path / "other_addon", "scipy", "__version__ = '1.5.4'\n")
    line = run_check(shadow)
    assert line.startswith("KeyPose Motion Graph cannot start: scipy 1.5.4 from ")
    assert str(shadow) in line
    assert "needs scipy 1.10 or newer, below 2.0" in line
    assert "restart Blender" in line


def test_a_scikit_learn_that_cannot_import_is_named(tmp_path):
    shadow = fake_package(tmp_path / "site", "sklearn",
                          "raise ImportError('numpy.core.multiarray failed to import')\n")
    line = run_check(shadow)
    assert "scikit-learn cannot be imported from " + str(shadow) in line
    assert "numpy.core.multiarray failed to import" in line
    assert "scipy" not in line.split("To fix")[0], "only the broken package is named"


def test_a_scipy_that_imports_but_does_not_work_is_named(tmp_path):
    # the right version number, but csgraph missing: the smoke call finds it
    shadow = fake_package(tmp_path / "site", "scipy", "__version__ = '1.16.3'\n")
    line = run_check(shadow)
    assert "scipy from " + str(shadow) + " does not work" in line


@pytest.mark.parametrize("text, expected", [
    ("1.16.3", (1, 16, 3)), ("2.5.0rc1", (2, 5, 0)), ("1.10.0.dev0+git123", (1, 10, 0)),
    ("1.2", (1, 2)), ("", ()), ("unknown", ()),
])
def test_versions_are_read_like_pip_reads_releases(text, expected):
    assert dependencies.parse_version(text) == expected
