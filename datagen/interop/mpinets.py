"""MπNet's HDF5 training files: padded obstacle arrays per row and a (N, 50, 7) solution per row.

No start/goal fields: start = ``trajectory[0]``, goal = FK(``trajectory[-1]``) in MπNet's
``right_gripper`` frame, converted here to ``panda_hand``. Files written by MπNet's own tools also carry
``goal_pose_right_gripper``; where present it is the goal (FK of the last row agrees with it when the
row ends at the goal, which the tests check on the shared fixtures).
"""

from __future__ import annotations

import numpy as np

from datagen.interop import FormatError, ImportedSet, group_scenes, kind_of_label
from datagen.robot.model import Robot, default_robot, hand_to_right_gripper, right_gripper_to_hand
from datagen.world.scene import Scene
from datagen.world.types import Problem

SOLUTION_KEYS = ("global_solutions", "hybrid_solutions")
MPINETS_STEPS = 50
_OBSTACLE_SHAPES = {
    "cuboid_centers": 3, "cuboid_dims": 3, "cuboid_quaternions": 4,
    "cylinder_centers": 3, "cylinder_radii": 1, "cylinder_heights": 1, "cylinder_quaternions": 4,
}


def _read(f, key: str, path: str) -> np.ndarray:
    if key not in f:
        raise FormatError(f"{path}: missing dataset '{key}'")
    return np.asarray(f[key][()])


def _row_scene(kind: str, a: dict[str, np.ndarray], i: int) -> Scene:
    # Padding rows are all zero; merged cubbies keep removed walls as zero-thickness boxes: drop both.
    dims = a["cuboid_dims"][i].astype(np.float64)
    keep = np.all(dims > 0, axis=1)
    radii = a["cylinder_radii"][i, :, 0].astype(np.float64)
    heights = a["cylinder_heights"][i, :, 0].astype(np.float64)
    ckeep = (radii > 0) & (heights > 0)
    return Scene(
        kind=kind,
        cuboid_centers=a["cuboid_centers"][i][keep].astype(np.float64),
        cuboid_dims=dims[keep],
        cuboid_quats=a["cuboid_quaternions"][i][keep].astype(np.float64),
        cylinder_centers=a["cylinder_centers"][i][ckeep].astype(np.float64),
        cylinder_radii=radii[ckeep],
        cylinder_heights=heights[ckeep],
        cylinder_quats=a["cylinder_quaternions"][i][ckeep].astype(np.float64),
    )


def read_mpinets(path: str, solutions: str = "global_solutions", robot: Robot | None = None) -> ImportedSet:
    """Read an MπNet HDF5 file. ``solutions`` picks the trajectory dataset (``global_solutions`` /
    ``hybrid_solutions``). Rows with identical obstacles become one scene."""
    import h5py

    if solutions not in SOLUTION_KEYS:
        raise FormatError(f"unknown solution dataset '{solutions}', expected one of {', '.join(SOLUTION_KEYS)}")
    robot = robot or default_robot()
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise FormatError(f"{path}: not a readable HDF5 file ({e})") from None
    with f:
        traj = _read(f, solutions, path).astype(np.float64)
        if traj.ndim != 3 or traj.shape[2] != 7 or traj.shape[1] < 2:
            raise FormatError(f"{path}: '{solutions}' must have shape (N, T, 7), got {traj.shape}")
        n = traj.shape[0]
        a = {}
        for key, last in _OBSTACLE_SHAPES.items():
            a[key] = _read(f, key, path)
            if a[key].ndim != 3 or a[key].shape[0] != n or a[key].shape[2] != last:
                raise FormatError(f"{path}: '{key}' must have shape ({n}, K, {last}), got {a[key].shape}")
        scene_type = ([s.decode() for s in f["scene_type"][()]] if "scene_type" in f else ["external"] * n)
        problem_type = ([s.decode() for s in f["problem_type"][()]] if "problem_type" in f else None)
        goal_rg = np.asarray(f["goal_pose_right_gripper"][()], np.float64) if "goal_pose_right_gripper" in f \
            else None
    # an empty problem type: the scene type is the whole set name (how sets not from MπNet are written)
    labels = [f"{scene_type[i]}_{problem_type[i]}" if problem_type and problem_type[i] else scene_type[i]
              for i in range(n)]

    def where(i: int) -> str:  # as datagen.interop.checked names a problem: <path>: <label>[<k-th of its set>]
        return f"{path}: {labels[i]}[{labels[:i].count(labels[i])}] (row {i})"

    bad = ~np.isfinite(traj).all(axis=(1, 2))
    if bad.any():
        raise FormatError(f"{where(int(np.argmax(bad)))}: '{solutions}' is not finite")
    for key in _OBSTACLE_SHAPES:  # a NaN size would drop its obstacle silently (padding is dropped)
        x = a[key].astype(np.float64)
        wrong = ~np.isfinite(x) | ((x < 0) if key in ("cuboid_dims", "cylinder_radii", "cylinder_heights") else False)
        bad = wrong.any(axis=(1, 2))
        if bad.any():
            i = int(np.argmax(bad))
            raise FormatError(f"{where(i)}: obstacle '{key}' holds {x[i][wrong[i]][0]}, not a finite"
                              f"{' non-negative' if key.endswith(('dims', 'radii', 'heights')) else ''} number")
    if goal_rg is None:
        goal_rg = hand_to_right_gripper(robot.ee_pose(traj[:, -1]))
    elif goal_rg.shape != (n, 7):
        raise FormatError(f"{path}: 'goal_pose_right_gripper' must have shape ({n}, 7), got {goal_rg.shape}")
    goal_hand = right_gripper_to_hand(goal_rg)
    keys = [b"".join(a[k][i].tobytes() for k in _OBSTACLE_SHAPES) + scene_type[i].encode() for i in range(n)]
    firsts, owner = group_scenes(keys)
    scenes = [_row_scene(kind_of_label(scene_type[i]), a, i) for i in firsts]
    problems = [Problem(scene=int(owner[i]), start_q=traj[i, 0], goal_pose=goal_hand[i], goal_q=traj[i, -1],
                        goal_ik=traj[i, -1][None], origin="base") for i in range(n)]
    return ImportedSet(scenes, problems, labels, traj)


