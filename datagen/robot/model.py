"""The Franka Panda: kinematic chain from pybullet's URDF, limits, batched FK and Jacobians.

Frames are the URDF link frames (what pybullet's ``getLinkState(...)[4:6]`` reports). The
end-effector frame is ``panda_hand``; fingers are fixed open at ``FINGER_WIDTH`` each.
"""

from __future__ import annotations

import functools
import hashlib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numba
import numpy as np

from datagen.robot.transforms import (
    invert_transform,
    make_transform,
    matrix_to_pose,
    pose_to_matrix,
    rotation_about,
    rpy_to_matrix,
)

DOF = 7
FINGER_WIDTH = 0.04  # m, per finger (cuRobo's open gripper)
EE_LINK = "panda_hand"
# Velocity / acceleration / jerk limits: Franka Emika Panda datasheet / FCI documentation, "robot and
# interface specifications"; positions come from the URDF.
ACCEL_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
JERK_LIMITS = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
NEUTRAL_Q = np.array([-0.0178, -0.7601, 0.0198, -2.3421, 0.0298, 1.5412, 0.7535])  # MπNet
RETRACT_Q = np.array([0.0, -1.3, 0.0, -2.5, 0.0, 1.0, 0.0])  # cuRobo
# MπNet's right_gripper = panda_hand translated 0.1 m along its z, then rotated 180° about z.
T_HAND_RIGHT_GRIPPER = make_transform(rotation_about("z", np.pi), np.array([0.0, 0.0, 0.1]))


