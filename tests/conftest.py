"""Shared test helpers: where the real mocap lives, and a skip when it does not."""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
MOCAP = pathlib.Path(os.environ.get("KEYPOSE_MOCAP", ROOT.parent / "shared" / "mocap"))
FIGHT = MOCAP / "bandai_fight"
LOCOMOTION = MOCAP / "bandai_locomotion"


def require_mocap(path=FIGHT):
    if not path.is_dir():
        pytest.skip(f"real mocap not found at {path} (expected ../shared/mocap beside the repository)")
    return path


@pytest.fixture(scope="session")
def fight_db():
    from keypose_addon.core.bvh import load_motion_set

    folder = require_mocap(FIGHT)
    return load_motion_set(folder, folder / "keyposes.json")
