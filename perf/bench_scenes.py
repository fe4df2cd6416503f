"""Scene and problem generation figures (issue 3 goal: <= 0.5 s per scene, 15 problems, one core).

Besides wall time, each figure reports the process CPU time (``*_cpu_s``): on a shared machine
wall time mostly measures the neighbours, CPU time what one core would take.
"""

import functools
import time

import numpy as np

from datagen.scenes import make_scene
from datagen.scenes.problems import make_problems
from datagen.world.scene import KINDS
from perf import bench, median_time

SCENES = 4  # scene indices timed per family (scenes differ a lot in cost)
TARGET_S = 0.5


def _scenes(kind: str, check_reach: bool = True) -> list:
    return [make_scene(kind, 0, i, check_reach=check_reach) for i in range(SCENES)]


def _problems(scenes: list, kept: list) -> None:
    kept[:] = [len(make_problems(s, i, np.random.default_rng(i), n=5)[0]) for i, s in enumerate(scenes)]


def _timed(fn, n: int, warmup: int) -> tuple[float, float]:
    """(median wall s, median CPU s) of ``fn()``."""
    cpu = []

    def run():
        t0 = time.process_time()
        fn()
        cpu.append(time.process_time() - t0)

    wall, _ = median_time(run, n=n, warmup=warmup)
    return wall, float(np.median(cpu[warmup:]))


@bench("scene_generate")
def scene_generate():
    """Seconds per scene: geometry plus the IK reachability check, per family; median over families."""
    make_scene("cubby", 0, 0)  # compile the numba kernels outside the timing
    out, wall, cpu = {"n": 5}, [], []
    for kind in KINDS:
        w, c = _timed(functools.partial(_scenes, kind), n=5, warmup=0)
        geo, _ = _timed(functools.partial(_scenes, kind, False), n=5, warmup=1)
        out[f"{kind}_s"], out[f"{kind}_cpu_s"], out[f"{kind}_geometry_s"] = w / SCENES, c / SCENES, geo / SCENES
        wall.append(w / SCENES)
        cpu.append(c / SCENES)
    out["median_s"], out["median_cpu_s"] = float(np.median(wall)), float(np.median(cpu))
    return out


@bench("problems_per_scene")
def problems_per_scene():
    """Seconds of ``make_problems`` (N = 5: up to 15 problems with IK) per scene, per family; and
    scene + problems against the 0.5 s goal (``ratio`` on CPU time)."""
    make_scene("cubby", 0, 0)
    out, wall, cpu, total = {"n": 3}, [], [], []
    for kind in KINDS:
        kept: list = []
        w, c = _timed(functools.partial(_problems, _scenes(kind), kept), n=3, warmup=1)
        _, scene_cpu = _timed(functools.partial(_scenes, kind), n=3, warmup=0)
        out[f"{kind}_s"], out[f"{kind}_cpu_s"], out[f"{kind}_kept"] = w / SCENES, c / SCENES, sum(kept) / SCENES
        wall.append(w / SCENES)
        cpu.append(c / SCENES)
        total.append((c + scene_cpu) / SCENES)
    out["median_s"], out["median_cpu_s"] = float(np.median(wall)), float(np.median(cpu))
    out["scene_plus_problems_cpu_s"] = float(np.median(total))
    out["baseline"] = TARGET_S
    out["ratio"] = out["scene_plus_problems_cpu_s"] / TARGET_S
    return out
