"""What a benchmark run records: the spec naming an experiment (the problem set) and a planner
configuration in it, each problem's outcome, and that outcome scored against ground truth into a
``runs`` row of the results database.

The runner (:mod:`benchmark.runner`) and the scoring of trajectory files (:mod:`benchmark.offline`)
record through the same :class:`Recorder`, so a plan is scored the same wherever it was made.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from benchmark.cases import Case
from benchmark.protocol import MAX_WAYPOINTS, Plan, split_times
from benchmark.registry import default_label
from benchmark.results import UNTIMED, ResultsDB, encode_trajectory, experiment_name
from benchmark.scoring import DELTA, DELTA_LOOSE, Thresholds, failure_detail, score_plan
from datagen.store.fingerprint import dataset_hash

OBSERVATIONS = ("depth", "mesh")


@dataclass(frozen=True)
class RunSpec:
    """A planner configuration (``planner``, ``planner_args``) on an experiment (the rest): rerunning
    the same spec resumes it. ``workers`` and ``limit`` are how it runs, not what it measures, and are
    not part of its identity; nor is ``label``, the configuration's name in results and reports
    (default :func:`~benchmark.registry.default_label`). ``selection`` says which of the split's problems
    the experiment takes (:meth:`benchmark.cases.DatasetCases.selection`: sets, sample size, problems
    per set); empty for the whole split, and then left out of the setup (older results keep theirs)."""

    planner: str
    planner_args: dict = field(default_factory=dict)
    observation: str = "depth"
    views: int = 1
    timeout: float = 30.0
    seed: int = 0
    thresholds: Thresholds = DELTA
    loose: Thresholds = DELTA_LOOSE
    dataset: str = ""
    split: str = "test"
    label: str = ""
    selection: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"unknown observation {self.observation!r}: expected one of {', '.join(OBSERVATIONS)}")
        if self.views < 1:
            raise ValueError(f"views must be >= 1, got {self.views}")
        if not self.timeout > 0:
            raise ValueError(f"timeout must be positive, got {self.timeout}")

    @property
    def planner_name(self) -> str:
        return self.label or default_label(self.planner, self.planner_args)

    @property
    def name(self) -> str:
        return f"{self.planner_name} [{self.observation}]"

    def settings(self) -> dict:
        """The planner configuration's identity (``plannerConfigs.settings``)."""
        return {"planner": self.planner, "planner_args": self.planner_args}

    def setup(self) -> dict:
        """The experiment's identity (``experiments.setup``): everything but the planner."""
        own = {k: v for k, v in asdict(self).items() if k not in ("planner", "planner_args", "label")
               and (k != "selection" or v)}
        return {**own, "dataset": os.path.abspath(self.dataset) if self.dataset else ""}

    @property
    def experiment_name(self) -> str:
        return experiment_name(self.setup())


def store_listing(path: str) -> dict[str, tuple[int, int]] | None:
    """Every file of the local store ``path``: relative path -> (size, mtime in ns); None for a store that
    is not a local folder (a URL). Taken before and after a run to tell whether the dataset changed under
    it (a plugin runs with the user's rights and could rewrite it)."""
    if not path or not os.path.isdir(path):
        return None
    out = {}
    for d, _, names in os.walk(path):
        for n in names:
            full = os.path.join(d, n)
            try:
                st = os.stat(full)
            except OSError:  # removed while listed: it will not be in the other listing
                continue
            out[os.path.relpath(full, path)] = (st.st_size, st.st_mtime_ns)
    return out


def listing_changes(before: dict | None, after: dict | None) -> str:
    """What differs between two :func:`store_listing` of one store, in a few words ('' for nothing)."""
    if before is None or after is None:
        return "" if before == after else "the store is gone" if after is None else ""
    added = sorted(set(after) - set(before))
    removed = sorted(set(before) - set(after))
    changed = sorted(k for k in set(before) & set(after) if before[k] != after[k])
    parts = [f"{len(v)} file(s) {what} (first {v[0]})" for v, what in
             ((changed, "rewritten"), (added, "added"), (removed, "removed")) if v]
    return "; ".join(parts)


@dataclass(frozen=True)
class Outcome:
    """What came back for one query (from a worker, or a file): a plan or a failure code with its detail."""

    plan: Plan | None
    failure: str
    detail: str
    wall: float


