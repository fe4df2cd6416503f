"""Occluded space from depth views: behind what a view saw is occupied, unless another view saw it free or
the robot stands there; in front of it, and outside every view, is free. Rendered with the real renderer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.collision.groundtruth import GroundTruthChecker
from datagen.collision.observed import occluded_clearance
from datagen.collision.planning import PlanningChecker
from datagen.robot.ik import solve_ik
from datagen.robot.model import default_robot
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import View
from render.cameras import intrinsics, look_at, project
from render.esdf import ESDF
from render.occlusion import GAP, occluded

VOXEL = 0.015
# a 0.2 m box 0.9 m in front of a camera looking along +x: the box hides a cone behind it
BOX = Scene.from_primitives("box", [Cuboid(np.array([0.7, 0.0, 0.5]), np.full(3, 0.2))])
EYE_X, FACE_X = -0.3, 0.6
FRONT = (intrinsics(256, 60), look_at(np.array([EYE_X, 0.0, 0.5]), np.array([0.7, 0.0, 0.5])))
# from the side (+y), looking across the space behind the box
SIDE = (intrinsics(256, 60), look_at(np.array([1.0, 1.2, 0.5]), np.array([1.0, 0.0, 0.5])))


@pytest.fixture(scope="module")
def views(renderer):
    return {name: View(renderer.render(BOX, K, T), K, T) for name, (K, T) in (("front", FRONT), ("side", SIDE))}


def _grid(lo=(0.2, -0.5, 0.1), hi=(1.15, 0.5, 0.9)):
    origin = np.asarray(lo, float)
    shape = tuple(np.ceil((np.asarray(hi) - origin) / VOXEL).astype(int))
    idx = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), -1).reshape(-1, 3)
    return origin, shape, origin + (idx + 0.5) * VOXEL


def test_behind_a_seen_box_is_occluded_and_in_front_of_it_or_outside_the_view_is_not(views):
    origin, shape, centres = _grid()
    mask = occluded([views["front"]], origin, VOXEL, shape).reshape(-1)
    x, y, z = centres.T
    # the cone behind the box's front face as the camera sees it
    half = 0.1 * (x - EYE_X) / (FACE_X - EYE_X)
    shadow = (x > FACE_X + GAP + 0.02) & (np.abs(y) < half - 0.02) & (np.abs(z - 0.5) < half - 0.02)
    assert shadow.sum() > 1000
    assert mask[shadow].all()
    in_front = x < FACE_X - GAP - 0.02
    assert not mask[in_front].any()
    # beside the cone the rays have no return (nothing behind the box): seen free to the far plane
    beside = (np.abs(y) > half + 0.03) | (np.abs(z - 0.5) > half + 0.03)
    assert not mask[beside].any()
    # outside the frustum nothing is known, and nothing is occluded
    corner = np.array([EYE_X - 0.2, -0.05, 0.45])
    assert project(views["front"].K, views["front"].T_base_cam, corner[None])[1][0] < 0
    behind_camera = occluded([views["front"]], corner, VOXEL, (10, 6, 6))
    assert not behind_camera.any()


def test_a_second_view_frees_what_the_first_occludes(views):
    origin, shape, centres = _grid()
    front, side = (occluded([views[k]], origin, VOXEL, shape).reshape(-1) for k in ("front", "side"))
    both = occluded([views["front"], views["side"]], origin, VOXEL, shape).reshape(-1)
    assert not (both & ~(front | side)).any()  # occluded together only where one of them occludes
    x, y, z = centres.T
    hidden_from_side = (y < 0.1 + 0.05) & (x < 0.8 + 0.05)  # the box itself and its own shadow from the side
    freed = front & ~hidden_from_side & (x > 0.9)
    assert freed.sum() > 100
    assert not both[freed].any()


def test_balls_known_free_are_carved(views):
    origin, shape, centres = _grid()
    ball = (np.array([[1.0, 0.0, 0.5]]), np.array([0.06]))
    mask = occluded([views["front"]], origin, VOXEL, shape).reshape(-1)
    carved = occluded([views["front"]], origin, VOXEL, shape, free=ball).reshape(-1)
    inside = np.linalg.norm(centres - ball[0], axis=1) <= ball[1][0]
    assert mask[inside].all() and not carved[inside].any()
    np.testing.assert_array_equal(carved[~inside], mask[~inside])


def test_esdf_counts_occluded_space_as_occupied(views):
    esdf = ESDF.from_views([views["front"]], voxel=VOXEL)
    hidden = np.array([[1.05, 0.0, 0.5]])  # behind the box, no seen surface within 0.2 m of it
    assert esdf.sdf(hidden)[0][0] < 0 and esdf.occluded.sdf(hidden)[0][0] == pytest.approx(0.0, abs=1e-6)
    seen_free = np.array([[0.3, 0.0, 0.5]])
    assert esdf.sdf(seen_free)[0][0] == pytest.approx(0.3, abs=VOXEL)
    # a sphere 5 cm behind the box's back face, clear of every seen surface, is not clear of occluded space
    assert occluded_clearance(esdf.occluded, np.array([[[0.85, 0.0, 0.5]]]), np.array([0.02]))[0] < 0
    assert occluded_clearance(esdf.occluded, np.array([[[0.4, 0.0, 0.5]]]), np.array([0.02]))[0] > 0.1


def test_the_planning_checker_keeps_the_hand_out_of_occluded_space(renderer):
    near = Scene.from_primitives("near box", [Cuboid(np.array([0.45, 0.0, 0.3]), np.full(3, 0.2))])
    K, T = intrinsics(256, 60), look_at(np.array([-0.55, 0.0, 0.3]), np.array([0.45, 0.0, 0.3]))
    esdf = ESDF.from_views([View(renderer.render(near, K, T), K, T)], voxel=VOXEL)
    robot = default_robot()
    # the hand pointing down, its fingers 17 cm behind the box and in its shadow, truly free
    q = solve_ik(robot, np.array([0.72, 0.0, 0.45, 0.0, 1.0, 0.0, 0.0]), np.random.default_rng(0),
                 valid=GroundTruthChecker(near).config_free)[:1]
    assert len(q) == 1
    checker = PlanningChecker(esdf, robot)
    assert checker.precise.occluded is esdf.occluded
    assert not checker.config_free(q)[0]
    open_world = PlanningChecker(dataclasses.replace(esdf, occluded=None), robot)  # nvblox's convention
    assert open_world.config_free(q)[0]


def test_a_goal_only_reachable_through_occluded_space_is_planned_with_the_arm_there_taken_as_free(renderer):
    from benchmark.observation import planning_world, robot_balls
    from benchmark.planners.classical import _Linear
    from benchmark.protocol import Query
    from datagen.robot.ik import goal_solutions
    from datagen.robot.spheres import load_spheres, sphere_centers

    # a plate seen from above hides the space under it, where the hand is asked to go from the side
    plate = Scene.from_primitives("plate", [Cuboid(np.array([0.65, 0.0, 0.4]), np.array([0.3, 0.6, 0.02]))])
    K, T = intrinsics(256, 60), look_at(np.array([0.2, 0.0, 1.3]), np.array([0.65, 0.0, 0.4]))
    robot = default_robot()
    start = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    query = Query(problem=0, start_q=start, goal_pose=np.array([0.6, 0.1, 0.2, 0.5, 0.5, 0.5, 0.5]), robot=robot,
                  views=(View(renderer.render(plate, K, T), K, T),))
    truth = GroundTruthChecker(plate)
    assert len(solve_ik(robot, query.goal_pose, np.random.default_rng(0), valid=truth.config_free)) > 0
    world, _ = planning_world(query)
    assert len(goal_solutions(robot, query.goal_pose, PlanningChecker(world, robot), np.random.default_rng(0))) == 0

    plan = _Linear().plan(query)  # refused under the prior, planned once the arm at the goal is taken as free
    assert truth.config_free(plan.waypoints[-1:])[0]
    assert np.abs(robot.ee_pose(plan.waypoints[-1])[:3] - query.goal_pose[:3]).max() < 1e-3
    # the rebuilt world frees exactly the arm's spheres at the goal configurations besides the default balls
    centers, radii = robot_balls(query, plan.waypoints[-1:])
    default = robot_balls(query)
    spheres = load_spheres(robot)
    np.testing.assert_allclose(centers[len(default[0]):], sphere_centers(robot, spheres, plan.waypoints[-1]))
    np.testing.assert_allclose(radii[len(default[1]):], spheres.radius + VOXEL)
