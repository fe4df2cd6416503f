"""The dataset pipeline's stages: scenes → problems → solve → render, then pack.

Each stage maps (config, batch index) to one ``.npz`` file of arrays, a pure function: every random
choice comes from a generator keyed by (stage, scene index[, problem]) under the root seed, never by
worker, batch size or order, so reruns, resumes and any number of workers give the same bytes
(``problems/solve_time``, a measurement, excepted). A batch file carries a checksum of its arrays
and a fingerprint of the settings that made it; :func:`batch_status` tells apart done, missing,
corrupt (truncated, checksum mismatch) and stale (other settings) outputs.

Solving runs in a child process per batch (``solve.isolate``): if native code (OMPL, FCL) kills
it, the problem in flight is recorded as unsolved with reason ``crash`` and a fresh child carries
on with the rest — a crash loses one problem, never the stage.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import multiprocessing
import os
import re
import time
import traceback
import zipfile

import numpy as np

from datagen.dataset import (
    SCENE_KINDS,
    SCHEMA,
    VERSION,
    DatasetWriter,
    depth_from_mm,
    depth_to_mm,
    normalization,
    robot_attrs,
    scene_from_columns,
    scene_split,
    scenes_to_columns,
)
from datagen.scene import Scene, TargetRegion
from datagen.types import ORIGINS, T_WAYPOINTS, Problem, View
from pipelines.config import EXECUTION_KEYS, RenderConfig, RunConfig, expert_config, stage_fingerprint, to_dict

STAGES = ("scenes", "problems", "solve", "render")
STAGE_KEYS = {name: i for i, name in enumerate(STAGES)}
# Solver children start from a clean single-threaded fork server: forking a dask worker (threads) is unsafe.
SOLVER_START_METHOD = "forkserver"
log = logging.getLogger("seeder.pipeline")


class BatchInvalid(Exception):
    """A batch file that exists but cannot be used (the message says why)."""


# ------------------------------------------------------------------------------ batches and seeds
def n_batches(cfg: RunConfig) -> int:
    return -(-cfg.scenes.count // cfg.scenes.batch_size)


def batch_scenes(cfg: RunConfig, b: int) -> range:
    """Global scene indices of batch ``b``."""
    lo = b * cfg.scenes.batch_size
    return range(lo, min(lo + cfg.scenes.batch_size, cfg.scenes.count))


def scene_kind(cfg: RunConfig, index: int) -> str:
    return cfg.scenes.kinds[index % len(cfg.scenes.kinds)]


def stage_rng(cfg: RunConfig, stage: str, *key: int) -> np.random.Generator:
    """The generator of ``stage`` for ``key`` (scene index, problem...) under the root seed."""
    return np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(STAGE_KEYS[stage], *key)))


def batch_path(work: str, stage: str, b: int) -> str:
    return os.path.join(work, stage, f"batch_{b:05d}.npz")


def batch_fingerprint(cfg: RunConfig, stage: str, b: int) -> str:
    r = batch_scenes(cfg, b)
    return f"{stage_fingerprint(cfg, stage)}:{r.start}-{r.stop}"


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_batch(path: str, arrays: dict[str, np.ndarray], fingerprint: str) -> None:
    """Write atomically: a temporary file in the same folder, fsync, then rename over ``path``."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    meta = {"__checksum__": np.array(_checksum(arrays)), "__fingerprint__": np.array(fingerprint)}
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays, **meta)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_batch(path: str, fingerprint: str | None = None) -> dict[str, np.ndarray]:
    """The arrays of a batch file; raises FileNotFoundError or :class:`BatchInvalid`."""
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise BatchInvalid(f"unreadable ({type(e).__name__}: {e})") from None
    checksum, fp = arrays.pop("__checksum__", None), arrays.pop("__fingerprint__", None)
    if checksum is None or str(checksum) != _checksum(arrays):
        raise BatchInvalid("checksum mismatch")
    if fingerprint is not None and str(fp) != fingerprint:
        raise BatchInvalid("made with other settings")
    return arrays


def batch_status(cfg: RunConfig, stage: str, b: int) -> str:
    """``'ok'``, ``'missing'`` or the reason the existing file is unusable."""
    try:
        read_batch(batch_path(cfg.work_dir, stage, b), batch_fingerprint(cfg, stage, b))
        return "ok"
    except FileNotFoundError:
        return "missing"
    except BatchInvalid as e:
        return str(e)


