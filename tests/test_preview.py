"""``ecoheat_core.preview`` owns the preview horizons: it sits in the bottom layer (imports nothing
of the project), and the defaults of its users are its constants."""

import ast
from pathlib import Path

from ecoheat_core import preview
from ecoheat_core.heating.mpc import MpcSettings
from ecoheat_core.planner.ead import EadParams
from ecoheat_core.stack import ProfilePreview, fallback_preview
from ecoheat_server import advice


def test_preview_imports_nothing_of_the_project():
    tree = ast.parse(Path(preview.__file__).read_text(encoding="utf-8"))
    mods = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | \
        {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in mods if m and m.split(".")[0] in ("ecoheat_core", "ecoheat_server")}


def test_the_users_take_their_horizons_from_it():
    assert EadParams().horizon_s == preview.PLANNER_HORIZON_S == 300.0
    assert EadParams().min_horizon_s == preview.PLANNER_MIN_HORIZON_S == 30.0
    assert MpcSettings().horizon_n == preview.MPC_HORIZON_N == 30
    assert fallback_preview(0.0, 5.0, "test").horizon_s() == preview.FALLBACK_PREVIEW_S == 40.0
    assert ProfilePreview([0.0, 1.0], [0.0, 0.0]).horizon_s == preview.PROFILE_PREVIEW_S == 300.0
    assert advice.LOOKAHEAD_S == preview.INSTRUCTION_LOOKAHEAD_S == 10.0
    assert preview.FRAME_PREVIEW_MAX_S == 60.0
