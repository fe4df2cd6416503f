"""MoveIt planning scenes and motion plan requests (YAML), the form MotionBenchMaker ships its problems in.

A problem ``NNNN`` is two files in its set's folder: ``sceneNNNN.yaml``, a ``moveit_msgs/PlanningScene``
(``world.collision_objects[]``, each ``primitives[]`` at ``primitive_poses[]``, after an optional object
``pose``), and ``requestNNNN.yaml``, a ``moveit_msgs/MotionPlanRequest`` whose goal is a joint
configuration. Quaternions are x y z w in the files, w x y z here; a cylinder's ``dimensions`` are
[height, radius] (``shape_msgs/SolidPrimitive``). Input is a folder of pairs, a folder of such folders
(set name = folder name), or a ``.tar.bz2`` of them as MotionBenchMaker / VAMP ship it, read in memory.
"""

from __future__ import annotations

import bz2
import os
import re
import tarfile
from pathlib import PurePosixPath

import numpy as np

from datagen.interop import FormatError, ImportedSet, group_scenes, kind_of_label, numbers
from datagen.robot.model import Robot, default_robot
from datagen.robot.transforms import matrix_to_pose, pose_to_matrix
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.types import Problem

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
PAIR_FILE = re.compile(r"(scene|request)(\d+)\.yaml")
# A MotionBenchMaker scene is ~5 kB and the whole Panda archive ~7 MB unpacked: generous caps on a user file.
MAX_FILE_BYTES = 16 << 20
MAX_ARCHIVE_BYTES = 1 << 30
# shape_msgs/SolidPrimitive type codes, for files that give the number instead of the name.
PRIMITIVE_CODES = {1: "box", 2: "sphere", 3: "cylinder", 4: "cone"}
# The Panda's allowed collision matrix as MotionBenchMaker's scenes carry it (robowflex_resources' SRDF).
# MoveIt replaces its matrix with the scene's, so a scene written without one reports self-collisions.
ACM_LINKS = ("panda_hand", "panda_leftfinger", "panda_link0", "panda_link1", "panda_link2", "panda_link3",
             "panda_link4", "panda_link5", "panda_link6", "panda_link7", "panda_rightfinger")
ACM_ROWS = ("01000110111", "10000110111", "00011110000", "00101110000", "00110110100", "11111011111",
            "11111101111", "00000110100", "11001111011", "11000110101", "11000110110")
# MotionBenchMaker's attempts and time limit; full velocity / acceleration scaling (its 0 means the same).
REQUEST_SETTINGS = {"group_name": "panda_arm", "num_planning_attempts": 2, "allowed_planning_time": 60,
                    "max_velocity_scaling_factor": 1.0, "max_acceleration_scaling_factor": 1.0}
_WORLD_FRAMES = ("", "world", "/world", "panda_link0")


# -------------------------------------------------------------------------------------- parsing
def _get(doc, *keys):
    """``doc[k1][k2]...``, None where a level is missing or not a mapping."""
    for k in keys:
        doc = doc.get(k) if isinstance(doc, dict) else None
    return doc


def _point(x, keys: str, what: str) -> np.ndarray:
    """A list of numbers, or a mapping with ``keys`` (``xyz``, ``xyzw``): robowflex reads both."""
    return numbers([x.get(k) for k in keys] if isinstance(x, dict) else x, len(keys), what)


def _pose(doc, what: str) -> np.ndarray:
    """A ``geometry_msgs/Pose`` (position, orientation x y z w) as a 4x4 matrix."""
    if not isinstance(doc, dict):
        raise FormatError(f"{what}: expected a pose with position and orientation, got {doc!r}")
    xyz = _point(doc.get("position"), "xyz", f"{what} position")
    x, y, z, w = _point(doc.get("orientation"), "xyzw", f"{what} orientation")
    if np.hypot(np.hypot(x, y), np.hypot(z, w)) < 1e-9:
        raise FormatError(f"{what} orientation: a zero quaternion")
    return pose_to_matrix(np.array([*xyz, w, x, y, z]))


