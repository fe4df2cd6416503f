"""Ground-truth checker: against pybullet, brute-force FCL, hand-built cases and its own invariants."""

import importlib.util
import json
import os

import fcl
import numpy as np
import pybullet as pb
import pytest

from datagen.collision import groundtruth
from datagen.collision.groundtruth import GroundTruthChecker, place, robot_geometry, self_collision_pairs
from datagen.robot.model import NEUTRAL_Q, Robot, default_robot
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.types import Trajectory

ROBOT = default_robot()
LIM = ROBOT.limits
# pybullet gives every URDF convex mesh a 1 mm collision margin (measured: its distances are the
# FCL ones minus 0.3–1.0 mm against primitives and minus 2.0 mm between two links); undo it.
PB_MARGIN_WORLD, PB_MARGIN_SELF = 0.001, 0.002


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def random_scene(rng) -> Scene:
    lo, hi = [0.1, -0.7, -0.1], [0.8, 0.7, 0.9]
    cubs = [Cuboid(rng.uniform(lo, hi), rng.uniform(0.02, 0.3, 3), random_quat(rng))
            for _ in range(rng.integers(3, 10))]
    cyls = [Cylinder(rng.uniform(lo, hi), rng.uniform(0.02, 0.12), rng.uniform(0.05, 0.35), random_quat(rng))
            for _ in range(rng.integers(1, 5))]
    return Scene.from_primitives("random", cubs, cyls)


def board_scene(q_mid: np.ndarray, thickness=0.01) -> Scene:
    """A small board (5 x thickness x 5 cm, normal along y) centred on the hand at ``q_mid``."""
    hand = ROBOT.ee_matrix(q_mid)[:3, 3]
    return Scene.from_primitives("board", [Cuboid(hand, np.array([0.05, thickness, 0.05]))])


class Pybullet:
    """The same URDF in pybullet, fingers at 0.04, with the scene's primitives as pybullet shapes."""

    def __init__(self):
        self.cid = pb.connect(pb.DIRECT)
        self.robot = pb.loadURDF(ROBOT.urdf, useFixedBase=True, physicsClientId=self.cid)
        infos = [pb.getJointInfo(self.robot, i, physicsClientId=self.cid)
                 for i in range(pb.getNumJoints(self.robot, physicsClientId=self.cid))]
        self.link = {info[12].decode(): info[0] for info in infos} | {"panda_link0": -1}
        self.arm = [info[0] for info in infos if info[2] == pb.JOINT_REVOLUTE]
        for info in infos:
            if info[2] == pb.JOINT_PRISMATIC:
                pb.resetJointState(self.robot, info[0], ROBOT.finger_width, physicsClientId=self.cid)
        self.bodies = []

    def set_scene(self, scene: Scene):
        for b in self.bodies:
            pb.removeBody(b, physicsClientId=self.cid)
        self.bodies = []
        shapes = [(pb.GEOM_BOX, {"halfExtents": list(0.5 * c.dims)}, c) for c in scene.cuboids()] + \
                 [(pb.GEOM_CYLINDER, {"radius": c.radius, "height": c.height}, c) for c in scene.cylinders()]
        for geom, kw, c in shapes:
            sh = pb.createCollisionShape(geom, physicsClientId=self.cid, **kw)
            w, x, y, z = c.quat
            self.bodies.append(pb.createMultiBody(0, sh, -1, list(c.center), [x, y, z, w], physicsClientId=self.cid))

    def collision_free(self, q, pairs: list[tuple[str, str]]) -> bool:
        for j, v in zip(self.arm, q):
            pb.resetJointState(self.robot, j, v, physicsClientId=self.cid)
        for b in self.bodies:
            # c[3] = robot link index; -1 is the fixed base, not tested against the world (bolted to the mount)
            if any(c[8] < -PB_MARGIN_WORLD and c[3] != -1
                   for c in pb.getClosestPoints(self.robot, b, 0.0, physicsClientId=self.cid)):
                return False
        for a, b in pairs:
            pts = pb.getClosestPoints(self.robot, self.robot, 0.0, self.link[a], self.link[b], physicsClientId=self.cid)
            if any(c[8] < -PB_MARGIN_SELF for c in pts):
                return False
        return True

    def close(self):
        pb.disconnect(self.cid)