def load(cfg: RunConfig, stage: str, b: int) -> dict[str, np.ndarray]:
    """A finished batch of an earlier stage (a one-line error if it is missing or invalid)."""
    path = batch_path(cfg.work_dir, stage, b)
    try:
        return read_batch(path, batch_fingerprint(cfg, stage, b))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} missing: run the {stage} stage first") from None
    except BatchInvalid as e:
        raise BatchInvalid(f"{path}: {e}; rerun the {stage} stage") from None


# ------------------------------------------------------------------------- scene batch encoding
def scenes_to_batch(scenes: list[Scene]) -> dict[str, np.ndarray]:
    """Scenes with their target regions as padded arrays (targets stay in the work folder)."""
    out = scenes_to_columns(scenes, dtype=np.float64)  # exact geometry for the later stages
    R = max([len(s.targets) for s in scenes], default=0)
    S = len(scenes)
    out.update(n_targets=np.array([len(s.targets) for s in scenes], np.int32),
               target_center=np.zeros((S, R, 3)), target_dims=np.zeros((S, R, 3)),
               target_quat=np.zeros((S, R, 4)), target_frame_quat=np.zeros((S, R, 4)),
               target_approach=np.full((S, R), "", dtype="<U16"))
    for i, s in enumerate(scenes):
        for r, t in enumerate(s.targets):
            out["target_center"][i, r], out["target_dims"][i, r] = t.center, t.dims
            out["target_quat"][i, r], out["target_frame_quat"][i, r] = t.quat, t.frame_quat
            out["target_approach"][i, r] = t.approach
    return out


def scenes_from_batch(arrays: dict[str, np.ndarray]) -> list[Scene]:
    scenes = []
    for i in range(len(arrays["kind"])):
        s = scene_from_columns(arrays, i)
        targets = tuple(TargetRegion(arrays["target_center"][i, r], arrays["target_dims"][i, r],
                                     arrays["target_quat"][i, r], str(arrays["target_approach"][i, r]),
                                     arrays["target_frame_quat"][i, r])
                        for r in range(int(arrays["n_targets"][i])))
        scenes.append(Scene(**{**s.__dict__, "targets": targets}))
    return scenes


def problems_from_batch(arrays: dict[str, np.ndarray]) -> list[Problem]:
    return [Problem(scene=int(arrays["scene"][j]), start_q=arrays["start_q"][j], goal_pose=arrays["goal_pose"][j],
                    goal_q=arrays["goal_q"][j], goal_ik=arrays["goal_ik"][j][: int(arrays["n_goal_ik"][j])],
                    origin=ORIGINS[int(arrays["origin"][j])]) for j in range(len(arrays["scene"]))]