def _primitive(prim, where: str) -> tuple[str, np.ndarray]:
    """``(type, dimensions)`` of a box or cylinder; a sphere or any other type is refused."""
    if not isinstance(prim, dict):
        raise FormatError(f"{where}: a primitive must be a mapping, got {prim!r}")
    t = prim.get("type")
    name = PRIMITIVE_CODES.get(t, t) if isinstance(t, int) else str(t).lower()
    if name == "sphere":
        raise FormatError(f"{where} is a sphere: spheres are not a primitive of seeder scenes yet "
                          "(boxes and cylinders only)")
    if name not in ("box", "cylinder"):
        raise FormatError(f"{where}: unknown primitive type {t!r} (expected box, cylinder)")
    dims = numbers(prim.get("dimensions"), 3 if name == "box" else 2, f"{where} {name} dimensions")
    if np.any(dims <= 0):
        raise FormatError(f"{where} {name} dimensions: expected positive sizes, got {dims.tolist()}")
    return name, dims


def _base_at_origin(robot_state, where: str) -> None:
    """Refuse a robot state whose ``virtual_joint`` (or any multi-DOF joint) moves the base: our scenes
    are in the base frame, and MotionBenchMaker's base sits at the world origin."""
    names = _get(robot_state, "multi_dof_joint_state", "joint_names") or []
    for name, tf in zip(names, _get(robot_state, "multi_dof_joint_state", "transforms") or []):
        T = _pose({"position": _get(tf, "translation"), "orientation": _get(tf, "rotation")}, f"{where} {name}")
        if not np.allclose(T, np.eye(4), atol=1e-9):
            raise FormatError(f"{where} {name} moves the robot base off the world origin (not supported)")


def _fixed_frames_identity(transforms, where: str) -> None:
    """Refuse ``fixed_frame_transforms`` that offset a frame: the objects are read in the world frame as
    written, so an offset would misplace every one of them."""
    if transforms is None:
        return
    if not isinstance(transforms, list):
        raise FormatError(f"{where}: expected a list of transforms")
    for i, tf in enumerate(transforms):
        name = f"'{_get(tf, 'child_frame_id') or i}'" if isinstance(tf, dict) else str(i)
        t = _get(tf, "transform") if isinstance(tf, dict) else None
        T = _pose({"position": _get(t, "translation"), "orientation": _get(t, "rotation")}, f"{where} {name}")
        if not np.allclose(T, np.eye(4), atol=1e-9):
            raise FormatError(f"{where} {name} is not the identity: frames offset from the world are not supported")


def parse_scene(doc: object, path: str = "<scene>", kind: str = "external") -> Scene:
    """A loaded ``sceneNNNN.yaml``: its boxes and cylinders in the robot base frame, in file order.

    World-frame objects only, with the robot base at the world origin, as MotionBenchMaker writes
    them; anything else is a FormatError rather than misplaced geometry.
    """
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: expected a MoveIt planning scene (a mapping)")
    _base_at_origin(doc.get("robot_state"), f"{path}: robot_state")
    _fixed_frames_identity(doc.get("fixed_frame_transforms"), f"{path}: fixed_frame_transforms")
    objects = _get(doc, "world", "collision_objects") or []
    if not isinstance(objects, list):
        raise FormatError(f"{path}: world.collision_objects must be a list")
    cuboids, cylinders = [], []
    for i, obj in enumerate(objects):
        if not isinstance(obj, dict):
            raise FormatError(f"{path}: collision object {i} must be a mapping")
        where = f"{path}: object '{obj.get('id', i)}'"
        frame = str(_get(obj, "header", "frame_id") or "")
        if frame not in _WORLD_FRAMES:
            raise FormatError(f"{where}: frame '{frame}' (expected world or panda_link0)")
        for key in ("meshes", "planes"):
            if obj.get(key):
                raise FormatError(f"{where}: {key} are not supported (boxes and cylinders only)")
        prims, poses = obj.get("primitives") or [], obj.get("primitive_poses") or []
        if not isinstance(prims, list) or not isinstance(poses, list) or len(prims) != len(poses):
            raise FormatError(f"{where}: expected as many primitive_poses as primitives")
        # MoveIt >= 1.1.6: primitive poses are relative to the object's pose (identity where absent)
        T_obj = _pose(obj["pose"], f"{where} pose") if obj.get("pose") is not None else np.eye(4)
        for k, (prim, pose) in enumerate(zip(prims, poses)):
            name, dims = _primitive(prim, where if len(prims) == 1 else f"{where} primitive {k}")
            p = matrix_to_pose(T_obj @ _pose(pose, f"{where} primitive_poses[{k}]"))
            if name == "box":
                cuboids.append(Cuboid(p[:3], dims, p[3:]))
            else:
                cylinders.append(Cylinder(p[:3], float(dims[1]), float(dims[0]), p[3:]))
    return Scene.from_primitives(kind, cuboids, cylinders)


