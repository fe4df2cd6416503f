"""Expert quality on the default mix: share solved per scene family, share that needed BIT*, reasons.

    .venv/bin/python scripts/expert_quality.py --scenes 13 --seed 0     # ≥ 200 problems (the issue's figure)
    .venv/bin/python scripts/expert_quality.py --scenes 4 --per-scene 5 # a quick look (20 problems)

Scenes come round-robin from the four families (``make_scene(kind, seed, i)``), problems from
``make_problems``; every trajectory is accepted by the ground-truth checker and re-checked here.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter, defaultdict

import numpy as np

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.planning.expert import ExpertConfig, solve
from datagen.scenes import make_scene
from datagen.scenes.problems import make_problems
from datagen.world.scene import KINDS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=13, help="scenes in total, round-robin over the families")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-scene", type=int, default=0, help="solve at most this many problems per scene (0: all)")
    args = ap.parse_args()
    ss = np.random.SeedSequence(args.seed)
    per = defaultdict(lambda: [0, 0, 0])  # kind -> solved, graph, total
    reasons, times = Counter(), []
    n = 0
    for i, child in enumerate(ss.spawn(args.scenes)):
        kind = KINDS[i % len(KINDS)]
        scene = make_scene(kind, args.seed, i // len(KINDS))
        prob_rng, solve_rng = (np.random.default_rng(s) for s in child.spawn(2))
        problems, _ = make_problems(scene, i, prob_rng)
        gt = GroundTruthChecker(scene)
        for prob in problems[: args.per_scene or None]:
            t0 = time.perf_counter()
            res = solve(prob, scene, solve_rng, ExpertConfig(), accept=gt.accepts)
            times.append(time.perf_counter() - t0)
            row = per[kind]
            row[2] += 1
            n += 1
            if res.trajectory is not None:
                assert gt.check_trajectory(res.trajectory.q, dt=res.trajectory.dt).ok, "accepted trajectory fails"
                row[0] += 1
                row[1] += res.graph_planner
            else:
                reasons[res.reason] += 1
            print(f"{n:4d} {kind:13s} {res.solve_time:6.2f} s  graph={int(res.graph_planner)}  "
                  f"{res.reason or 'solved'}", flush=True)
    total = np.sum([v for v in per.values()], axis=0)
    print("\nfamily         solved   graph   problems")
    for kind, (s, g, t) in sorted(per.items()):
        print(f"{kind:13s} {s / t:7.1%} {g / t:7.1%} {t:8d}")
    print(f"{'all':13s} {total[0] / total[2]:7.1%} {total[1] / total[2]:7.1%} {total[2]:8d}")
    print(f"solve time: median {np.median(times):.2f} s, p98 {np.percentile(times, 98):.2f} s")
    for r, c in reasons.most_common():
        print(f"  {c:4d} × {r}")


if __name__ == "__main__":
    main()
