"""Problem sets in the formats researchers exchange: MπNet's HDF5 and robometrics / cuRobo YAML.

Readers return an :class:`ImportedSet`; writers take the same. Frames: files may carry goals in MπNet's
``right_gripper`` frame; inside seeder every goal is ``panda_hand``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.scene import KINDS, Scene
from datagen.types import Problem


class FormatError(ValueError):
    """A file that does not follow the format it claims; the message names the problem."""


@dataclass(frozen=True)
class ImportedSet:
    """Scenes and problems read from a file.

    ``labels (P,)`` the problem-set name of each problem (robometrics set, or MπNet
    ``<scene_type>_<problem_type>``); ``trajectories`` ``(P, T, 7)`` where the file has them, else None.
    """

    scenes: list[Scene]
    problems: list[Problem]
    labels: list[str]
    trajectories: np.ndarray | None = None


def kind_of_label(label: str) -> str:
    """Our scene family for a set or scene-type name (longest matching prefix), else ``external``."""
    for kind in sorted(KINDS, key=len, reverse=True):
        if label == kind or label.startswith(kind + "_"):
            return kind
    return "external"


def group_scenes(keys: list[bytes]) -> tuple[list[int], np.ndarray]:
    """Rows with identical obstacle bytes share a scene: first row of each scene, and row -> scene ``(N,)``."""
    first: dict[bytes, int] = {}
    owner = np.empty(len(keys), np.int64)
    firsts: list[int] = []
    for i, k in enumerate(keys):
        if k not in first:
            first[k] = len(firsts)
            firsts.append(i)
        owner[i] = first[k]
    return firsts, owner
