"""The dataset pipeline's four stages: scenes → problems → solve → render (then :mod:`pipelines.pack`).

Each stage maps (config, batch index) to one ``.npz`` batch file of arrays (:mod:`pipelines.batches`),
a pure function: every random choice comes from :func:`pipelines.batches.stage_rng`, never from
worker, batch size or order, so reruns, resumes and any number of workers give the same bytes
(``problems/solve_time``, a measurement, excepted).

Solving runs in a child process per batch (``solve.isolate``): if native code (OMPL, FCL) kills
it, the problem in flight is recorded as unsolved with reason ``crash`` and a fresh child carries
on with the rest — a crash loses one problem, never the stage.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import multiprocessing
import sys
import time
import traceback

import numpy as np

from datagen.runtime.threads import one_thread_per_process
from datagen.store.dataset import depth_to_mm, scene_split
from datagen.world.scene import Scene
from datagen.world.types import ORIGINS, T_WAYPOINTS, Problem
from pipelines.batches import batch_fingerprint, batch_path, batch_scenes, load, scene_kind, stage_rng, write_batch
from pipelines.config import RunConfig, expert_config
from pipelines.encoding import problems_from_batch, scenes_from_batch, scenes_to_batch

# Solver children start from a clean single-threaded fork server: forking a dask worker (threads) is unsafe.
SOLVER_START_METHOD = "forkserver"
log = logging.getLogger("seeder.pipeline")
# A stage may return this key beside its arrays: CPU seconds its child processes spent, counted in the
# batch's cost (run_batch), not stored as data.
CHILD_CPU = "__child_cpu_seconds__"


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
    from datagen.scenes.problems import make_problems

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
    from datagen.planning.expert import solve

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
    from datagen.collision.groundtruth import GroundTruthChecker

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
    one_thread_per_process()
    try:
        for j, res in _solve_problems(cfg, b, todo):
            conn.send(("result", j, res))
        conn.send(("cpu", -1, time.process_time()))
    except BaseException:
        conn.send(("error", -1, traceback.format_exc()))
        raise
    finally:
        conn.close()


@contextlib.contextmanager
def _main_hidden():
    """While a solver child starts, the parent's ``__main__`` names no file or module, so the child does
    not re-run the parent's main script before its target (for ``seeder-data`` that is the CLI's imports,
    ~2 core-s a batch, 30–40 % of the solve stage). Preloading ``"__main__"`` in the fork server is the
    documented way, but it has never taken effect on the Pythons we support (CPython gh-137996); the
    target lives in this module, which the fork server preloads."""
    main = sys.modules["__main__"]
    saved = {k: main.__dict__.pop(k) for k in ("__file__", "__spec__") if k in main.__dict__}
    main.__spec__ = None
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


def _isolated_results(cfg: RunConfig, b: int, n: int) -> tuple[dict[int, dict], float]:
    """Solve problems 0..n-1 of batch ``b`` in child processes; a child killed by a signal costs the
    problem it was on (reason ``crash``) and a new child resumes after it. Also returns the CPU seconds
    the children reported (a killed child's are lost)."""
    ctx = multiprocessing.get_context(SOLVER_START_METHOD)
    if SOLVER_START_METHOD == "forkserver":
        # imported once in the fork server, not per child (trimesh alone takes seconds to import)
        ctx.set_forkserver_preload(["pipelines.stages", "datagen.planning.expert", "datagen.collision.groundtruth",
                                    "trimesh", "datagen.planning.warm"])
    results: dict[int, dict] = {}
    cpu = 0.0
    while len(results) < n:
        todo = [j for j in range(n) if j not in results]
        recv, send = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_solve_child, args=(send, cfg, b, todo))
        with _main_hidden():
            child.start()
        send.close()
        error = None
        try:
            while True:
                kind, j, payload = recv.recv()
                if kind == "error":
                    error = payload
                elif kind == "cpu":
                    cpu += payload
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
    return results, cpu


def solve_stage(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    """Expert trajectories for batch ``b``'s problems; row j answers problem j of the problems batch."""
    n = len(load(cfg, "problems", b)["scene"])
    child_cpu = 0.0
    if cfg.solve.isolate and not multiprocessing.current_process().daemon:
        results, child_cpu = _isolated_results(cfg, b, n)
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
            "iterations": np.array([r.get("iterations", 0) for r in rows], np.int32).reshape(n),
            CHILD_CPU: np.array(child_cpu)}


def render_stage(cfg: RunConfig, b: int) -> dict[str, np.ndarray]:
    """Per scene with solved problems the views :func:`render.scene_views.render_scene` keeps (up to
    ``max_views`` covering the solved goals); per solved problem the kept views (batch-local indices, -1
    padded) that show its goal."""
    from render.scene_views import render_scene, view_renderer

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
        sv = render_scene(scene, goals[mine], stage_rng(cfg, "render", i), resolution=rc.resolution,
                          max_views=rc.max_views, tol=rc.tol)
        views_of[mine] = np.where(sv.problem_views >= 0, sv.problem_views + len(view_scene), -1)
        for v in sv.views:
            view_scene.append(i)
            depth.append(depth_to_mm(v.depth))
            Ks.append(v.K)
            Ts.append(v.T_base_cam)
    backend = view_renderer(rc.resolution).backend
    H = W = rc.resolution
    return {"view_scene": np.array(view_scene, np.int32), "depth": np.array(depth, np.uint16).reshape(-1, H, W),
            "K": np.array(Ks, float).reshape(-1, 3, 3), "T_base_cam": np.array(Ts, float).reshape(-1, 4, 4),
            "problem_views": views_of, "backend": np.array(backend)}


STAGE_FUNCTIONS = {"scenes": scenes_stage, "problems": problems_stage, "solve": solve_stage,
                   "render": render_stage}


def run_batch(cfg: RunConfig, stage: str, b: int) -> dict:
    """Compute and write one batch (the unit of work a dask task runs). Returns a small summary."""
    one_thread_per_process()
    t0, cpu0 = time.perf_counter(), time.process_time()
    arrays = STAGE_FUNCTIONS[stage](cfg, b)
    cpu = time.process_time() - cpu0 + float(arrays.pop(CHILD_CPU, 0.0))
    write_batch(batch_path(cfg.work_dir, stage, b), arrays, batch_fingerprint(cfg, stage, b), cpu_seconds=cpu)
    summary = {"stage": stage, "batch": b, "seconds": time.perf_counter() - t0, "cpu_seconds": cpu}
    if stage == "solve":
        summary["solved"] = int(arrays["solved"].sum())
        summary["problems"] = int(len(arrays["solved"]))
    return summary