@pytest.fixture(scope="module")
def bullet():
    sim = Pybullet()
    yield sim
    sim.close()


def test_agrees_with_pybullet_on_5000_configurations(bullet):
    rng = np.random.default_rng(np.random.SeedSequence(2))
    geom = robot_geometry()
    pairs = [(geom.names[a], geom.names[b]) for a, b in self_collision_pairs()]
    total, collisions, disagreements = 0, 0, []
    for _ in range(10):
        scene = random_scene(rng)
        gt = GroundTruthChecker(scene)
        bullet.set_scene(scene)
        q = rng.uniform(LIM.lower, LIM.upper, (500, 7))
        mine = gt.config_free(q)
        for qi, free in zip(q, mine):
            if bullet.collision_free(qi, pairs) != free:
                disagreements.append(gt.signed_distance(qi))
        total += len(q)
        collisions += int((~mine).sum())
    assert 0.2 < collisions / total < 0.8  # the sample is not trivially free or trivially blocked
    assert 1 - len(disagreements) / total >= 0.999
    assert np.all(np.abs(disagreements) < 1e-3), disagreements


def test_broad_phase_misses_nothing_that_brute_force_fcl_sees():
    rng = np.random.default_rng(3)
    scene = random_scene(rng)
    gt = GroundTruthChecker(scene)
    geom = robot_geometry()
    q = rng.uniform(LIM.lower, LIM.upper, (300, 7))
    frames = ROBOT.fk(q)
    req = fcl.CollisionRequest()
    brute = np.ones(len(q), bool)
    links = geom.objects()
    for n in range(len(q)):
        objs = [place(o, frames[n, link]) for o, link in zip(links, geom.links)]
        tests = [(objs[s], b) for s in geom.world_slots for b in gt.obstacles]
        tests += [(objs[a], objs[b]) for a, b in gt.pairs]
        brute[n] = not any(fcl.collide(a, b, req, fcl.CollisionResult()) for a, b in tests)
    np.testing.assert_array_equal(gt.config_free(q), brute)
    # and the signed distance agrees in sign with the verdict
    d = np.array([gt.signed_distance(qi) for qi in q[:60]])
    np.testing.assert_array_equal(d > 0, brute[:60])


def test_the_fixed_base_may_touch_the_mount_but_moving_links_may_not():
    # MπNet's tabletop plate: top face at z = 0 under the base (link0's mesh reaches 3e-5 m below it)
    plate = Cuboid(np.array([0.0, 0.0, -0.01]), np.array([0.3, 0.3, 0.02]))
    assert GroundTruthChecker(Scene.from_primitives("plate", [plate])).config_free(NEUTRAL_Q[None])[0]
    # a block through the base column at link1's height is still a collision
    block = Cuboid(np.array([0.0, 0.0, 0.3]), np.array([0.3, 0.3, 0.05]))
    gt = GroundTruthChecker(Scene.from_primitives("block", [block]))
    assert not gt.config_free(NEUTRAL_Q[None])[0]
    assert all(a != "panda_link0" for a, _ in gt.contacts(NEUTRAL_Q)[0])


