"""Scoring trajectories planned elsewhere, from a file, exactly as the runner scores its own.

The file is an ``.npz`` with
``problem (N,)`` int problem indices in the dataset · ``waypoints (N, T, 7)`` float ·
``dt (N,)`` float [s] · optional ``n_waypoints (N,)`` int (rows padded to T, the first n used) ·
optional ``plan_time (N,)`` and ``total_time (N,)`` [s] · optional ``solved (N,)`` bool (False = the
planner found nothing; its waypoints are ignored).
"""

from __future__ import annotations

import os
import zipfile

import numpy as np

from benchmark.protocol import MAX_WAYPOINTS, PlanError, as_plan
from benchmark.recording import Outcome, Recorder, RunSpec
from benchmark.results import ResultsDB

REQUIRED = ("problem", "waypoints", "dt")


def npz_shapes(path: str) -> dict[str, tuple[int, ...]]:
    """The shape of each array of the ``.npz`` file ``path``, from the headers alone (nothing is read
    whole); a ValueError in one line for a file that is not one (a ``.npy``, a truncated archive)."""
    what = "an .npz archive (numpy.savez's zip of .npy arrays)"
    if not zipfile.is_zipfile(path):
        hint = ": it is a single .npy array" if open(path, "rb").read(6) == b"\x93NUMPY" else ""
        raise ValueError(f"{path} is not {what}{hint}")
    shapes = {}
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    shape, _, _ = (np.lib.format.read_array_header_1_0(f) if version == (1, 0)
                                   else np.lib.format.read_array_header_2_0(f))
                shapes[info.filename[:-4]] = tuple(shape)
    except (zipfile.BadZipFile, EOFError, ValueError, OSError) as e:
        why = (str(e).splitlines() or [type(e).__name__])[0]
        raise ValueError(f"{path} is not {what} that reads ({why})") from None
    return shapes


def load_trajectories(path: str) -> dict[str, np.ndarray]:
    """Read and check the file's arrays (see the module docstring). Shapes are checked from the headers
    first: waypoints longer than :data:`~benchmark.protocol.MAX_WAYPOINTS` are refused before any array is
    read."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"trajectory file not found: {path}")
    if os.path.isdir(path):
        raise ValueError(f"{path} is a folder, not a trajectory file")
    shapes = npz_shapes(path)
    wp = shapes.get("waypoints")
    if wp is not None and len(wp) == 3 and wp[1] > MAX_WAYPOINTS:
        raise ValueError(f"{path}: waypoints are {wp}, more than {MAX_WAYPOINTS} waypoints a trajectory (the "
                         "benchmark's cap, 100x the longest expert trajectory): these would fail as too_long")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:  # a member that does not read
        why = (str(e).splitlines() or [type(e).__name__])[0]
        raise ValueError(f"{path}: an array does not read ({type(e).__name__}: {why})") from None
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ValueError(f"{path}: missing arrays {', '.join(missing)} (expected {', '.join(REQUIRED)})")
    n = len(data["problem"])
    if data["waypoints"].ndim != 3 or data["waypoints"].shape[0] != n or data["waypoints"].shape[2] != 7:
        raise ValueError(f"{path}: waypoints must be (N={n}, T, 7), got {data['waypoints'].shape}")
    for k in ("dt", "n_waypoints", "plan_time", "total_time", "solved"):
        if k in data and data[k].shape != (n,):
            raise ValueError(f"{path}: {k} must be ({n},), got {data[k].shape}")
    if len(np.unique(data["problem"])) != n:
        raise ValueError(f"{path}: problem indices repeat")
    return data


def score_file(path: str, cases, out: str, spec: RunSpec) -> int:
    """Score every trajectory of ``path`` into ``out``'s database as experiment ``spec``; ``cases[j]``
    must be problem j (a ``DatasetCases`` of split 'all'). Returns the number of rows added."""
    data = load_trajectories(path)
    T = data["waypoints"].shape[1]
    n_wp = data.get("n_waypoints", np.full(len(data["problem"]), T))
    added = 0
    with ResultsDB(out) as db:
        record = Recorder(db, spec)
        done = record.recorded()
        for i, j in enumerate(data["problem"].astype(int)):
            if j in done:
                continue
            if not 0 <= j < len(cases):
                raise ValueError(f"{path}: problem {j} is not in the dataset ({len(cases)} problems)")
            times = [float(data[k][i]) if k in data else float("nan") for k in ("plan_time", "total_time")]
            t_plan, wall = (times[0] if np.isfinite(times[0]) else times[1]), \
                (times[1] if np.isfinite(times[1]) else times[0])  # one given counts for both
            try:
                solved = bool(data["solved"][i]) if "solved" in data else True
                plan = as_plan((data["waypoints"][i, : int(n_wp[i])], data["dt"][i])) if solved else None
                outcome = Outcome(plan, "" if plan is not None else "no_solution", "", wall)
            except PlanError as e:
                outcome = Outcome(None, e.reason, str(e), wall)
            record(cases[j], [], outcome, time=t_plan, total_time=wall)
            added += 1
        record.finish(0.0, None)
    return added
