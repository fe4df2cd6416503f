"""MπNet's scene families as pure functions of (root seed, scene index), and problem sampling above them.

``make_scene(kind, root_seed, index)`` draws scene ``index`` of ``kind`` from its own seed
``SeedSequence([root_seed, index, KIND_CODES[kind], attempt])``: the same call gives the same scene
on any machine or worker, whatever else was generated. A degenerate draw (objects that do not fit,
a dresser with one drawer, a primitive at the robot's base, targets the robot cannot reach) bumps
``attempt`` and draws again, so it is never returned.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from datagen.scenes import cubby, dresser, tabletop
from datagen.scenes.common import BASE_KEEPOUT_RADIUS, base_clearance
from datagen.world.scene import KINDS, Scene

# Stable codes mixed into each family's seed (never reorder: they define the datasets).
KIND_CODES = {"cubby": 1, "merged_cubby": 2, "tabletop": 3, "dresser": 4}
GENERATORS: dict[str, Callable[[np.random.Generator], Scene | None]] = {
    "cubby": cubby.generate,
    "merged_cubby": cubby.generate_merged,
    "tabletop": tabletop.generate,
    "dresser": dresser.generate,
}
MAX_ATTEMPTS = 200

__all__ = ["KINDS", "KIND_CODES", "make_scene", "check_kind"]


def check_kind(kind: str) -> str:
    """``kind`` if it names a scene family, else a one-line ValueError listing them."""
    if kind not in GENERATORS:
        raise ValueError(f"unknown scene kind {kind!r}: expected one of {', '.join(KINDS)}")
    return kind


def _check_seed(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def make_scene(kind: str, root_seed: int, index: int, check_reach: bool = True, robot=None) -> Scene:
    """Scene ``index`` of family ``kind`` under ``root_seed``.

    With ``check_reach`` the scene keeps only target regions where a sampled pose has a
    collision-free IK solution, and is redrawn when too few remain
    (:func:`datagen.scenes.problems.reachable_scene`); without it only the geometry is checked (fast).
    """
    check_kind(kind)
    root_seed, index = _check_seed("root_seed", root_seed), _check_seed("index", index)
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng(np.random.SeedSequence([root_seed, index, KIND_CODES[kind], attempt]))
        scene = GENERATORS[kind](rng)
        if scene is None or base_clearance(scene) < BASE_KEEPOUT_RADIUS:
            continue
        if check_reach:
            from datagen.scenes.problems import reachable_scene

            scene = reachable_scene(scene, rng, robot)
            if scene is None:
                continue
        return scene
    raise RuntimeError(f"no valid {kind} scene after {MAX_ATTEMPTS} draws (root_seed={root_seed}, index={index})")