def test_hand_built_cases():
    hand = ROBOT.ee_matrix(NEUTRAL_Q)[:3, 3]
    far = Scene.from_primitives("far", [Cuboid(np.array([-2.0, 0, 0]), np.array([0.1, 0.1, 0.1]))])
    assert GroundTruthChecker(far).config_free(NEUTRAL_Q[None]).tolist() == [True]
    # a 1 cm cube deep inside the hand: a solid check sees it, a surface (BVH) test would not
    inside = Scene.from_primitives("inside", [Cuboid(hand + ROBOT.ee_matrix(NEUTRAL_Q)[:3, 2] * 0.02,
                                                     np.array([0.01, 0.01, 0.01]))])
    gt = GroundTruthChecker(inside)
    assert gt.config_free(NEUTRAL_Q[None]).tolist() == [False]
    bodies, depth = gt.contacts(NEUTRAL_Q)
    assert ("panda_hand", "cuboid 0") in bodies and depth > 0.005
    cyl = Scene.from_primitives("cyl", cylinders=[Cylinder(hand, 0.01, 0.01)])
    assert GroundTruthChecker(cyl).config_free(NEUTRAL_Q[None]).tolist() == [False]


def test_lever_arms_bound_the_motion_of_every_mesh_vertex():
    rng = np.random.default_rng(4)
    geom = robot_geometry()
    q0 = rng.uniform(LIM.lower, LIM.upper, (200, 7))
    q1 = q0 + rng.normal(scale=0.05, size=q0.shape)
    f0, f1 = ROBOT.fk(q0), ROBOT.fk(q1)
    bound = np.abs(q1 - q0) @ geom.lever  # (N, L)
    for s, link in enumerate(geom.links):
        v = np.c_[ROBOT.collision_meshes[int(link)].vertices, np.ones(len(ROBOT.collision_meshes[int(link)].vertices))]
        moved = np.linalg.norm(np.einsum("nij,vj->nvi", f1[:, link] - f0[:, link], v)[..., :3], axis=-1).max(1)
        assert np.all(moved <= bound[:, s] + 1e-12), geom.names[s]
        if s > 0:  # the base link never moves; elsewhere the bound is not vacuous
            assert np.median(moved / bound[:, s]) > 0.2, geom.names[s]


def test_dense_check_finds_a_thin_board_between_free_waypoints():
    q_mid = NEUTRAL_Q.copy()
    qa, qb = q_mid + [-0.6, 0, 0, 0, 0, 0, 0], q_mid + [0.6, 0, 0, 0, 0, 0, 0]
    gt = GroundTruthChecker(board_scene(q_mid))
    traj = np.stack([qa - [0.1, 0, 0, 0, 0, 0, 0], qa, qb])  # waypoints straddle the board
    assert gt.config_free(traj).all()
    res = gt.check_trajectory(traj)
    assert not res.ok and res.reason == "collision"
    assert 1.0 < res.waypoint < 2.0
    assert any(b == "cuboid 0" for _, b in res.bodies) and res.penetration >= 0
    # a coarser step still finds it when the board is thick enough for that step
    assert not gt.check_trajectory(traj, max_step=0.008).ok
    assert gt.check_trajectory(traj[:2]).ok


def test_accepts_is_the_trajectory_check_at_its_own_timing():
    q_mid = NEUTRAL_Q.copy()
    gt = GroundTruthChecker(board_scene(q_mid))
    through = np.linspace(q_mid - [0.6, 0, 0, 0, 0, 0, 0], q_mid + [0.6, 0, 0, 0, 0, 0, 0], 32)
    assert gt.accepts(Trajectory(through, 0.1)) == (False, "collision")
    away = np.linspace(q_mid - [0.9, 0, 0, 0, 0, 0, 0], q_mid - [0.6, 0, 0, 0, 0, 0, 0], 32)
    assert gt.accepts(Trajectory(away, 0.1)) == (True, "")
    assert gt.accepts(Trajectory(away, 1e-4)) == (False, "velocity")  # limits at the trajectory's dt


def test_self_collision_is_reported_with_link_names():
    rng = np.random.default_rng(5)
    gt = GroundTruthChecker(Scene.from_primitives("empty"))
    q = rng.uniform(LIM.lower, LIM.upper, (400, 7))
    free = gt.config_free(q)
    assert 0 < (~free).sum() < len(q)
    q_bad, q_ok = q[~free][0], q[free][0]
    res = gt.check_trajectory(np.stack([q_ok, q_bad]))
    assert res.reason == "self_collision" and 0 < res.waypoint <= 1.0
    names = set(robot_geometry().names)
    assert res.bodies and all(a in names and b in names for a, b in res.bodies)