# -------------------------------------------------------------------------------------- stages
def scenes_stage(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    """Batch ``b``'s scenes (each a pure function of root seed and scene index)."""
    from datagen.scenes import make_scene

    idx = batch_scenes(cfg, b)
    out = scenes_to_batch([make_scene(scene_kind(cfg, i), cfg.seed, i) for i in idx])
    out["index"] = np.array(idx, np.int32)
    out["split"] = scene_split(cfg.seed, np.array(idx))
    return out


def problems_stage(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    """3N problems per scene of batch ``b``, with collision-free IK at both ends; drops counted."""
    from datagen.problems import make_problems

    sb = load(cfg, "scenes", b)
    problems, drop_rows = [], []
    for i, scene in zip(sb["index"].tolist(), scenes_from_batch(sb)):
        made, drops = make_problems(scene, i, stage_rng(cfg, "problems", i), n=cfg.problems.n)
        problems += made
        drop_rows += [(i, reason, int(n)) for reason, n in sorted(drops.items()) if n]
    G = max([len(p.goal_ik) for p in problems], default=1)
    P = len(problems)
    goal_ik = np.zeros((P, G, 7))
    for j, p in enumerate(problems):
        goal_ik[j, : len(p.goal_ik)] = p.goal_ik
    return {"scene": np.array([p.scene for p in problems], np.int32).reshape(P),
            "start_q": np.array([p.start_q for p in problems], float).reshape(P, 7),
            "goal_pose": np.array([p.goal_pose for p in problems], float).reshape(P, 7),
            "goal_q": np.array([p.goal_q for p in problems], float).reshape(P, 7),
            "goal_ik": goal_ik, "n_goal_ik": np.array([len(p.goal_ik) for p in problems], np.int32).reshape(P),
            "origin": np.array([ORIGINS.index(p.origin) for p in problems], np.int8).reshape(P),
            # drops per (scene, reason): the stats command reports them per family
            "drop_scene": np.array([r[0] for r in drop_rows], np.int32),
            "drop_reasons": np.array([r[1] for r in drop_rows], dtype=str),
            "drop_counts": np.array([r[2] for r in drop_rows], np.int64)}


def _solve_one(cfg: RunConfig, scene: Scene, problem: Problem, k: int, checker) -> dict:
    """One problem through the expert; ground truth accepts. ``k``: its rank within its scene;
    ``checker()`` gives the scene's ground-truth checker (built on first use)."""
    from datagen.expert import solve

    rng = stage_rng(cfg, "solve", problem.scene, k)
    t0 = time.perf_counter()
    try:
        res = solve(problem, scene, rng, config=expert_config(cfg), accept=lambda traj: checker().accepts(traj),
                    use_graph=cfg.solve.use_graph)
    except Exception as e:  # a bug in one problem is recorded and counted, the batch goes on
        log.error("solve of scene %d problem %d raised:\n%s", problem.scene, k, traceback.format_exc())
        return {"solved": False, "reason": f"error: {type(e).__name__}", "solve_time": time.perf_counter() - t0}
    out = {"solved": res.trajectory is not None, "reason": res.reason if res.trajectory is None else "",
           "solve_time": res.solve_time, "iterations": res.iterations}
    if res.trajectory is not None:
        out.update(trajectory=np.asarray(res.trajectory.q, float), dt=float(res.trajectory.dt),
                   graph_planner=bool(res.trajectory.graph_planner))
    return out


def _solve_problems(cfg: RunConfig, b: int, todo: list[int]):
    """Yield ``(j, result)`` for the batch's problems ``todo`` (indices into the problems batch)."""
    from datagen.groundtruth import GroundTruthChecker

    scenes = dict(zip(load(cfg, "scenes", b)["index"].tolist(), scenes_from_batch(load(cfg, "scenes", b))))
    problems = problems_from_batch(load(cfg, "problems", b))
    rank = _rank_in_scene([p.scene for p in problems])
    checker = functools.lru_cache(maxsize=1)(lambda s: GroundTruthChecker(scenes[s]))  # problems come by scene
    for j in todo:
        p = problems[j]
        yield j, _solve_one(cfg, scenes[p.scene], p, rank[j], functools.partial(checker, p.scene))


def _rank_in_scene(scene_of: list[int]) -> list[int]:
    seen: dict[int, int] = {}
    out = []
    for s in scene_of:
        out.append(seen.get(s, 0))
        seen[s] = out[-1] + 1
    return out


def _solve_child(conn, cfg: RunConfig, b: int, todo: list[int]) -> None:
    _single_thread()
    try:
        for j, res in _solve_problems(cfg, b, todo):
            conn.send(("result", j, res))
    except BaseException:
        conn.send(("error", -1, traceback.format_exc()))
        raise
    finally:
        conn.close()


def _isolated_results(cfg: RunConfig, b: int, n: int) -> dict[int, dict]:
    """Solve problems 0..n-1 of batch ``b`` in child processes; a child killed by a signal costs the
    problem it was on (reason ``crash``) and a new child resumes after it."""
    ctx = multiprocessing.get_context(SOLVER_START_METHOD)
    if SOLVER_START_METHOD == "forkserver":
        # imported once in the fork server, not per child (trimesh alone takes seconds to import)
        ctx.set_forkserver_preload(["pipelines.stages", "datagen.expert", "datagen.groundtruth", "trimesh"])
    results: dict[int, dict] = {}
    while len(results) < n:
        todo = [j for j in range(n) if j not in results]
        recv, send = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_solve_child, args=(send, cfg, b, todo))
        child.start()
        send.close()
        error = None
        try:
            while True:
                kind, j, payload = recv.recv()
                if kind == "error":
                    error = payload
                else:
                    results[j] = payload
        except EOFError:
            pass
        child.join()
        if error is not None or child.exitcode > 0:
            raise RuntimeError(f"solve batch {b}: the solver process failed:\n{error or child.exitcode}")
        if child.exitcode < 0:
            j = next(j for j in todo if j not in results)
            log.error("solve batch %d: problem %d killed the solver (signal %d); recorded as crash",
                      b, j, -child.exitcode)
            results[j] = {"solved": False, "reason": "crash", "solve_time": 0.0}
    return results


def solve_stage(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    """Expert trajectories for batch ``b``'s problems; row j answers problem j of the problems batch."""
    n = len(load(cfg, "problems", b)["scene"])
    if cfg.solve.isolate and not multiprocessing.current_process().daemon:
        results = _isolated_results(cfg, b, n)
    else:  # a daemonic worker (a foreign dask cluster) may not have children: solve in-process
        results = dict(_solve_problems(cfg, b, list(range(n))))
    rows = [results[j] for j in range(n)]
    traj = np.zeros((n, T_WAYPOINTS, 7))
    for j, r in enumerate(rows):
        if r["solved"]:
            traj[j] = r["trajectory"]
    return {"solved": np.array([r["solved"] for r in rows], bool).reshape(n),
            "reason": np.array([r["reason"] for r in rows], dtype=str).reshape(n),
            "trajectory": traj, "dt": np.array([r.get("dt", 0.0) for r in rows], float).reshape(n),
            "graph_planner": np.array([r.get("graph_planner", False) for r in rows], bool).reshape(n),
            "solve_time": np.array([r["solve_time"] for r in rows], np.float32).reshape(n),
            "iterations": np.array([r.get("iterations", 0) for r in rows], np.int32).reshape(n)}


def render_scene(scene: Scene, goals: np.ndarray, rng: np.random.Generator,
                 rc: RenderConfig) -> tuple[list[View], np.ndarray]:
    """The views of one scene that show goals ``(P, 3)``: 12 cameras, keep up to ``rc.max_views``.

    Returns the kept views and ``(P, rc.max_views)`` int32 positions in them of the views showing
    each goal (-1 padded). Also used by ``seeder-data import`` so imported sets get the same views.
    """
    from render.cameras import sample_cameras
    from render.visibility import goal_visible, problem_views, select_views

    renderer = _renderer(rc.resolution)
    cams = sample_cameras(scene, rng, resolution=rc.resolution)
    views = [View(renderer.render(scene, K, T), K, T) for K, T in cams]
    visible = np.stack([goal_visible(v, goals, tol=rc.tol) for v in views])  # (12, P)
    kept = select_views(visible, rng, max_views=rc.max_views)
    return [views[k] for k in kept], problem_views(visible, kept, width=rc.max_views)


def render_stage(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    """12 cameras per scene, keep up to ``max_views`` that show solved goals; per solved problem the
    kept views (batch-local indices, -1 padded) that show its goal."""
    sb, pb, vb = load(cfg, "scenes", b), load(cfg, "problems", b), load(cfg, "solve", b)
    rc = cfg.render
    solved_scene = pb["scene"][vb["solved"]]
    goals = pb["goal_pose"][vb["solved"]][:, :3]
    depth, Ks, Ts, view_scene = [], [], [], []
    views_of = np.full((len(solved_scene), rc.max_views), -1, np.int32)
    for i, scene in zip(sb["index"].tolist(), scenes_from_batch(sb)):
        mine = np.flatnonzero(solved_scene == i)
        if len(mine) == 0:  # nothing solved here: no problem needs a view of this scene
            continue
        kept, local = render_scene(scene, goals[mine], stage_rng(cfg, "render", i), rc)
        views_of[mine] = np.where(local >= 0, local + len(view_scene), -1)
        for v in kept:
            view_scene.append(i)
            depth.append(depth_to_mm(v.depth))
            Ks.append(v.K)
            Ts.append(v.T_base_cam)
    backend = _renderer(rc.resolution).backend
    H = W = rc.resolution
    return {"view_scene": np.array(view_scene, np.int32), "depth": np.array(depth, np.uint16).reshape(-1, H, W),
            "K": np.array(Ks, float).reshape(-1, 3, 3), "T_base_cam": np.array(Ts, float).reshape(-1, 4, 4),
            "problem_views": views_of, "backend": np.array(backend)}


@functools.lru_cache(maxsize=2)
def _renderer(resolution: int):
    """One renderer per process and resolution: starting pybullet and its EGL plugin costs ~1 s."""
    from render.depth import DepthRenderer

    return DepthRenderer(resolution=resolution)


STAGE_FUNCTIONS = {"scenes": scenes_stage, "problems": problems_stage, "solve": solve_stage,
                   "render": render_stage}


def _single_thread() -> None:
    """One thread per worker for numpy's BLAS, numba and torch (workers are the parallelism)."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    if "numba" in sys.modules:
        sys.modules["numba"].set_num_threads(1)


def run_batch(cfg: RunConfig, stage: str, b: int) -> dict:
    """Compute and write one batch (the unit of work a dask task runs). Returns a small summary."""
    _single_thread()
    t0 = time.perf_counter()
    arrays = STAGE_FUNCTIONS[stage](cfg, b)
    write_batch(batch_path(cfg.work_dir, stage, b), arrays, batch_fingerprint(cfg, stage, b))
    summary = {"stage": stage, "batch": b, "seconds": time.perf_counter() - t0}
    if stage == "solve":
        summary["solved"] = int(arrays["solved"].sum())
        summary["problems"] = int(len(arrays["solved"]))
    return summary


# ---------------------------------------------------------------------------------------- pack
def pack(cfg: RunConfig, overwrite: bool = False) -> dict:
    """Build the zarr store at ``cfg.out`` from the finished batches; returns the ``counts`` attribute."""
    import importlib.metadata

    B = n_batches(cfg)
    scenes, scene_idx = [], []
    kmax = cmax = gmax = 0
    n_problems = n_views = 0
    unsolved: list[str] = []
    dropped: dict[str, int] = {}
    backends = set()
    train_traj = []
    for b in range(B):
        sb, pb, vb = load(cfg, "scenes", b), load(cfg, "problems", b), load(cfg, "solve", b)
        rb = load(cfg, "render", b)
        batch_scenes_ = scenes_from_batch(sb)
        scenes += batch_scenes_
        scene_idx += sb["index"].tolist()
        kmax = max([kmax] + [s.n_cuboids for s in batch_scenes_])
        cmax = max([cmax] + [s.n_cylinders for s in batch_scenes_])
        ok = vb["solved"]
        if ok.any():
            gmax = max(gmax, int(pb["n_goal_ik"][ok].max()))
        n_problems += int(ok.sum())
        n_views += len(rb["view_scene"])
        unsolved += vb["reason"][~ok].tolist()
        for r, n in zip(pb["drop_reasons"].tolist(), pb["drop_counts"].tolist()):
            dropped[r] = dropped.get(r, 0) + int(n)
        backends.add(str(rb["backend"]))
        split = dict(zip(sb["index"].tolist(), sb["split"].tolist()))
        train = np.array([split[s] == 0 for s in pb["scene"][ok].tolist()], bool)
        train_traj.append(vb["trajectory"][ok][train])
    if scene_idx != list(range(cfg.scenes.count)):
        raise RuntimeError("scene batches do not cover the scene range in order")
    splits = scene_split(cfg.seed, np.arange(cfg.scenes.count))
    graph = 0
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(scenes, kmax, cmax).items()}
    cols["scenes/split"] = splits
    counts = {"scenes": len(scenes), "problems": n_problems, "views": n_views,
              "unsolved": _tally(unsolved), "dropped": dict(sorted(dropped.items())),
              "scenes_per_kind": {k: int(np.sum(cols["scenes/kind"] == i)) for i, k in enumerate(SCENE_KINDS)}}
    attrs = {"schema": SCHEMA, "version": VERSION, "robot": robot_attrs(),
             "config": {k: v for k, v in to_dict(cfg).items() if k not in EXECUTION_KEYS},
             "seed": cfg.seed, "package_version": importlib.metadata.version("seeder"),
             "counts": counts, "render_backend": "+".join(sorted(backends)),
             "normalization": normalization(np.concatenate(train_traj) if train_traj else np.zeros((0, 32, 7)))}
    res = cfg.render.resolution
    writer = DatasetWriter(cfg.out, {"scenes": len(scenes), "problems": n_problems, "views": n_views},
                           {"K": kmax, "C": cmax, "G": max(gmax, 1), "M": cfg.render.max_views, "H": res, "W": res},
                           attrs, layout=cfg.pack, overwrite=overwrite)
    try:
        writer.append(cols)
        view_offset = 0
        for b in range(B):
            pb, vb, rb = load(cfg, "problems", b), load(cfg, "solve", b), load(cfg, "render", b)
            ok = vb["solved"]
            goal_ik = np.zeros((int(ok.sum()), max(gmax, 1), 7))
            goal_ik[:, : pb["goal_ik"].shape[1]] = pb["goal_ik"][ok][:, : max(gmax, 1)]
            pv = rb["problem_views"]
            graph += int(vb["graph_planner"][ok].sum())
            writer.append({
                "problems/scene": pb["scene"][ok], "problems/origin": pb["origin"][ok],
                "problems/start_q": pb["start_q"][ok], "problems/goal_pose": pb["goal_pose"][ok],
                "problems/goal_q": pb["goal_q"][ok], "problems/goal_ik": goal_ik,
                "problems/n_goal_ik": pb["n_goal_ik"][ok],
                "problems/trajectory": vb["trajectory"][ok].astype(np.float32), "problems/dt": vb["dt"][ok],
                "problems/graph_planner": vb["graph_planner"][ok], "problems/solve_time": vb["solve_time"][ok],
                "problems/iterations": vb["iterations"][ok],
                "problems/views": np.where(pv >= 0, pv + view_offset, -1).astype(np.int32),
                "views/scene": rb["view_scene"], "views/depth": rb["depth"], "views/K": rb["K"],
                "views/T_base_cam": rb["T_base_cam"]})
            view_offset += len(rb["view_scene"])
        counts["graph_planner"] = graph
        writer.root.attrs["counts"] = counts
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return counts


def _tally(reasons: list[str]) -> dict[str, int]:
    """Count reasons by kind: per-problem details in a trailing "(...)" are dropped."""
    kinds = [re.sub(r"\s*\(.*\)\s*$", "", r) for r in reasons]
    return {k: kinds.count(k) for k in sorted(set(kinds))}



def work_problem(cfg: RunConfig, j: int) -> tuple[Scene, Problem, list[View]]:
    """Problem ``j`` of a work folder (counting every sampled problem, batch by batch), its scene and
    the views that show its goal (none before the render stage, or if it was not solved)."""
    start = 0
    for b in range(n_batches(cfg)):
        pb = load(cfg, "problems", b)
        n = len(pb["scene"])
        if j < start + n:
            k = j - start
            sb = load(cfg, "scenes", b)
            problem = problems_from_batch(pb)[k]
            scene = scenes_from_batch(sb)[sb["index"].tolist().index(problem.scene)]
            views: list[View] = []
            if batch_status(cfg, "render", b) == "ok":
                solved = load(cfg, "solve", b)["solved"]
                rb = load(cfg, "render", b)
                if solved[k]:
                    row = rb["problem_views"][int(np.sum(solved[:k]))]
                    views = [View(depth_from_mm(rb["depth"][v]), rb["K"][v], rb["T_base_cam"][v])
                             for v in row if v >= 0]
            return scene, problem, views
        start += n
    raise IndexError(f"problem {j} out of range: the work folder has {start} problems")


def work_contents(cfg: RunConfig) -> tuple[dict[int, Scene], list[Problem], dict[int, dict[str, int]]]:
    """Scenes by index, every sampled problem, and drops per scene of a work folder's finished batches."""
    scenes: dict[int, Scene] = {}
    problems: list[Problem] = []
    drops: dict[int, dict[str, int]] = {}
    for b in range(n_batches(cfg)):
        if batch_status(cfg, "scenes", b) != "ok":
            continue
        sb = load(cfg, "scenes", b)
        scenes.update(zip(sb["index"].tolist(), scenes_from_batch(sb)))
        if batch_status(cfg, "problems", b) == "ok":
            pb = load(cfg, "problems", b)
            problems += problems_from_batch(pb)
            for s, r, n in zip(pb["drop_scene"].tolist(), pb["drop_reasons"].tolist(), pb["drop_counts"].tolist()):
                drops.setdefault(s, {})[r] = n
    return scenes, problems, drops
