"""Scenes (with their target regions) and problems as a batch file's padded arrays, and back."""

from __future__ import annotations

import numpy as np

from datagen.store.dataset import scene_from_columns, scenes_to_columns
from datagen.world.scene import Scene, TargetRegion
from datagen.world.types import ORIGINS, Problem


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
