"""Planner registry, argument parsing and the protocol's normalisation of planner outputs."""

import os
from dataclasses import dataclass, field

import numpy as np
import pytest

from benchmark.protocol import Plan, PlanError, as_plan, split_times
from benchmark.registry import (
    REQUIRED,
    arguments,
    check_args,
    config_name,
    default_label,
    forwards,
    installed,
    load_factory,
    make_planner,
    parse_args,
)

PLANNERS = os.path.join(os.path.dirname(__file__), "bench_bad_planners.py")


def test_builtin_planners_are_installed_entry_points():
    names = installed()
    for name in ("linear", "optimizer", "bitstar", "expert"):
        assert names[name] == f"benchmark.planners.classical:{name}"
    assert callable(load_factory("linear"))


def test_planner_args_are_python_literals_else_text():
    assert parse_args(["attempts=10", "time_limit=2.5", "name=fast", "goals={0: [1, 2]}", "on=True"]) == \
        {"attempts": 10, "time_limit": 2.5, "name": "fast", "goals": {0: [1, 2]}, "on": True}
    with pytest.raises(ValueError, match="expected key=value"):
        parse_args(["attempts"])
    assert config_name("optimizer", {"attempts": 10}) == "optimizer(attempts=10)"
    assert config_name("linear", {}) == "linear"


def test_unknown_planners_give_a_one_line_reason():
    with pytest.raises(ValueError, match="unknown planner 'nope': expected one of .*linear"):
        load_factory("nope")
    with pytest.raises(ValueError, match="has no callable 'missing'"):
        load_factory(f"{PLANNERS}:missing")
    with pytest.raises(FileNotFoundError, match="planner file not found"):
        load_factory("no/such/file.py:x")
    with pytest.raises(ModuleNotFoundError):
        load_factory("no_such_module:x")
    with pytest.raises(TypeError, match="without a plan"):
        make_planner("builtins:dict")


def test_a_planner_loads_from_a_file_path():
    planner = make_planner(f"{PLANNERS}:straight", {"goals": {0: [0.0] * 7}})
    assert type(planner).__name__ == "Straight"


def test_plan_outputs_are_normalised_or_rejected_with_a_reason():
    q = np.zeros((32, 7))
    p = as_plan((q.tolist(), 0.05))
    assert isinstance(p, Plan) and p.waypoints.shape == (32, 7) and p.dt == 0.05 and p.phase_times == {}
    assert as_plan(Plan(q, 0.1, {"perception": 0.2})).phase_times == {"perception": 0.2}
    assert as_plan(None) is None
    bad = [((q[:, :6], 0.1), "wrong_shape"), ((q[:3], 0.1), "wrong_shape"), ((q[None], 0.1), "wrong_shape"),
           (q, "wrong_shape"), ((q, 0.1, 3), "wrong_shape"), ((["a"] * 7, 0.1), "wrong_shape"),
           ((np.where(np.eye(32, 7) > 0, np.nan, q), 0.1), "nan"), ((q, np.inf), "bad_dt"), ((q, 0.0), "bad_dt"),
           ((q, "fast"), "bad_dt"), (Plan(q, 0.1, {"perception": "slow"}), "wrong_shape")]
    for out, reason in bad:
        with pytest.raises(PlanError) as e:
            as_plan(out)
        assert e.value.reason == reason, (out, e.value)


def test_plan_time_excludes_perception():
    assert split_times(1.0, {"perception": 0.25, "ik": 0.1}) == (0.75, 1.0)
    assert split_times(1.0, {}) == (1.0, 1.0)
    assert split_times(1.0, {"perception": 5.0}) == (0.0, 1.0)  # a planner cannot make plan time negative


def test_default_labels_drop_absolute_paths():
    assert default_label("/home/me/planners/mine.py:fast", {"checkpoint": "/data/m/diffusion.pt", "iters": 5}) == \
        "mine.py:fast(checkpoint='diffusion.pt', iters=5)"
    assert default_label("diffusion", {"checkpoint": "models/diffusion.pt"}) == \
        "diffusion(checkpoint='models/diffusion.pt')"  # a relative path names no one's folder


class _Base:
    def __init__(self, voxel=None):
        self.voxel = voxel


class _Mid(_Base):
    def __init__(self, must, steps: int = 3, **kw):  # `must` is the factory's to fill
        super().__init__(**kw)


@dataclass(frozen=True)
class _Config:
    tol: float = 0.5
    names: list = field(default_factory=lambda: ["a"])


class _Configured(_Base):
    @forwards(_Config)
    def __init__(self, **overrides):
        super().__init__()


@forwards(_Mid)
def _factory(level: int = 1, **args):
    return _Mid(must=True, **args)


@forwards("tests_bench_registry_nowhere:missing")
def _broken_target(**args):
    return None


def test_arguments_follow_forwarding_and_the_init_chain():
    assert arguments(_factory) == {"level": 1, "steps": 3, "voxel": None}
    assert arguments(_Configured) == {"tol": 0.5, "names": ["a"]}  # the dataclass's fields, factories called
    assert arguments(_Mid) == {"must": REQUIRED, "steps": 3, "voxel": None}  # at the top a required one is listed

    def undeclared(x=1, **args):
        return _Mid(True, **args)

    assert arguments(undeclared) is None  # where the rest goes is unsaid: any key may be right
    with pytest.raises(ModuleNotFoundError):
        arguments(_broken_target)


def test_a_wrong_planner_argument_names_the_valid_ones():
    with pytest.raises(ValueError, match=r"planner 'linear' takes no argument 'n_waypoint'; its arguments: "
                                         r"n_waypoints, ik_starts, ik_solutions, voxel"):
        make_planner("linear", {"n_waypoint": 16})
    with pytest.raises(ValueError, match=r"takes no argument 'iter'; its arguments: checkpoint, .*\biters\b"):
        check_args("diffusion", {"iter": 5})
    check_args("expert", {"time_limit": 2.0, "n_seeds": 4})  # its own and ExpertConfig's
    check_args(f"{PLANNERS}:straight", {"anything": 1})  # undeclared: not checked