def test_limits_and_derivatives_report_the_first_failing_waypoint():
    gt = GroundTruthChecker(Scene.from_primitives("empty"))
    T, dt = 32, 0.1
    base = NEUTRAL_Q + np.linspace(0, 0.2, T)[:, None] * np.array([1, 0, 0, 0, 0, 0, 0])
    assert gt.check_trajectory(base, dt=dt).ok
    over = base.copy()
    over[20:, 3] = LIM.upper[3] + 0.01
    res = gt.check_trajectory(over)
    assert (res.reason, res.waypoint) == ("joint_limits", 20.0)
    fast = base.copy()
    fast[10:, 0] += LIM.velocity[0] * dt * 1.1  # one step of 1.1 x the velocity limit into waypoint 10
    res = gt.check_trajectory(fast, dt=dt)
    assert res.reason == "velocity" and res.waypoint == 10.0
    # an acceleration pulse without a velocity violation: a kink at waypoint 12
    kink = base.copy()
    v = 0.5 * LIM.velocity[1]
    kink[12:, 1] += v * dt * np.arange(1, T - 11)
    res = gt.check_trajectory(kink, dt=dt)
    assert (res.reason, res.waypoint) == ("acceleration", 12.0)
    # jerk: constant acceleration from waypoint 14 on, inside the acceleration limit, dt small
    dt_j = 0.0005
    jerk = np.repeat(NEUTRAL_Q[None], T, 0)
    a = 0.9 * LIM.acceleration[2]  # its onset is two jerk steps of a / 2 / dt_j = 9000 > 5000 rad/s^3
    k = np.arange(T) - 14
    jerk[:, 2] += 0.5 * a * (dt_j * np.clip(k, 0, None)) ** 2
    res = gt.check_trajectory(jerk, dt=dt_j)
    assert res.reason == "jerk" and 14.0 <= res.waypoint <= 16.0
    assert gt.check_trajectory(jerk, dt=1.0).ok  # the same path slowly is fine
    # at exactly the limit passes (documented tolerance), just above fails
    edge = NEUTRAL_Q + np.linspace(0, 1, T)[:, None] * np.eye(7)[5] * LIM.velocity[5] * dt * (T - 1)
    assert gt.check_trajectory(edge, dt=dt).reason not in ("velocity",)
    assert gt.check_trajectory(edge, dt=dt * 0.99).reason == "velocity"


def test_earliest_failure_wins():
    q_mid = NEUTRAL_Q.copy()
    qa, qb = q_mid + [-0.6, 0, 0, 0, 0, 0, 0], q_mid + [0.6, 0, 0, 0, 0, 0, 0]
    gt = GroundTruthChecker(board_scene(q_mid))
    traj = qa + np.linspace(0, 1, 8)[:, None] * (qb - qa)
    late = traj.copy()
    late[7, 3] = LIM.lower[3] - 0.1  # limit violation after the collision
    assert gt.check_trajectory(late).reason == "collision"
    early = traj.copy()
    early[1, 6] = LIM.upper[6] + 0.05  # before it (a wrist roll, no collision on the way)
    res = gt.check_trajectory(early)
    assert (res.reason, res.waypoint) == ("joint_limits", 1.0)
    # both at waypoint 0: the collision is named
    both = np.stack([q_mid, q_mid])
    both[:, 6] = LIM.upper[6] + 0.05
    hit = GroundTruthChecker(board_scene(both[0]))
    assert (hit.check_trajectory(both).reason, hit.check_trajectory(both).waypoint) == ("collision", 0.0)


