"""BIT* figures: the graph fallback's lazy search (edge states in one batched call, the first solution's
edges certified after) against the search that certifies every edge it looks at, in the same run.

Problems: those of the expert's default mix (:func:`perf.bench_expert.problems`) whose straight line from
the start to the first goal IK state is invalid for the planning model, BIT*'s kind of problem.
"""

from __future__ import annotations

import time

import numpy as np

from perf import bench

N_PROBLEMS = 12
TIME_LIMIT = 5.0


def _hard_problems(n: int = N_PROBLEMS):
    from datagen.collision.planning import PlanningChecker
    from perf.bench_expert import problems

    out = []
    for scene, prob in problems():
        checker = PlanningChecker(scene)
        if len(prob.goal_ik) and not checker.motion_valid(prob.start_q, prob.goal_ik[0], resolution=0.02):
            out.append((scene, prob))
        if len(out) == n:
            break
    return out


@bench("bitstar_plan")
def bitstar_plan():
    """plan_bitstar (5 s, first solution, shortcut and resample) per problem: median wall time over all
    problems (a failure counts its full time) and the share solved, lazy against ``lazy=False``."""
    from datagen.collision.planning import PlanningChecker
    from datagen.planning.bitstar import plan_bitstar

    rows = {True: [], False: []}
    for k, (scene, prob) in enumerate(_hard_problems()):
        for lazy in (True, False):
            checker = PlanningChecker(scene)
            checker.config_valid(prob.goal_ik)  # builds the precise tier outside the timing
            t0 = time.perf_counter()
            path = plan_bitstar(prob.start_q, prob.goal_ik, checker, TIME_LIMIT, rng=np.random.default_rng(k),
                                lazy=lazy)
            rows[lazy].append((time.perf_counter() - t0, path is not None))
    t, ok = (np.array([r[i] for r in rows[True]]) for i in (0, 1))
    bt, bok = (np.array([r[i] for r in rows[False]]) for i in (0, 1))
    med, base = float(np.median(t)), float(np.median(bt))
    return {"median_s": med, "n": len(t), "solved": float(ok.mean()), "p98_s": float(np.percentile(t, 98)),
            "baseline": base, "baseline_solved": float(bok.mean()),
            "baseline_p98_s": float(np.percentile(bt, 98)), "ratio": med / base}
