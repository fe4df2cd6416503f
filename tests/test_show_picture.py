"""The problem picture of ``seeder-data show``: the start and the goal arm each in a panel of its own (so
neither hides the other), flags in red under the title, and file names that keep stores apart."""

import numpy as np
import pytest
from PIL import Image

from datagen.robot.model import NEUTRAL_Q
from datagen.store.picture import FLAG_COLOUR, GOAL_COLOUR, START_COLOUR, draw_problem
from datagen.world.scene import Cuboid, Scene
from datagen.world.types import Problem
from pipelines.commands.show import store_stem


def colour_mask(img: np.ndarray, hex_colour: str, tol: int = 40) -> np.ndarray:
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return np.all(np.abs(img.astype(int) - rgb) < tol, axis=-1)


@pytest.fixture(scope="module")
def picture(tmp_path_factory):
    from datagen.robot.model import default_robot

    robot = default_robot()
    goal_q = NEUTRAL_Q + np.array([0.8, 0.3, 0.0, 0.3, 0.0, 0.2, 0.0])
    scene = Scene.from_primitives("cubby", [Cuboid(np.array([0.7, 0.0, 0.3]), np.array([0.1, 0.6, 0.6]))])
    problem = Problem(scene=0, start_q=NEUTRAL_Q.copy(), goal_pose=robot.ee_pose(goal_q), goal_q=goal_q,
                      goal_ik=goal_q[None], origin="base")
    tmp = tmp_path_factory.mktemp("pic")
    flagged = draw_problem(scene, problem, tmp / "f.png", extra=np.linspace(NEUTRAL_Q, goal_q, 32),
                           title="a title", flags=("goal collides",))
    plain = draw_problem(scene, problem, tmp / "p.png", extra=np.linspace(NEUTRAL_Q, goal_q, 32))
    return [np.asarray(Image.open(p).convert("RGB")) for p in (flagged, plain)]


def test_start_and_goal_arms_have_panels_of_their_own(picture):
    img = picture[1]
    H, W = img.shape[:2]
    top_left, top_right = img[: H // 2, : W // 2], img[: H // 2, W // 2:]
    start_l, goal_l = colour_mask(top_left, START_COLOUR).sum(), colour_mask(top_left, GOAL_COLOUR).sum()
    start_r, goal_r = colour_mask(top_right, START_COLOUR).sum(), colour_mask(top_right, GOAL_COLOUR).sum()
    assert start_l > 2000 and goal_r > 2000  # each arm drawn in its own panel ...
    assert goal_l < 0.02 * start_l and start_r < 0.02 * goal_r  # ... and not in the other's
    # the lower half (the trajectory and the top view) shows both
    bottom = img[H // 2:]
    assert colour_mask(bottom, START_COLOUR, 60).sum() > 500 and colour_mask(bottom, GOAL_COLOUR, 60).sum() > 500


def test_flags_are_a_red_line_only_when_there_are_some(picture):
    flagged, plain = picture
    H = flagged.shape[0]
    assert colour_mask(flagged[-H // 20:], FLAG_COLOUR, 50).sum() > 200
    assert colour_mask(plain[-H // 20:], FLAG_COLOUR, 50).sum() == 0


@pytest.mark.parametrize("path, stem", [("data/mbm.zarr", "mbm"), ("data/mbm.zarr/", "mbm"),
                                        ("runs/dataset.work", "dataset"), ("s3://bucket/sets.zarr", "sets")])
def test_pictures_are_named_after_their_store(path, stem):
    assert store_stem(path) == stem
