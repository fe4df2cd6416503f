"""Expert-solver figures: one optimizer iteration, a full solve, and the BIT* fallback against BIT* alone.

Problems come from the default scene mix (``make_scene`` / ``make_problems``, root seed 0); every
solve is judged by the ground truth, as in data generation.
"""

from __future__ import annotations

import functools
import time

import numpy as np

from perf import bench, median_time

N_SCENES = 1  # per family: 4 scenes, ~60 problems


@functools.lru_cache(maxsize=1)
def problems(n_scenes: int = N_SCENES):
    """[(scene, problem)] of the default mix, deterministic."""
    from datagen.scenes import make_scene
    from datagen.scenes.problems import make_problems
    from datagen.world.scene import KINDS

    out = []
    for kind in KINDS:
        for i in range(n_scenes):
            scene = make_scene(kind, 0, i)
            probs, _ = make_problems(scene, i, np.random.default_rng(np.random.SeedSequence([0, i, len(out)])))
            out += [(scene, p) for p in probs]
    return out


def ground_truth(scene):
    from datagen.collision.groundtruth import GroundTruthChecker

    return GroundTruthChecker(scene).accepts


@bench("optimizer_iteration_12x32")
def optimizer_iteration():
    """One L-BFGS iteration of 12 seeds on perf's first problem (collision cost in float64, the default),
    beside the same iterations with the cost in float32, in the same run; aim 3 ms."""
    from datagen.collision.planning import PlanningChecker
    from datagen.planning.optimizer import OptimizerConfig, jitter, linear_seeds, optimize

    scene, prob = problems()[0]
    checker, checker32 = PlanningChecker(scene), PlanningChecker(scene, cost_dtype=np.float32)
    lines = linear_seeds(prob.start_q, prob.goal_ik[:4])
    seeds = np.concatenate([lines, jitter(lines, 12 - len(lines), np.random.default_rng(0))])
    iters, n = 20, 10
    cfg = OptimizerConfig(iterations=iters, tol=-1.0)  # never stops early: a fixed iteration count
    med, ts = median_time(lambda: optimize(seeds, prob.start_q, prob.goal_pose, checker, cfg), n=n)
    med32, ts32 = median_time(lambda: optimize(seeds, prob.start_q, prob.goal_pose, checker32, cfg), n=n)
    Q = np.repeat(seeds, len(cfg.line_search), axis=0)
    coll, _ = median_time(lambda: checker.trajectory_cost(Q, activation=cfg.activation, swept=cfg.swept), n=n)
    coll32, _ = median_time(lambda: checker32.trajectory_cost(Q, activation=cfg.activation, swept=cfg.swept), n=n)
    return {"median_s": med / iters, "p98_s": float(np.percentile(ts, 98)) / iters, "n": n, "iterations": iters,
            "seeds": 12, "line_search_scales": len(cfg.line_search), "collision_cost_s": coll,
            "float32_s": med32 / iters, "float32_p98_s": float(np.percentile(ts32, 98)) / iters,
            "float32_ratio": med32 / med, "float32_collision_cost_s": coll32, "aim_s": 0.003}


def _solve_all(config, use_graph=True):
    from datagen.planning.expert import solve

    rows = []
    for k, (scene, prob) in enumerate(problems()):
        res = solve(prob, scene, np.random.default_rng(k), config, accept=ground_truth(scene), use_graph=use_graph)
        rows.append((scene.kind, res))
    return rows


@bench("expert_solve")
def expert_solve():
    from datagen.planning.expert import ExpertConfig

    rows = _solve_all(ExpertConfig())
    t = np.array([r.solve_time for _, r in rows])
    solved = np.array([r.trajectory is not None for _, r in rows])
    graph = np.array([r.graph_planner for _, r in rows])
    linear = solved & ~graph
    return {"median_s": float(np.median(t[linear])) if linear.any() else float("nan"), "n": int(linear.sum()),
            "p98_s": float(np.percentile(t[linear], 98)) if linear.any() else float("nan"),
            "all_median_s": float(np.median(t)), "all_p98_s": float(np.percentile(t, 98)),
            "problems": len(rows), "solved": float(solved.mean()), "graph_share": float(graph.mean()),
            "aim_s": 0.3}


@bench("bitstar_fallback")
def bitstar_fallback():
    """The graph path alone (attempts=0: BIT* seeds -> optimizer -> checks) on every problem, against
    BIT* alone (simplified and toppra-retimed, judged by the same ground truth) as the baseline."""
    from datagen.collision.planning import PlanningChecker
    from datagen.planning.bitstar import plan_bitstar
    from datagen.planning.expert import ExpertConfig
    from datagen.planning.timing import retime
    from datagen.robot.model import default_robot
    from datagen.world.types import Trajectory

    rows = _solve_all(ExpertConfig(attempts=0))
    t = np.array([r.solve_time for _, r in rows])
    ok = np.array([r.trajectory is not None for _, r in rows])
    base_t, base_ok = [], []
    lim = default_robot().limits
    for k, (scene, prob) in enumerate(problems()):
        t0 = time.perf_counter()
        checker = PlanningChecker(scene)
        path = plan_bitstar(prob.start_q, prob.goal_ik, checker, rng=np.random.default_rng(k))
        good = False
        if path is not None:
            q, dt = retime(path, lim)
            good = ground_truth(scene)(Trajectory(q, dt))[0]
        base_t.append(time.perf_counter() - t0)
        base_ok.append(good)
    base = float(np.median(base_t))
    med = float(np.median(t))
    return {"median_s": med, "n": len(rows), "solved": float(ok.mean()), "baseline": base,
            "baseline_solved": float(np.mean(base_ok)), "ratio": med / base, "aim_s": 1.0}
