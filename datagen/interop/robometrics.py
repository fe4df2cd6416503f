"""robometrics / cuRobo / VAMP problem sets (YAML): set name -> list of problems.

A problem: ``start`` (7), ``goal_pose {frame, position_xyz, quaternion_wxyz}``, ``goal_ik`` (list of 7),
``obstacles {cuboid: {name: {dims, pose}}, cylinder: {name: {radius, height, pose}}}``, pose = xyz + wxyz.
"""

from __future__ import annotations

import numpy as np

from datagen.interop import FormatError, ImportedSet, group_scenes, kind_of_label, numbers
from datagen.robot.model import hand_to_right_gripper, right_gripper_to_hand
from datagen.world.scene import Scene
from datagen.world.types import Problem

FRAMES = ("panda_hand", "right_gripper")


def _scene(kind: str, obstacles: dict, where: str) -> Scene:
    obstacles = obstacles or {}
    unknown = set(obstacles) - {"cuboid", "cylinder"}
    if unknown:
        raise FormatError(f"{where}: unknown obstacle type(s) {', '.join(sorted(unknown))} "
                          "(expected cuboid, cylinder)")
    cub = obstacles.get("cuboid") or {}
    cyl = obstacles.get("cylinder") or {}
    # Sorted by name so the same obstacles give the same scene whatever order the file lists them in.
    cposes = [numbers(cub[k].get("pose"), 7, f"{where} cuboid {k} pose") for k in sorted(cub)]
    cdims = [numbers(cub[k].get("dims"), 3, f"{where} cuboid {k} dims") for k in sorted(cub)]
    yposes = [numbers(cyl[k].get("pose"), 7, f"{where} cylinder {k} pose") for k in sorted(cyl)]
    radii = [float(numbers([cyl[k].get("radius")], 1, f"{where} cylinder {k} radius")[0]) for k in sorted(cyl)]
    heights = [float(numbers([cyl[k].get("height")], 1, f"{where} cylinder {k} height")[0]) for k in sorted(cyl)]
    cp = np.array(cposes).reshape(-1, 7)
    yp = np.array(yposes).reshape(-1, 7)
    return Scene(kind=kind, cuboid_centers=cp[:, :3], cuboid_dims=np.array(cdims).reshape(-1, 3),
                 cuboid_quats=cp[:, 3:], cylinder_centers=yp[:, :3], cylinder_radii=np.array(radii),
                 cylinder_heights=np.array(heights), cylinder_quats=yp[:, 3:])


def parse_robometrics(doc: object, path: str = "<yaml>") -> ImportedSet:
    """Problems of a loaded robometrics document; goals converted to ``panda_hand``."""
    if not isinstance(doc, dict) or not doc:
        raise FormatError(f"{path}: expected a mapping of problem-set names to lists of problems")
    scenes: list[Scene] = []
    rows = []
    for name, problems in doc.items():
        if not isinstance(problems, list):
            raise FormatError(f"{path}: set '{name}' must be a list of problems")
        for i, pr in enumerate(problems):
            where = f"{path}: {name}[{i}]"
            if not isinstance(pr, dict):
                raise FormatError(f"{where}: a problem must be a mapping")
            for key in ("start", "goal_pose", "obstacles"):
                if key not in pr:
                    raise FormatError(f"{where}: missing '{key}'")
            gp = pr["goal_pose"]
            frame = gp.get("frame", "panda_hand")
            if frame not in FRAMES:
                raise FormatError(f"{where}: unknown goal frame '{frame}' (expected {', '.join(FRAMES)})")
            pose = np.concatenate([numbers(gp.get("position_xyz"), 3, f"{where} goal position_xyz"),
                                   numbers(gp.get("quaternion_wxyz"), 4, f"{where} goal quaternion_wxyz")])
            if np.linalg.norm(pose[3:]) < 1e-6:  # before any frame change divides by it
                raise FormatError(f"{where}: goal orientation is a zero quaternion")
            if frame == "right_gripper":
                pose = right_gripper_to_hand(pose)
            ik = [numbers(g, 7, f"{where} goal_ik") for g in (pr.get("goal_ik") or [])]
            rows.append((str(name), numbers(pr["start"], 7, f"{where} start"), pose,
                         np.array(ik).reshape(-1, 7), _scene(kind_of_label(str(name)), pr["obstacles"], where)))
    keys = [r[4].kind.encode() + b"".join(getattr(r[4], f).tobytes() for f in (
        "cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers", "cylinder_radii",
        "cylinder_heights", "cylinder_quats")) for r in rows]
    firsts, owner = group_scenes(keys)
    scenes = [rows[i][4] for i in firsts]
    problems = [Problem(scene=int(owner[i]), start_q=r[1], goal_pose=r[2],
                        goal_q=r[3][0] if len(r[3]) else np.full(7, np.nan), goal_ik=r[3], origin="base")
                for i, r in enumerate(rows)]
    return ImportedSet(scenes, problems, [r[0] for r in rows])


def read_robometrics(path: str) -> ImportedSet:
    """Read a robometrics YAML file."""
    import yaml

    try:
        with open(path) as fh:
            # libyaml's loader where built in: 8x faster than the pure-Python one on MπNet's 1800 problems
            doc = yaml.load(fh, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except OSError as e:
        raise FormatError(f"{path}: cannot read ({e.strerror})") from None
    except yaml.YAMLError as e:
        raise FormatError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    return parse_robometrics(doc, path)


def to_robometrics(data: ImportedSet, frame: str = "right_gripper") -> dict:
    """The document for our problems, grouped by label; goals written in ``frame``."""
    if frame not in FRAMES:
        raise FormatError(f"unknown goal frame '{frame}' (expected {', '.join(FRAMES)})")
    doc: dict[str, list] = {}
    for p, label in zip(data.problems, data.labels):
        s = data.scenes[p.scene]
        # zero-padded names: the reader sorts by name, so cube02 must sort before cube10
        wk, wc = len(str(max(s.n_cuboids - 1, 0))), len(str(max(s.n_cylinders - 1, 0)))
        pose = hand_to_right_gripper(p.goal_pose) if frame == "right_gripper" else np.asarray(p.goal_pose)
        obstacles = {
            "cuboid": {f"cube{k:0{wk}d}": {"dims": s.cuboid_dims[k].tolist(),
                                    "pose": [*s.cuboid_centers[k].tolist(), *s.cuboid_quats[k].tolist()]}
                       for k in range(s.n_cuboids)},
            "cylinder": {f"cylinder{k:0{wc}d}": {"radius": float(s.cylinder_radii[k]),
                                          "height": float(s.cylinder_heights[k]),
                                          "pose": [*s.cylinder_centers[k].tolist(), *s.cylinder_quats[k].tolist()]}
                         for k in range(s.n_cylinders)},
        }
        doc.setdefault(label, []).append({
            "collision_buffer_ik": 0,
            "goal_ik": [g.tolist() for g in np.asarray(p.goal_ik).reshape(-1, 7)],
            "goal_pose": {"frame": frame, "position_xyz": pose[:3].tolist(), "quaternion_wxyz": pose[3:].tolist()},
            "obstacles": obstacles,
            "start": np.asarray(p.start_q).tolist(),
            "world_frame": "panda_link0",
        })
    return doc


def write_robometrics(path: str, data: ImportedSet, frame: str = "right_gripper") -> None:
    """Write our problems as a robometrics YAML file."""
    import yaml

    with open(path, "w") as fh:
        yaml.dump(to_robometrics(data, frame), fh, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper),
                  sort_keys=False)