class Recorder:
    """Scores outcomes against ground truth and appends their rows to ``db`` as one planner's runs in
    one experiment, counting as it goes; keeps the last scene's checker (a scene's problems are
    consecutive). The experiment and planner rows are made with the first run recorded, so a run that
    records nothing (a planner that cannot be built) leaves none behind."""

    def __init__(self, db: ResultsDB, spec: RunSpec, on_result: Callable[[dict], None] | None = None):
        from datagen.robot.model import default_robot

        self.db, self.spec, self.on_result = db, spec, on_result
        self.robot = default_robot()
        self.setup = spec.setup()
        self.experiment_id = db.experiment_id(spec.experiment_name, self.setup, spec.timeout, spec.seed,
                                              spec.observation, create=False)
        self.planner_id = db.planner_id(spec.planner_name, spec.settings(), create=False)
        self.dataset_hash = dataset_hash(spec.dataset) if spec.dataset else ""
        seen = db.dataset_hashes(self.experiment_id)
        if seen and self.dataset_hash and self.dataset_hash not in seen:
            raise ValueError(f"{spec.dataset} is not the dataset this folder's experiment {spec.experiment_name!r} "
                             f"was run on (hash {self.dataset_hash}, recorded {', '.join(sorted(seen))}): "
                             "write to another --out")
        self.done, self.success, self.failures = 0, 0, {}
        self._checker: tuple[int, object] | None = None

    def recorded(self) -> set[int]:
        """Problems this planner already has in this experiment."""
        return self.db.done(self.experiment_id, self.planner_id)

    def drop(self) -> None:
        """Forget them (``--overwrite``)."""
        if self.experiment_id is not None and self.planner_id is not None:
            self.db.drop_runs(self.experiment_id, self.planner_id)

    def finish(self, seconds: float, limit: int | None, dataset_changed: str = "") -> None:
        """Close this invocation: where it recorded anything, its wall time and its session (with
        ``dataset_changed``: :func:`listing_changes` of the dataset over the invocation)."""
        if self.done:
            self.db.add_time(self.experiment_id, seconds)
            self.db.add_session(self.experiment_id, self.planner_id, self.done, limit, self.dataset_hash,
                                dataset_changed)

    def checker(self, case: Case):
        from datagen.collision.groundtruth import GroundTruthChecker

        if self._checker is None or self._checker[0] != case.problem.scene:
            self._checker = (case.problem.scene, GroundTruthChecker(case.scene, self.robot))
        return self._checker[1]

    def __call__(self, case: Case, views: list[int], outcome: Outcome, **override) -> dict:
        """Score and append one problem; ``override`` replaces columns (e.g. times from a file)."""
        checker = self.checker(case) if outcome.plan is not None else None
        row = {**score_row(case, views, outcome, checker, self.robot, self.spec), **override}
        if self.experiment_id is None:
            s = self.spec
            self.experiment_id = self.db.experiment_id(s.experiment_name, self.setup, s.timeout, s.seed, s.observation)
        if self.done == 0:  # made, or renamed by an explicit label, once something is recorded
            self.planner_id = self.db.planner_id(self.spec.planner_name, self.spec.settings(),
                                                 rename=bool(self.spec.label))
        self.db.add_run(self.experiment_id, self.planner_id, row)
        self.done += 1
        self.success += bool(row["success"])
        if row["failure"]:
            self.failures[row["failure"]] = self.failures.get(row["failure"], 0) + 1
        if self.on_result:
            self.on_result(row)
        return row


def score_row(case: Case, views: list[int], outcome: Outcome, checker, robot, spec: RunSpec) -> dict:
    """The ``runs`` row of one problem: the planner's outcome scored against ground truth (``checker``, a
    ``GroundTruthChecker`` of the case's scene, is needed only when the outcome has a plan)."""
    row = {"problem": case.index, "scene_kind": case.kind, "graph_planner": bool(case.graph_planner),
           "views": json.dumps(views), "failure": outcome.failure, "failure_detail": outcome.detail,
           "solved": outcome.plan is not None, "success": False, "success_loose": False, "collision": False}
    plan = outcome.plan
    # a run the planner never saw has no plan time: NULL, so OMPL's tools average only real ones
    row["time"], row["total_time"] = (None, None) if outcome.failure in UNTIMED else \
        split_times(outcome.wall, plan.phase_times if plan else {})
    if plan is not None and len(plan.waypoints) > MAX_WAYPOINTS:  # as_plan refuses these: never scored
        row.update(failure="too_long", solved=False, failure_detail=f"{len(plan.waypoints)} waypoints, more than "
                   f"the {MAX_WAYPOINTS} a plan may have")
        return row
    if plan is None:
        return row
    s = score_plan(checker, robot, plan.waypoints, plan.dt, case.problem.goal_pose, spec.thresholds, spec.loose)
    row.update(success=s.success, success_loose=s.success_loose, collision=s.collision, failure=s.failure,
               failure_detail=failure_detail(s, spec.thresholds) or outcome.detail,
               collision_waypoint=s.waypoint, penetration_mm=s.penetration_mm,
               translation_error_mm=s.translation_error_mm, orientation_error_deg=s.orientation_error_deg,
               max_jerk=s.max_jerk, max_jerk_interior=s.max_jerk_interior,
               path_length_joint_rad=s.path_length_joint_rad, path_length_position_m=s.path_length_position_m,
               path_length_orientation_rad=s.path_length_orientation_rad,
               motion_time=s.motion_time, optimal_time=s.optimal_time,
               phase_times=json.dumps(plan.phase_times), trajectory=encode_trajectory(plan.waypoints),
               n_waypoints=len(plan.waypoints), dt=plan.dt)
    return row
