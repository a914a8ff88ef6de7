"""What the cameras could see: the geometric test the expert steers by agrees with the renderer, a wall
cuts the line of sight, hidden cameras see nothing; and the contact sheet marks the views that see."""

from __future__ import annotations

import numpy as np
import pytest

from panovine.robot import PositionAction
from panovine.sim.geometry import Shape, ShapeSet
from panovine.sim.robot import SimRobot
from panovine.sim.views import body_primitives, body_tube, camera_set, scene_primitives
from panovine.sim.visibility import in_view, object_sample_points


def _target(robot: SimRobot):
    (target,) = [o for o in robot.physics.objects if o.role == "target"]
    return target


def _target_pixels(robot: SimRobot) -> np.ndarray:
    """(C,) pixels that change when the target is taken out of the scene: what each view shows of it."""
    robot.render()  # makes the renderer
    tube = body_tube(robot.physics, robot.model)
    tubes = [tube] if tube is not None else []
    body = body_primitives(robot.physics, robot.model)
    cameras = camera_set(robot.physics, robot.model)
    with_target = robot._renderer.render(scene_primitives(robot.scene, robot.physics) + body, tubes, cameras)
    objects = robot.physics.objects
    robot.physics.objects = [o for o in objects if o.role != "target"]
    try:
        without = robot._renderer.render(scene_primitives(robot.scene, robot.physics) + body, tubes, cameras)
    finally:
        robot.physics.objects = objects
    return (np.abs(with_target.astype(int) - without.astype(int)).sum(-1) > 0).sum((1, 2))


@pytest.mark.parametrize("placement", ["right_far", "left_far", "ahead"])
def test_geometric_visibility_matches_the_rendered_views(placement):
    robot = SimRobot("reach", seed=0, image_size=(48, 48), picks={"placement": placement}, nominal=True)
    robot.command(PositionAction(2.2, robot.physics.q.copy()))  # grow straight on
    agree = 0
    for _ in range(5):
        robot.wait_until(robot.now() + 1.5)
        seen = in_view(robot.physics, robot.model, object_sample_points(_target(robot)))
        pixels = _target_pixels(robot)
        revealed = robot.model.revealed_cameras(robot.physics.length)
        assert not seen[~revealed].any()
        # a view the test says sees the target shows it; a view that shows much of it is seen
        assert (pixels[seen] > 0).all(), (seen, pixels)
        assert seen[pixels > 30].all(), (seen, pixels)
        agree += int((seen == (pixels > 0)).all())
    assert agree >= 3
    if placement == "ahead":  # straight ahead lies in every side camera's blind cone
        assert not seen.any()
    else:
        assert seen.any()


def test_a_wall_in_the_line_of_sight_hides_a_point():
    robot = SimRobot("reach", seed=0, render=False, picks={"placement": "right_far"}, nominal=True)
    points = object_sample_points(_target(robot))
    seen = in_view(robot.physics, robot.model, points)
    assert seen[0]  # the base camera looks right, at the right_far target
    camera = robot.model.cameras[0]
    assert camera.s < robot.physics.length
    # a wall halfway between the base camera and the target
    middle = (robot.physics.point_at(camera.s)[0] + points[0]) / 2
    wall = Shape("box", np.eye(3), middle, np.array([0.3, 0.3, 1.0]))
    assert not in_view(robot.physics, robot.model, points, occluders=ShapeSet([wall]))[0]
    assert in_view(robot.physics, robot.model, points, occluders=ShapeSet([]))[0]


def test_points_behind_or_beside_the_cameras_are_not_seen():
    robot = SimRobot("reach", seed=0, render=False, nominal=True)
    base = robot.physics.pos[0]
    behind = base + np.array([-3.0, 0.0, 0.1])
    overhead = base + np.array([0.5, 0.0, 5.0])
    assert not in_view(robot.physics, robot.model, np.array([behind, overhead])).any()


def test_contact_sheet_frames_the_views_that_see_the_target():
    from panovine.sim.contact_sheet import SEEN, contact_sheet

    def make(render):
        return SimRobot("reach", seed=0, image_size=(32, 32), render=render, picks={"placement": "right_far"}, nominal=True)

    sheet = contact_sheet(make, rows=3, role="target")
    assert sheet.ndim == 3 and sheet.shape[2] == 3
    # right_far is in the base camera's view from the start: green frames appear
    green = np.all(sheet == np.array(SEEN, np.uint8), axis=-1)
    assert green.sum() > 3 * 4 * 32
