"""Small stores for benchmark tests, written directly (no pipeline run): problems near the neutral pose
in scenes holding one box out of the arm's way, straight lines as their trajectories, no views (runs on
them use the mesh observation)."""

import numpy as np

from datagen.robot.model import NEUTRAL_Q, default_robot
from datagen.store.dataset import ARRAYS, DatasetWriter, scenes_to_columns
from datagen.store.splits import SPLITS
from datagen.world.scene import Cuboid, Scene


def write_store(path: str, kinds: list[str], per_scene: int, labels: list[str] | None = None,
                scene_label: list[int] | None = None) -> str:
    """A test-split store at ``path``: a scene per entry of ``kinds`` (its family), ``per_scene`` problems
    each. With ``labels``, an imported store's: problem set names, scene ``i``'s problems in set
    ``labels[scene_label[i]]``, nothing flagged."""
    from pipelines.interop import extra_arrays

    robot = default_robot()
    box = [Cuboid(np.array([-0.6, 0.0, 0.2]), np.array([0.1, 0.1, 0.1]))]
    scenes = [Scene.from_primitives(k, box) for k in kinds]
    cols = {f"scenes/{k}": v for k, v in scenes_to_columns(scenes).items()}
    cols["scenes/split"] = np.full(len(scenes), SPLITS.index("test"))
    P = per_scene * len(scenes)
    q0 = np.tile(NEUTRAL_Q, (P, 1))
    q1 = q0 + np.random.default_rng(0).uniform(-0.3, 0.3, (P, 7))
    blocks = {**cols, "problems/scene": np.repeat(np.arange(len(scenes)), per_scene),
              "problems/origin": np.zeros(P), "problems/start_q": q0, "problems/goal_pose": robot.ee_pose(q1),
              "problems/goal_q": q1, "problems/goal_ik": q1[:, None], "problems/n_goal_ik": np.ones(P),
              "problems/trajectory": np.linspace(q0, q1, 32, axis=1), "problems/dt": np.full(P, 0.1),
              "problems/graph_planner": np.zeros(P), "problems/solve_time": np.zeros(P),
              "problems/iterations": np.zeros(P), "problems/views": np.full((P, 4), -1),
              "views/scene": np.zeros(0), "views/depth": np.zeros((0, 16, 16)), "views/K": np.zeros((0, 3, 3)),
              "views/T_base_cam": np.zeros((0, 4, 4))}
    extra, config = {}, {"note": "test store"}
    if labels is not None:
        extra = extra_arrays(labels)
        blocks |= {"problems/label": np.repeat(scene_label, per_scene), "problems/source_row": np.arange(P),
                   **{k: np.zeros(P) for k in extra if k.endswith(("collides", "limits"))}}
        config = {"import": {"format": "robometrics", "split": "test"}}
    specs = {**ARRAYS, **extra}
    w = DatasetWriter(path, {"scenes": len(scenes), "problems": P, "views": 0},
                      {"K": 1, "C": 0, "G": 1, "M": 4, "H": 16, "W": 16},
                      {"schema": "seeder-dataset", "version": 1, "seed": 0, "config": config}, extra=extra)
    w.append({k: np.asarray(v, dtype=specs[k].dtype) for k, v in blocks.items()})
    w.close()
    return path