def urdf_path() -> str:
    """Path of the Franka URDF inside pybullet's data package."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    if not os.path.exists(path):
        raise FileNotFoundError(f"Franka URDF not found at {path}: is pybullet installed with its data?")
    return path


@dataclass(frozen=True)
class Limits:
    """Per-joint limits, each ``(7,)``: position [rad], velocity [rad/s], acceleration, jerk."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def within(self, q: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """``(..., 7)`` -> ``(...)`` bool: every joint inside [lower - tol, upper + tol]."""
        q = np.asarray(q)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)


@dataclass(frozen=True)
class Frame:
    """One link frame of the chain: ``T_parent_link = origin @ motion(q[joint])``."""

    name: str
    parent: int  # index into Robot.frames, -1 for the base
    origin: np.ndarray  # (4, 4)
    joint: int  # index of the revolute joint driving it (0..6), -1 if fixed or prismatic
    mesh: str | None  # absolute path of the collision mesh, or None
    T_link_mesh: np.ndarray  # (4, 4) collision origin inside the link


class Robot:
    """Kinematic model of the Panda arm with fixed open fingers.

    ``frames`` lists every link in topological order (parents first). FK returns all of them.
    """

    def __init__(self, urdf: str | None = None, finger_width: float = FINGER_WIDTH):
        self.urdf = urdf or urdf_path()
        if not os.path.exists(self.urdf):
            raise FileNotFoundError(f"URDF not found: {self.urdf}")
        self.finger_width = float(finger_width)
        self.frames, self.limits = _parse_urdf(self.urdf, self.finger_width)
        self.names = [f.name for f in self.frames]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.ee_index = self.index[EE_LINK]
        with open(self.urdf, "rb") as fh:
            self.urdf_hash = hashlib.sha256(fh.read()).hexdigest()
        self._origins = np.ascontiguousarray(np.stack([f.origin for f in self.frames]), np.float64)
        self._parents = np.array([f.parent for f in self.frames], np.int64)
        self._joints = np.array([f.joint for f in self.frames], np.int64)
        # joint_of_frame[j] = frame index whose origin is the revolute joint j's axis point
        self.joint_frame = np.array([next(i for i, f in enumerate(self.frames) if f.joint == j)
                                     for j in range(DOF)])
        # ancestors_joints[i] = mask (7,) of joints that move frame i
        mask = np.zeros((len(self.frames), DOF), bool)
        for i, f in enumerate(self.frames):
            if f.parent >= 0:
                mask[i] = mask[f.parent]
            if f.joint >= 0:
                mask[i, f.joint] = True
        self.moved_by = mask
        # what the compiled kernels need of the hand's geometric Jacobian: its frame, the joints' frames,
        # which joints move it
        self.hand_chain = (self.ee_index, self.joint_frame.astype(np.int64), mask[self.ee_index].astype(np.float64))

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: np.ndarray) -> np.ndarray:
        """All link frames. ``q (..., 7)`` -> ``(..., F, 4, 4)`` in the base frame, F = len(frames)."""
        q = check_q(q)
        flat = np.ascontiguousarray(q.reshape(-1, 7), np.float64)
        out = np.empty((len(flat), len(self.frames), 4, 4))
        _frames(flat, self._origins, self._parents, self._joints, out)
        return out.reshape(q.shape[:-1] + out.shape[1:])

    def ee_matrix(self, q: np.ndarray) -> np.ndarray:
        """End-effector (``panda_hand``) frame: ``(..., 7)`` -> ``(..., 4, 4)``."""
        return self.fk(q)[..., self.ee_index, :, :]

    def ee_pose(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose ``(..., 7)`` -> ``(..., 7)`` xyz + wxyz in the base frame."""
        return matrix_to_pose(self.ee_matrix(q))

    def point_jacobian(self, frames: np.ndarray, link: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Jacobians of points fixed on links, given FK.

        ``frames (..., F, 4, 4)`` from :meth:`fk`; ``link (M,)`` frame index of each point;
        ``points (..., M, 3)`` their positions in the base frame -> ``(..., M, 3, 7)``.
        """
        jf = frames[..., self.joint_frame, :, :]  # (..., 7, 4, 4)
        z = jf[..., :3, 2]  # joint axes in the base frame
        o = jf[..., :3, 3]  # joint origins
        r = points[..., :, None, :] - o[..., None, :, :]  # (..., M, 7, 3)
        z = z[..., None, :, :]
        # z × r written out: np.cross broadcasts and moves axes, most of this call's time on few points
        J = np.stack([z[..., 1] * r[..., 2] - z[..., 2] * r[..., 1], z[..., 2] * r[..., 0] - z[..., 0] * r[..., 2],
                      z[..., 0] * r[..., 1] - z[..., 1] * r[..., 0]], axis=-2)  # (..., M, 3, 7)
        return J * self.moved_by[link][:, None, :]

    def ee_jacobian(self, q: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """Geometric Jacobian of ``panda_hand``: ``(..., 7)`` -> ``(..., 6, 7)`` = [linear; angular].

        ``frames (..., F, 4, 4)``, if given, is ``fk(q)`` already computed (saves a second FK).
        """
        frames = self.fk(q) if frames is None else frames
        p = frames[..., self.ee_index, :3, 3][..., None, :]
        Jv = self.point_jacobian(frames, np.array([self.ee_index]), p)[..., 0, :, :]
        Jw = np.swapaxes(frames[..., self.joint_frame, :, :][..., :3, 2], -1, -2) * self.moved_by[self.ee_index]
        return np.concatenate([Jv, Jw], axis=-2)

    # ------------------------------------------------------------------ meshes
    def collision_links(self) -> list[int]:
        """Indices of frames that carry a collision mesh."""
        return [i for i, f in enumerate(self.frames) if f.mesh]

    @functools.cached_property
    def collision_meshes(self) -> dict[int, object]:
        """Collision meshes as trimesh objects in their link frame (collision origin applied)."""
        import trimesh

        out = {}
        for i in self.collision_links():
            f = self.frames[i]
            if not os.path.exists(f.mesh):
                raise FileNotFoundError(f"collision mesh of {f.name} not found: {f.mesh}")
            m = trimesh.load(f.mesh, force="mesh", process=True)
            m.apply_transform(f.T_link_mesh)
            out[i] = m
        return out


def check_q(q: np.ndarray, batch: bool = False) -> np.ndarray:
    """Validate joint arrays: last axis 7, finite. With ``batch=True`` require exactly ``(N, 7)``."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != DOF or (batch and q.ndim != 2):
        want = "(N, 7)" if batch else "(..., 7)"
        raise ValueError(f"expected joint configurations of shape {want}, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("joint configurations contain NaN or inf")
    return q


def hand_to_right_gripper(pose: np.ndarray) -> np.ndarray:
    """``panda_hand`` poses ``(..., 7)`` -> MπNet ``right_gripper`` poses ``(..., 7)``."""
    return matrix_to_pose(pose_to_matrix(pose) @ T_HAND_RIGHT_GRIPPER)


def right_gripper_to_hand(pose: np.ndarray) -> np.ndarray:
    """MπNet ``right_gripper`` poses ``(..., 7)`` -> ``panda_hand`` poses ``(..., 7)``."""
    return matrix_to_pose(pose_to_matrix(pose) @ invert_transform(T_HAND_RIGHT_GRIPPER))


def _origin(el) -> np.ndarray:
    o = el.find("origin") if el is not None else None
    if o is None:
        return np.eye(4)
    xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()])
    rpy = np.array([float(v) for v in o.get("rpy", "0 0 0").split()])
    return make_transform(rpy_to_matrix(rpy), xyz)