def _arm(names, positions, where: str) -> np.ndarray:
    """The 7 arm joints ``(7,)`` in ``panda_joint1..7`` order, from parallel name / position lists."""
    if not isinstance(names, list) or not isinstance(positions, list) or len(names) != len(positions):
        raise FormatError(f"{where}: expected lists of joint names and positions of equal length")
    by_name = dict(zip(map(str, names), positions))
    missing = [j for j in ARM_JOINTS if j not in by_name]
    if missing:
        raise FormatError(f"{where} lacks joint(s) {', '.join(missing)}")
    for j in ARM_JOINTS:  # YAML's "1.0" and true would pass as numbers
        if isinstance(by_name[j], bool) or not isinstance(by_name[j], (int, float)):
            raise FormatError(f"{where}: {j} position is {by_name[j]!r}, not a number")
    return numbers([by_name[j] for j in ARM_JOINTS], 7, f"{where} positions")


def parse_request(doc: object, path: str = "<request>") -> tuple[np.ndarray, np.ndarray]:
    """A loaded ``requestNNNN.yaml``: ``(start (7,), goal (7,))``, the goal a joint configuration."""
    if not isinstance(doc, dict):
        raise FormatError(f"{path}: expected a MoveIt motion plan request (a mapping)")
    js = _get(doc, "start_state", "joint_state")
    if not isinstance(js, dict):
        raise FormatError(f"{path}: missing start_state.joint_state")
    _base_at_origin(doc["start_state"], f"{path}: start_state")
    start = _arm(js.get("name"), js.get("position"), f"{path}: start_state")
    goals = doc.get("goal_constraints")
    if not isinstance(goals, list) or not goals:
        raise FormatError(f"{path}: missing goal_constraints")
    if len(goals) > 1:
        raise FormatError(f"{path}: {len(goals)} goal constraints; a problem here has one joint goal")
    jcs = _get(goals[0], "joint_constraints")
    if not isinstance(jcs, list) or not jcs or not all(isinstance(c, dict) for c in jcs):
        raise FormatError(f"{path}: the goal is not a joint configuration (no joint_constraints)")
    goal = _arm([c.get("joint_name") for c in jcs], [c.get("position") for c in jcs],
                f"{path}: goal_constraints[0]")
    return start, goal