def test_clearance_tables_bound_the_true_pair_distance():
    rng = np.random.default_rng(6)
    geom, pairs = robot_geometry(), self_collision_pairs()
    tables = groundtruth.clearance_tables()
    assert {tuple(geom.names[i] for i in pairs[t.pair]) for t in tables} >= {("panda_link5", "panda_link7"),
                                                                                ("panda_link5", "panda_hand")}
    q = rng.uniform(LIM.lower, LIM.upper, (1500, 7))
    frames = ROBOT.fk(q)
    objs = geom.objects()
    req = fcl.DistanceRequest(enable_signed_distance=True)
    slack = rng.uniform(0, 0.02, len(q))
    for t in tables:
        a, b = pairs[t.pair]
        d = np.array([fcl.distance(place(objs[a], f[geom.links[a]]), place(objs[b], f[geom.links[b]]), req,
                                   fcl.DistanceResult()) for f in frames])
        # "free with slack s" must hold for every joint value within s: test at the far end
        moved = np.clip(q[:, t.joint] + slack * rng.choice([-1, 1], len(q)), LIM.lower[t.joint], LIM.upper[t.joint])
        proved = t.free(moved, slack)
        assert np.all(d[proved] > 0)
        assert np.all(d[t.free(q[:, t.joint])] > 0) and t.free(q[:, t.joint]).mean() > 0.3
    # tables are computed for the default robot only
    assert groundtruth.clearance_tables(Robot(finger_width=0.025)) == ()


def test_self_collision_pairs_file_is_what_the_script_makes():
    with open(groundtruth.SELF_COLLISION_FILE) as fh:
        doc = json.load(fh)
    pairs = {tuple(p) for p in doc["pairs"]}
    assert len(pairs) == len(doc["pairs"]) > 10
    spec = importlib.util.spec_from_file_location(
        "self_collision_pairs", os.path.join(os.path.dirname(__file__), "..", "scripts", "self_collision_pairs.py"))
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    small = script.classify(2000)  # a prefix of the file's sample stream
    assert {tuple(p[:2]) for p in small["checked"]} <= pairs
    assert {tuple(p) for p in small["adjacent"]} == {tuple(p) for p in doc["excluded"]["adjacent"]}
    assert not pairs & {tuple(p) for p in doc["excluded"]["adjacent"]}
    assert ("panda_link0", "panda_hand") in pairs and ("panda_link6", "panda_link7") not in pairs


def test_bad_input_raises_clear_errors(monkeypatch, tmp_path):
    gt = GroundTruthChecker(Scene.from_primitives("empty"))
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        gt.config_free(NEUTRAL_Q)
    with pytest.raises(ValueError, match="NaN"):
        gt.config_free(np.full((2, 7), np.nan))
    with pytest.raises(ValueError, match=r"\(T>=2, 7\)"):
        gt.check_trajectory(np.zeros((32, 6)))
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        gt.contacts(np.zeros((2, 7)))
    with pytest.raises(ValueError, match="time step"):
        gt.check_trajectory(np.repeat(NEUTRAL_Q[None], 8, 0), dt=0.0)
    with pytest.raises(ValueError, match="max_step"):
        gt.check_trajectory(np.repeat(NEUTRAL_Q[None], 8, 0), max_step=0)
    with pytest.raises(TypeError, match="Scene"):
        GroundTruthChecker("cubby")
    with pytest.raises(ValueError, match="cuboid_dims"):
        GroundTruthChecker(Scene.from_primitives("bad", [Cuboid(np.zeros(3), np.array([0.1, np.nan, 0.1]))]))
    monkeypatch.setattr(groundtruth, "SELF_COLLISION_FILE", str(tmp_path / "missing.json"))
    groundtruth._pairs.cache_clear()
    try:
        with pytest.raises(FileNotFoundError, match="self_collision_pairs.py"):
            GroundTruthChecker(Scene.from_primitives("empty"))
    finally:
        groundtruth._pairs.cache_clear()