def _parse_urdf(path: str, finger_width: float) -> tuple[list[Frame], Limits]:
    root = ET.parse(path).getroot()
    base_dir = os.path.dirname(path)
    links = {ln.get("name"): ln for ln in root.findall("link")}
    joints = root.findall("joint")
    children = {}
    for j in joints:
        children.setdefault(j.find("parent").get("link"), []).append(j)

    def mesh_of(name):
        col = links[name].find("collision")
        if col is None:
            return None, np.eye(4)
        m = col.find("geometry/mesh")
        if m is None:
            return None, np.eye(4)
        fn = m.get("filename").replace("package://", "")
        return os.path.join(base_dir, fn), _origin(col)

    frames: list[Frame] = []
    lower, upper, vel = [], [], []
    mesh, Tm = mesh_of("panda_link0")
    frames.append(Frame("panda_link0", -1, np.eye(4), -1, mesh, Tm))
    stack = [0]
    while stack:
        pi = stack.pop(0)
        for j in children.get(frames[pi].name, []):
            child = j.find("child").get("link")
            if child not in links:
                continue
            origin = _origin(j)
            jt = j.get("type")
            joint_idx = -1
            if jt == "revolute":
                axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
                if not np.allclose(axis, [0, 0, 1]):
                    raise ValueError(f"joint {j.get('name')}: only z axes are supported, got {axis}")
                joint_idx = len(lower)
                sc = j.find("safety_controller")
                lim = j.find("limit")
                src = sc if sc is not None else lim
                key_lo, key_hi = ("soft_lower_limit", "soft_upper_limit") if sc is not None else ("lower", "upper")
                lower.append(float(src.get(key_lo)))
                upper.append(float(src.get(key_hi)))
                vel.append(float(lim.get("velocity")))
            elif jt == "prismatic":
                axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
                origin = origin @ make_transform(t=axis * finger_width)
            elif jt != "fixed":
                raise ValueError(f"joint {j.get('name')}: unsupported type {jt}")
            mesh, Tm = mesh_of(child)
            frames.append(Frame(child, pi, origin, joint_idx, mesh, Tm))
            stack.append(len(frames) - 1)
    if len(lower) != DOF:
        raise ValueError(f"{path}: expected {DOF} revolute joints, found {len(lower)}")
    limits = Limits(np.array(lower), np.array(upper), np.array(vel), ACCEL_LIMITS.copy(), JERK_LIMITS.copy())
    return frames, limits


@functools.lru_cache(maxsize=1)
def default_robot() -> Robot:
    """The shared default Panda (cached: parsing and mesh loading happen once per process)."""
    return Robot()


@numba.njit(cache=True)
def _frames(q, origin, parent, joint, out):
    """Fill ``out (N, F, 4, 4)`` with the frames of configurations ``q (N, 7)``: frame i is its parent's
    times ``origin[i] @ Rz(q[joint[i]])`` (the rotation mixes the origin's first two columns). Compiled: for
    the few configurations of an IK or goal step numpy's per-frame overhead was most of the time."""
    for n in range(q.shape[0]):
        for i in range(origin.shape[0]):
            local = origin[i].copy()
            j = joint[i]
            if j >= 0:
                c, s = np.cos(q[n, j]), np.sin(q[n, j])
                for r in range(4):
                    a0, a1 = local[r, 0], local[r, 1]
                    local[r, 0], local[r, 1] = a0 * c + a1 * s, a1 * c - a0 * s
            p = parent[i]
            if p < 0:
                out[n, i] = local
            else:
                for r in range(4):
                    for k in range(4):
                        out[n, i, r, k] = (out[n, p, r, 0] * local[0, k] + out[n, p, r, 1] * local[1, k]
                                           + out[n, p, r, 2] * local[2, k] + out[n, p, r, 3] * local[3, k])