# -------------------------------------------------------------------------------------- sources
def _load_yaml(data: bytes, where: str):
    import yaml

    try:
        return yaml.load(data, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as e:
        raise FormatError(f"{where}: not valid YAML ({str(e).splitlines()[0]})") from None


class _Capped:
    """A read-only stream that fails once more than ``limit`` bytes came out of it (a bz2 bomb)."""

    def __init__(self, raw, limit: int, path: str):
        self.raw, self.limit, self.left, self.path = raw, limit, limit, path

    def read(self, n: int = -1) -> bytes:
        data = self.raw.read(self.left + 1 if n is None or n < 0 else min(n, self.left + 1))
        self.left -= len(data)
        if self.left < 0:
            raise FormatError(f"{self.path}: unpacks to more than {self.limit} bytes")
        return data


def _archive_files(path: str) -> dict[str, dict[str, tuple[str, bytes]]]:
    """``{set: {file name: (where, bytes)}}`` of the pair files in a ``.tar.bz2``.

    Streamed through a cap on the unpacked bytes; nothing is extracted, links and other non-regular
    members are skipped, never followed.
    """
    stem = os.path.basename(path)[: -len(".tar.bz2")]
    sets: dict[str, dict[str, tuple[str, bytes]]] = {}
    try:
        with bz2.open(path, "rb") as raw, tarfile.open(fileobj=_Capped(raw, MAX_ARCHIVE_BYTES, path),
                                                       mode="r|") as tar:
            for m in tar:
                parts = PurePosixPath(m.name).parts
                if not m.isreg() or not parts or not PAIR_FILE.fullmatch(parts[-1]):
                    continue
                where = f"{path}:{m.name}"
                if m.name.startswith("/") or ".." in parts:
                    raise FormatError(f"{where}: unsafe member path")
                if m.size > MAX_FILE_BYTES:
                    raise FormatError(f"{where}: {m.size} bytes, more than a scene or request file can be")
                data = tar.extractfile(m).read()
                sets.setdefault(parts[-2] if len(parts) > 1 else stem, {})[parts[-1]] = (where, data)
    except OSError as e:
        if e.errno is not None:  # the file itself; bz2's bad-data errors carry no errno
            raise FormatError(f"{path}: cannot read ({e.strerror})") from None
        raise FormatError(f"{path}: not a readable .tar.bz2 archive ({e})") from None
    except (tarfile.TarError, EOFError) as e:
        raise FormatError(f"{path}: not a readable .tar.bz2 archive ({e})") from None
    return sets


def _folder_files(path: str) -> dict[str, dict[str, tuple[str, bytes]]]:
    """``{set: {file name: (where, bytes)}}``: the folder's own pairs, else those of its sub-folders."""

    def pair_files(folder: str) -> dict[str, tuple[str, bytes]]:
        out = {}
        for name in sorted(os.listdir(folder)):
            file = os.path.join(folder, name)
            if PAIR_FILE.fullmatch(name) and os.path.isfile(file):
                if os.path.getsize(file) > MAX_FILE_BYTES:
                    raise FormatError(f"{file}: {os.path.getsize(file)} bytes, more than a scene or request "
                                      "file can be")
                with open(file, "rb") as fh:
                    out[name] = (file, fh.read())
        return out

    try:
        own = pair_files(path)
        if own:
            return {os.path.basename(os.path.abspath(path)): own}
        subs = [d for d in sorted(os.listdir(path)) if os.path.isdir(os.path.join(path, d))]
        return {d: files for d in subs if (files := pair_files(os.path.join(path, d)))}
    except OSError as e:
        raise FormatError(f"{e.filename or path}: cannot read ({e.strerror})") from None


def _pairs(files: dict[str, tuple[str, bytes]]) -> list[tuple[tuple[str, bytes], tuple[str, bytes]]]:
    """One set's (scene, request) files by problem number; a file without its pair names the missing one."""
    out = []
    for num in sorted({PAIR_FILE.fullmatch(n).group(2) for n in files}, key=lambda s: (int(s), s)):
        scene, request = files.get(f"scene{num}.yaml"), files.get(f"request{num}.yaml")
        if scene is None or request is None:
            have, lack = ("request", "scene") if scene is None else ("scene", "request")
            where = (scene or request)[0]  # ends with the name of the file there; its pair sits beside it
            raise FormatError(f"{where[: -len(f'{have}{num}.yaml')]}{lack}{num}.yaml: missing (the pair of {where})")
        out.append((scene, request))
    return out


def read_moveit(path: str, robot: Robot | None = None) -> ImportedSet:
    """Read a folder of ``sceneNNNN.yaml`` / ``requestNNNN.yaml`` pairs, a folder of such folders, or a
    ``.tar.bz2`` of them. Label = the set's folder name; goal pose = FK (``panda_hand``) of the joint goal,
    which is the one goal IK solution. Problems with identical obstacles share a scene."""
    robot = robot or default_robot()
    if path.endswith(".tar.bz2"):
        sets = _archive_files(path)
    elif os.path.isdir(path):
        sets = _folder_files(path)
    else:
        raise FormatError(f"{path}: expected a folder or a .tar.bz2 archive of sceneNNNN.yaml / "
                          "requestNNNN.yaml pairs")
    if not sets:
        raise FormatError(f"{path}: no sceneNNNN.yaml / requestNNNN.yaml pairs in it or its sub-folders")
    rows = []
    for label in sorted(sets):
        if not label.isprintable() or not label.strip():  # a newline would break every table it is named in
            raise FormatError(f"{path}: set name {label!r} is empty or holds a control character: rename it")
        for (swhere, sdata), (rwhere, rdata) in _pairs(sets[label]):
            scene = parse_scene(_load_yaml(sdata, swhere), swhere, kind_of_label(label))
            start, goal = parse_request(_load_yaml(rdata, rwhere), rwhere)
            rows.append((label, start, goal, scene))
    keys = [r[3].kind.encode() + b"".join(np.ascontiguousarray(a).tobytes() for a in (
        r[3].cuboid_centers, r[3].cuboid_dims, r[3].cuboid_quats, r[3].cylinder_centers, r[3].cylinder_radii,
        r[3].cylinder_heights, r[3].cylinder_quats)) for r in rows]
    firsts, owner = group_scenes(keys)
    goals = np.stack([r[2] for r in rows])
    poses = robot.ee_pose(goals)
    problems = [Problem(scene=int(owner[i]), start_q=r[1], goal_pose=poses[i], goal_q=goals[i],
                        goal_ik=goals[i][None], origin="base") for i, r in enumerate(rows)]
    return ImportedSet([rows[i][3] for i in firsts], problems, [r[0] for r in rows])


# -------------------------------------------------------------------------------------- writing
def _identity() -> dict:
    # a new object per use: the YAML writer would turn a shared one into an anchor and aliases
    return {"translation": [0, 0, 0], "rotation": [0, 0, 0, 1]}


def _joint_state(q: np.ndarray, finger_width: float) -> dict:
    return {"joint_state": {"name": [*ARM_JOINTS, *FINGER_JOINTS],
                            "position": [*np.asarray(q, float).tolist(), finger_width, finger_width]},
            "multi_dof_joint_state": {"joint_names": ["virtual_joint"], "transforms": [_identity()],
                                      "twist": [], "wrench": []}}


def _pose_doc(center: np.ndarray, quat_wxyz: np.ndarray) -> dict:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return {"position": [float(v) for v in center], "orientation": [x, y, z, w]}


def scene_doc(scene: Scene, start_q: np.ndarray, finger_width: float) -> dict:
    """``sceneNNNN.yaml`` of one scene, laid out as MotionBenchMaker's; the robot state is the start."""
    wk, wc = len(str(max(scene.n_cuboids - 1, 0))), len(str(max(scene.n_cylinders - 1, 0)))
    objects = [{"id": f"box{k:0{wk}d}", "primitives": [{"type": "box", "dimensions": c.dims.tolist()}],
                "primitive_poses": [_pose_doc(c.center, c.quat)]} for k, c in enumerate(scene.cuboids())]
    objects += [{"id": f"cylinder{k:0{wc}d}", "primitives": [{"type": "cylinder", "dimensions": [c.height, c.radius]}],
                 "primitive_poses": [_pose_doc(c.center, c.quat)]} for k, c in enumerate(scene.cylinders())]
    return {"name": "", "robot_state": _joint_state(start_q, finger_width), "robot_model_name": "panda",
            "fixed_frame_transforms": [{"child_frame_id": "world", "transform": _identity()}],
            "allowed_collision_matrix": {"entry_names": list(ACM_LINKS),
                                         "entry_values": [[c == "1" for c in row] for row in ACM_ROWS]},
            "world": {"collision_objects": objects}}


def request_doc(problem: Problem, finger_width: float) -> dict:
    """``requestNNNN.yaml`` of one problem: start state and ``goal_q`` as the joint goal."""
    return {"workspace_parameters": {"header": {"frame_id": ""}, "min_corner": [-1, -1, -1], "max_corner": [1, 1, 1]},
            "start_state": _joint_state(problem.start_q, finger_width),
            "goal_constraints": [{"joint_constraints": [{"joint_name": j, "position": float(v)}
                                                        for j, v in zip(ARM_JOINTS, problem.goal_q)]}],
            **REQUEST_SETTINGS}


def write_moveit(folder: str, data: ImportedSet, by_label: bool = True, robot: Robot | None = None) -> None:
    """Write problems as ``sceneNNNN.yaml`` + ``requestNNNN.yaml`` (from 0001, store order) into
    ``folder/<label>/`` per label, or all into ``folder`` itself; fingers at ``robot.finger_width``."""
    import yaml

    robot = robot or default_robot()
    count: dict[str, int] = {}
    for p, label in zip(data.problems, data.labels):
        sub = label if by_label else ""
        if by_label and (label in ("", ".", "..") or any(c in label for c in "/\\\0")):
            raise FormatError(f"label {label!r} cannot be a folder name")
        count[sub] = n = count.get(sub, 0) + 1
        os.makedirs(os.path.join(folder, sub), exist_ok=True)
        for name, doc in ((f"scene{n:04d}.yaml", scene_doc(data.scenes[p.scene], p.start_q, robot.finger_width)),
                          (f"request{n:04d}.yaml", request_doc(p, robot.finger_width))):
            with open(os.path.join(folder, sub, name), "w") as fh:
                # flow style for lists of numbers, one line each, as MoveIt / robowflex write them
                yaml.dump(doc, fh, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False,
                          default_flow_style=None, width=1 << 16)


def only_problem_files(folder: str) -> bool:
    """Whether ``folder`` holds nothing but pair files and folders of them (what :func:`write_moveit` makes)."""
    for name in os.listdir(folder):
        sub = os.path.join(folder, name)
        if os.path.islink(sub):
            return False
        if os.path.isdir(sub):
            if any(not PAIR_FILE.fullmatch(n) or not os.path.isfile(os.path.join(sub, n)) for n in os.listdir(sub)):
                return False
        elif not PAIR_FILE.fullmatch(name):
            return False
    return True
