"""``validate``, ``info`` and ``stats`` on an imported store: a problem the import kept and flagged is a
warning naming it, not a defect; counts per set with their flags; families in one order, none empty."""

import re
import shutil

import numpy as np
import pytest
import yaml
import zarr
from cli_checks import fails, ok
from typer.testing import CliRunner

from datagen.interop import LIMIT_SLACK
from datagen.robot.model import NEUTRAL_Q, default_robot
from pipelines.cli import app

# the goal of dresser_reach: joint 4 this far [rad] past its upper limit (kept: below LIMIT_SLACK)
PAST = 0.03


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """Three sets in three families, written in an order that is not the store's family order: a
    tabletop set with nothing flagged (two problems), a cubby set whose goal hand sits in a box (goal
    collides), a dresser set whose goal is just outside the joint limits."""
    robot = default_robot()
    tmp = tmp_path_factory.mktemp("imp")
    reach = NEUTRAL_Q.copy()
    reach[3] = robot.limits.upper[3] + PAST
    far = {"far": {"dims": [0.1, 0.1, 0.1], "pose": [-0.7, 0.7, 0.3, 1.0, 0, 0, 0]}}

    def problem(goal_q, obstacles):
        hand = robot.ee_pose(goal_q)
        return {"start": NEUTRAL_Q.tolist(), "goal_ik": [goal_q.tolist()], "obstacles": {"cuboid": obstacles},
                "goal_pose": {"frame": "panda_hand", "position_xyz": hand[:3].tolist(),
                              "quaternion_wxyz": hand[3:].tolist()}}

    near = NEUTRAL_Q + np.array([0.4, 0.3, 0.0, 0.2, 0.0, 0.0, 0.0])
    box = {"box": {"dims": [0.05, 0.05, 0.05], "pose": [*robot.ee_pose(near)[:3].tolist(), 1.0, 0, 0, 0]}}
    doc = {"tabletop_plain": [problem(near, far), problem(NEUTRAL_Q + 0.1, far)],
           "cubby_box": [problem(near, box)], "dresser_reach": [problem(reach, far)]}
    (tmp / "sets.yaml").write_text(yaml.safe_dump(doc))
    out = str(tmp / "sets.zarr")
    text = ok(["import", "robometrics", str(tmp / "sets.yaml"), "--out", out])
    assert "goal collides 1" in text and "goal 1" in text, text  # the flags this test is about
    return out


def labels_of(path: str) -> list[str]:
    g = zarr.open_group(path, mode="r")
    names = list(g["problems/label"].attrs["labels"])
    return [names[c] for c in g["problems/label"][...]]


def test_validate_warns_naming_each_flagged_problem_and_passes(store):
    res = CliRunner().invoke(app, ["validate", store])
    assert res.exit_code == 0, res.output
    sets = labels_of(store)
    box, reach = sets.index("cubby_box"), sets.index("dresser_reach")
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 2, res.stderr
    assert re.fullmatch(rf"warning: problem {box} \(cubby_box, import row \d+\): goal collides \(ground truth\): "
                        r"kept and flagged by the import", warnings[0] if f"problem {box} " in warnings[0]
                        else warnings[1])
    limit = next(w for w in warnings if f"problem {reach} " in w)
    assert f"goal outside limits (joint 4 by {PAST:.3f} rad)" in limit and "dresser_reach" in limit
    assert "2 problem(s) kept and flagged by the import" in res.stdout


def test_a_flagged_end_past_what_an_import_keeps_and_an_unflagged_one_are_invalid(store, tmp_path):
    sets = labels_of(store)
    broken = str(tmp_path / "broken.zarr")
    shutil.copytree(store, broken)
    g = zarr.open_group(broken, mode="r+")
    reach, plain = sets.index("dresser_reach"), sets.index("tabletop_plain")
    ik = g["problems/goal_ik"][...]
    ik[reach, 0, 3] = default_robot().limits.upper[3] + 2 * LIMIT_SLACK
    g["problems/goal_ik"][...] = ik
    res = CliRunner().invoke(app, ["validate", broken])
    assert res.exit_code == 1
    assert f"problem {reach} (dresser_reach, import row" in res.stderr
    assert f"goal is {2 * LIMIT_SLACK:.3f} rad outside the joint limits at joint 4, more than the {LIMIT_SLACK} " \
           "rad an import keeps" in res.stderr
    goal = g["problems/goal_q"][...]
    goal[plain, 0] = default_robot().limits.upper[0] + 0.01  # the import flagged nothing here
    g["problems/goal_q"][...] = goal
    res = CliRunner().invoke(app, ["validate", broken])
    assert res.exit_code == 1 and "problems/goal_q: 1 configurations outside the joint limits" in res.stderr


def test_info_counts_per_set_with_flags_and_only_families_present(store):
    text = ok(["info", store])
    lines = text.splitlines()
    families = lines[lines.index(next(ln for ln in lines if ln.startswith("problems (scenes)"))) + 1:][:3]
    assert [ln.split()[0] for ln in families] == ["cubby", "tabletop", "dresser"]  # the store's order, none empty
    assert not any(ln.startswith(("merged_cubby", "external")) for ln in lines)
    header = next(ln for ln in lines if ln.startswith("per set"))
    cols = re.split(r"\s{2,}", header.strip())[1:]
    rows = {ln.split()[0]: dict(zip(cols, map(int, ln.split()[1:]))) for ln in lines
            if ln.split() and ln.split()[0] in ("tabletop_plain", "cubby_box", "dresser_reach", "all")}
    assert rows["tabletop_plain"]["problems"] == 2 and rows["tabletop_plain"]["goal collides"] == 0
    assert rows["cubby_box"]["goal collides"] == 1 and rows["dresser_reach"]["goal outside limits"] == 1
    assert rows["all"] == {"problems": 4, "scenes": 3, "no view": sum(r["no view"] for k, r in rows.items()
                                                                      if k != "all"),
                           "start collides": 0, "goal collides": 1, "start outside limits": 0,
                           "goal outside limits": 1}
    assert "graph-planner labels: none (imported: no expert ran)" in text


def test_stats_of_an_import_count_sets_and_flags_not_origins(store):
    text = ok(["stats", store])
    lines = text.splitlines()
    assert lines[0].split() == ["cubby", "tabletop", "dresser", "all"]
    row = {ln.split()[0]: ln.split()[1:] for ln in lines[1:] if ln.split()}
    assert row["sets"] == ["1", "1", "1", "3"] and row["problems"] == ["1", "2", "1", "4"]
    assert row["flagged_goal_collides"] == ["1", "0", "0", "1"]
    assert row["flagged_goal_outside_limits"] == ["0", "0", "1", "1"]
    assert not any(k.startswith(("origin_", "drop_")) for k in row)


def test_bad_path_is_still_one_line():
    fails(["validate", "/nonexistent/x.zarr"], "no dataset at")