def resample(q: np.ndarray, steps: int) -> np.ndarray:
    """Uniform-time linear resample of waypoints ``(T, 7)`` to ``(steps, 7)``, keeping both ends."""
    t_old = np.linspace(0.0, 1.0, len(q))
    t_new = np.linspace(0.0, 1.0, steps)
    return np.stack([np.interp(t_new, t_old, q[:, j]) for j in range(q.shape[1])], axis=1)


def write_mpinets(path: str, data: ImportedSet, solutions: str = "global_solutions",
                  robot: Robot | None = None) -> None:
    """Write problems in MπNet's schema. Trajectories (resampled to 50 steps) fill ``solutions``; without
    them the row is the straight line start → ``goal_q``, as MπNet's own problem files are."""
    import h5py

    if solutions not in SOLUTION_KEYS:
        raise FormatError(f"unknown solution dataset '{solutions}', expected one of {', '.join(SOLUTION_KEYS)}")
    robot = robot or default_robot()
    n = len(data.problems)
    kmax = max([s.n_cuboids for s in data.scenes] + [1])
    cmax = max([s.n_cylinders for s in data.scenes] + [1])
    arr = {"cuboid_centers": np.zeros((n, kmax, 3)), "cuboid_dims": np.zeros((n, kmax, 3)),
           "cuboid_quaternions": np.zeros((n, kmax, 4)), "cylinder_centers": np.zeros((n, cmax, 3)),
           "cylinder_radii": np.zeros((n, cmax, 1)), "cylinder_heights": np.zeros((n, cmax, 1)),
           "cylinder_quaternions": np.zeros((n, cmax, 4))}
    sol = np.zeros((n, MPINETS_STEPS, 7))
    for i, p in enumerate(data.problems):
        s = data.scenes[p.scene]
        k, c = s.n_cuboids, s.n_cylinders
        arr["cuboid_centers"][i, :k] = s.cuboid_centers
        arr["cuboid_dims"][i, :k] = s.cuboid_dims
        arr["cuboid_quaternions"][i, :k] = s.cuboid_quats
        arr["cylinder_centers"][i, :c] = s.cylinder_centers
        arr["cylinder_radii"][i, :c, 0] = s.cylinder_radii
        arr["cylinder_heights"][i, :c, 0] = s.cylinder_heights
        arr["cylinder_quaternions"][i, :c] = s.cylinder_quats
        q = data.trajectories[i] if data.trajectories is not None else np.stack([p.start_q, p.goal_q])
        sol[i] = resample(np.asarray(q, np.float64), MPINETS_STEPS)
    goal_rg = hand_to_right_gripper(np.stack([p.goal_pose for p in data.problems]))
    # scene_type is our family and problem_type the rest of the label; a label of no family of ours
    # (an external set) goes whole into scene_type, so reading the file back gives the same label
    kinds = [data.scenes[p.scene].kind for p in data.problems]
    ours = [lab.startswith(k + "_") and k != "external" for lab, k in zip(data.labels, kinds)]
    scene_types = [k if o else lab for lab, k, o in zip(data.labels, kinds, ours)]
    types = [lab[len(k) + 1:] if o else "" for lab, k, o in zip(data.labels, kinds, ours)]
    with h5py.File(path, "w") as f:
        for key, v in arr.items():
            f.create_dataset(key, data=v.astype(np.float32))
        f.create_dataset(solutions, data=sol.astype(np.float32))
        f.create_dataset("goal_pose_right_gripper", data=goal_rg)
        # fixed-length byte strings sized to the longest name (numpy sizes them), never truncated
        f.create_dataset("scene_type", data=np.array([k.encode() for k in scene_types], "S"))
        f.create_dataset("problem_type", data=np.array([t.encode() for t in types], "S"))
        f.create_dataset("scene_index", data=np.array([p.scene for p in data.problems], np.int32))
