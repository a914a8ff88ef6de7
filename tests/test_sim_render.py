import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.sim import backends, render, render_gl
from panovine.sim.backends import make_renderer
from panovine.sim.render import (
    CAMERA_CLEARANCE_M,
    SHADING,
    CameraSet,
    Primitive,
    Tube,
    cameras_outside_tubes,
    focal_length_px,
    tube_segments,
)
from panovine.sim.render_scene import demo_scene

SKY = np.rint(np.asarray(SHADING.sky_rgb) * 255).astype(np.uint8)
CHECKER_SIZE_M = SHADING.checker_size_m


def _gl_available() -> bool:
    try:
        make_renderer(8, 8, "gl").close()
        return True
    except RuntimeError:
        return False


GL = _gl_available()
needs_gl = pytest.mark.skipif(not GL, reason="no OpenGL (EGL) context on this machine")
BACKENDS = [pytest.param("gl", marks=needs_gl), "numpy"]


@pytest.fixture(scope="module")
def renderer_for():
    """renderer_for(backend, height, width): one renderer per configuration for the whole module."""
    made = {}

    def get(backend, height, width):
        key = (backend, height, width)
        if key not in made:
            made[key] = make_renderer(height, width, backend)
        return made[key]

    yield get
    for r in made.values():
        r.close()


def _translation(t) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = t
    return pose


def _camera(position, forward, down=(0.0, 0.0, -1.0)) -> np.ndarray:
    """World from camera (OpenCV: +z forward, +x right, +y down), `down` only as a hint."""
    z = np.asarray(forward, float) / np.linalg.norm(forward)
    y = np.asarray(down, float) - (np.dot(down, z)) * z
    y /= np.linalg.norm(y)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    pose[:3, 3] = position
    return pose


def _cameras(*poses, visible=None, hfov=70.0) -> CameraSet:
    visible = np.ones(len(poses), bool) if visible is None else visible
    return CameraSet(np.array(poses), visible, hfov)


def _shaded(color, normal) -> np.ndarray:
    brightness = SHADING.ambient + SHADING.diffuse * (0.5 + 0.5 * np.dot(normal, SHADING.light_direction))
    return np.rint(np.asarray(color) * brightness * 255)


def _not_sky(frame: np.ndarray) -> np.ndarray:
    return np.any(frame != SKY, axis=-1)


LOOK_X = _camera((0, 0, 0), (1, 0, 0))  # at the origin, looking along +x, image right = world -y


@pytest.mark.parametrize("backend", BACKENDS)
def test_views_have_the_requested_shape(renderer_for, backend):
    frames = renderer_for(backend, 40, 56).render([], [], _cameras(LOOK_X, LOOK_X, LOOK_X))
    assert frames.shape == (3, 40, 56, 3) and frames.dtype == np.uint8
    assert np.all(frames == SKY)


@pytest.mark.parametrize("backend", BACKENDS)
def test_box_face_appears_where_it_projects_with_its_shaded_colour(renderer_for, backend):
    height, width = 48, 64
    color = (0.9, 0.2, 0.1)
    # box centre 2 m ahead, 0.5 m to the left and 0.3 m up; its near face (normal -x) is at depth 1.9 m
    box = Primitive("box", _translation((2.0, 0.5, 0.3)), (0.1, 0.1, 0.1), color)
    frame = renderer_for(backend, height, width).render([box], [], _cameras(LOOK_X))[0]
    focal = focal_length_px(width, 70.0)
    u = focal * -0.5 / 1.9 + (width - 1) / 2
    v = focal * -0.3 / 1.9 + (height - 1) / 2
    half = focal * 0.1 / 1.9
    covered = _not_sky(frame)
    rows, cols = np.nonzero(covered)
    assert abs(cols.mean() - u) < 1.0 and abs(rows.mean() - v) < 1.0
    assert abs(covered.sum() - (2 * half) ** 2) < 4 * 2 * half  # within about a pixel around the edge
    centre = frame[int(round(v)), int(round(u))].astype(int)
    assert np.all(np.abs(centre - _shaded(color, (-1, 0, 0))) <= 2)
    assert u < width / 2 and v < height / 2  # top left: left and up in the world


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_round_primitives_appear_centred_on_their_projection(renderer_for, backend, kind):
    height, width = 48, 48
    color = (0.1, 0.3, 0.9)
    size = (0.15, 0.15, 0.25) if kind == "cylinder" else (0.15, 0.15, 0.15)
    shape = Primitive(kind, _translation((1.5, -0.3, 0.0)), size, color)
    frame = renderer_for(backend, height, width).render([shape], [], _cameras(LOOK_X))[0]
    focal = focal_length_px(width, 70.0)
    rows, cols = np.nonzero(_not_sky(frame))
    # the silhouette centre projects slightly nearer the image centre than the object's centre; 1 px slack
    assert abs(cols.mean() - (focal * 0.3 / 1.5 + (width - 1) / 2)) < 1.5
    assert abs(rows.mean() - (height - 1) / 2) < 1.5
    assert cols.min() > width / 2 - 2  # right of centre: world -y is image right
    # the blue channel dominates wherever the object is seen
    pixels = frame[rows, cols].astype(int)
    assert np.all(pixels[:, 2] > pixels[:, 0]) and np.all(pixels[:, 2] > pixels[:, 1])


@pytest.mark.parametrize("backend", BACKENDS)
def test_hidden_camera_is_black_and_changes_no_other_view(renderer_for, backend):
    r = renderer_for(backend, 32, 32)
    box = Primitive("box", _translation((2.0, 0.0, 0.0)), (0.3, 0.3, 0.3), (0.2, 0.8, 0.2))
    side = _camera((0, 0, 0), (1, 0.3, 0))
    frames = r.render([box], [], _cameras(LOOK_X, side, LOOK_X, visible=np.array([True, False, True])))
    assert np.all(frames[1] == 0)
    alone = r.render([box], [], _cameras(LOOK_X))[0]
    assert np.array_equal(frames[0], alone) and np.array_equal(frames[2], alone)
    assert _not_sky(alone).any()
    assert np.all(r.render([box], [], _cameras(LOOK_X, visible=np.array([False]))) == 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_camera_looking_away_sees_no_object(renderer_for, backend):
    scene = [
        Primitive("box", _translation((2.0, 0.0, 0.0)), (0.3, 0.3, 0.3), (0.9, 0.1, 0.1)),
        Primitive("sphere", _translation((1.0, 1.0, 0.5)), (0.2, 0.2, 0.2), (0.1, 0.1, 0.9)),
    ]
    tube = Tube(np.array([[0.5, -1.0, 0.0], [1.5, -1.0, 0.0]]), 0.08, np.array([[0.9, 0.5, 0.1]]))
    away = _camera((0, 0, 0), (-1, 0, 0))
    frames = renderer_for(backend, 32, 32).render(scene, [tube], _cameras(away, LOOK_X))
    assert np.all(frames[0] == SKY)
    assert _not_sky(frames[1]).any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_objects_beyond_far_are_not_drawn(backend):
    box = Primitive("box", _translation((25.0, 0.0, 0.0)), (1.0, 4.0, 4.0), (0.9, 0.1, 0.1))  # face at 24 m
    with make_renderer(32, 32, backend, far=20.0) as r:
        assert np.all(r.render([box], [], _cameras(LOOK_X)) == SKY)
    with make_renderer(32, 32, backend, far=30.0) as r:
        assert _not_sky(r.render([box], [], _cameras(LOOK_X))[0]).any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_checker_floor_shows_two_tones_that_swap_when_the_camera_moves_one_square(renderer_for, backend):
    floor = Primitive("box", _translation((0, 0, -0.05)), (10, 10, 0.05), (0.8, 0.8, 0.8), texture="checker")
    # straight down from 1.5 m over a square's centre, so the centre pixel is well inside one square
    centre = CHECKER_SIZE_M * 0.5
    down_a = _camera((centre, centre, 1.5), (0, 0, -1), down=(1, 0, 0))
    down_b = _camera((centre + CHECKER_SIZE_M, centre, 1.5), (0, 0, -1), down=(1, 0, 0))
    frames = renderer_for(backend, 48, 48).render([floor], [], _cameras(down_a, down_b)).astype(int)
    tones = np.unique(frames[0].reshape(-1, 3), axis=0)
    assert len(tones) == 2
    bright_fraction = np.mean(np.all(frames[0] == tones.max(axis=0), axis=-1))
    assert 0.3 < bright_fraction < 0.7
    assert not np.array_equal(frames[0][24, 24], frames[1][24, 24])


def _body_camera(points, s, radius_from_axis, tilt_deg=60.0):
    """A camera on top of a straight tube along +x at arc length s, facing distal at tilt_deg to the axis,
    image down towards the body."""
    tilt = np.deg2rad(tilt_deg)
    forward = (np.cos(tilt), 0.0, np.sin(tilt))
    return _camera(points[0] + (s, 0, radius_from_axis), forward, down=(0, 0, -1))


@pytest.mark.parametrize("backend", BACKENDS)
def test_body_camera_never_sees_the_inside_of_its_own_tube(renderer_for, backend):
    radius, color = 0.08, (1.0, 0.5, 0.0)
    points = np.array([[0.0, 0.0, 0.5], [2.0, 0.0, 0.5]])
    tube = Tube(points, radius, np.array([color]))
    poses = [
        _body_camera(points, 1.0, radius + offset, tilt_deg=tilt)
        for tilt in (60.0, 20.0)
        for offset in (-0.005, CAMERA_CLEARANCE_M)  # sunk into the fabric, and on its surface
    ]
    frames = renderer_for(backend, 48, 48).render([], [tube], _cameras(*poses))
    # a sunk camera is moved out to the surface: the same picture as a camera placed there
    assert np.array_equal(frames[0], frames[1]) and np.array_equal(frames[2], frames[3])
    # at 60 degrees to the axis the whole field (+-35 degrees) is above the surface: all sky
    assert np.all(frames[1] == SKY)
    # at 20 degrees the lowest rays dip into the body within millimetres of the lens: they show its
    # outside fabric (not the inside, not the scene behind it); the upper half is sky
    body = _not_sky(frames[3])
    assert not body[:24].any() and body[-1].all()
    assert np.all(frames[3][body][:, 0] > frames[3][body][:, 2])


@pytest.mark.parametrize("backend", BACKENDS)
def test_body_camera_sees_its_body_bend_up_ahead(renderer_for, backend):
    radius, color = 0.08, (1.0, 0.5, 0.0)
    # along +x, then a 90 degree bend up at x = 1 m
    arc = np.deg2rad(np.linspace(0, 90, 10))
    bend = np.column_stack([1.0 + 0.2 * np.sin(arc), np.zeros_like(arc), 0.28 - 0.2 * np.cos(arc)])
    points = np.vstack([[0.0, 0.0, 0.08], bend, [[1.2, 0.0, 1.5]]])
    tube = Tube(points, radius, np.tile(color, (len(points) - 1, 1)))
    camera = _body_camera(points, 0.3, radius + 0.005)
    frame = renderer_for(backend, 48, 48).render([], [tube], _cameras(camera))[0]
    rows, cols = np.nonzero(_not_sky(frame))
    # seen from 0.9 m behind and looking up at 60 degrees: the rising part, a vertical strip in the
    # middle of the lower half (elevations 25 to 56 degrees)
    assert len(rows) > 0.02 * 48 * 48
    assert rows.min() > 16 and abs(cols.mean() - 23.5) < 1.0


@needs_gl
def test_gl_and_numpy_render_the_demo_scene_alike(renderer_for):
    primitives, tubes, cameras = demo_scene()
    gl = renderer_for("gl", 40, 48).render(primitives, tubes, cameras).astype(int)
    ray = renderer_for("numpy", 40, 48).render(primitives, tubes, cameras).astype(int)
    close = np.abs(gl - ray).max(axis=-1) <= 6
    assert close.mean() > 0.98
    # object coverage: what is sky in one is sky in the other, and the body covers the same pixels
    assert np.mean(_not_sky(gl.astype(np.uint8)) == _not_sky(ray.astype(np.uint8))) > 0.99
    gl_body = _not_sky(renderer_for("gl", 40, 48).render([], tubes, cameras))
    ray_body = _not_sky(renderer_for("numpy", 40, 48).render([], tubes, cameras))
    assert gl_body.sum() > 200
    assert (gl_body & ray_body).sum() / (gl_body | ray_body).sum() > 0.9


@needs_gl
def test_gl_renderers_in_one_process_do_not_draw_into_each_other():
    box = [Primitive("box", _translation((2.0, 0.0, 0.0)), (0.3, 0.3, 0.3), (0.9, 0.1, 0.1))]
    sphere = [Primitive("sphere", _translation((2.0, 0.5, 0.0)), (0.3, 0.3, 0.3), (0.1, 0.1, 0.9))]
    cameras = _cameras(LOOK_X)
    with make_renderer(32, 32, "gl") as first, make_renderer(32, 32, "gl") as second:
        box_view = first.render(box, [], cameras)
        sphere_view = second.render(sphere, [], cameras)
        make_renderer(32, 32, "gl").close()  # a third context made current, then destroyed
        assert np.array_equal(first.render(box, [], cameras), box_view)
        assert np.array_equal(second.render(sphere, [], cameras), sphere_view)
    assert not np.array_equal(box_view, sphere_view)


def test_auto_falls_back_to_numpy_once_logged(monkeypatch, caplog):
    def no_context(*args, **kwargs):
        raise RuntimeError("no EGL display")

    monkeypatch.setattr(render_gl.GLRenderer, "__init__", no_context)
    monkeypatch.setattr(backends, "_gl_failure_logged", False)
    with caplog.at_level(logging.WARNING, logger="panovine.sim.backends"):
        first, second = make_renderer(8, 8), make_renderer(8, 8)
    assert first.backend == second.backend == "numpy"
    warnings = [rec for rec in caplog.records if "no EGL display" in rec.getMessage()]
    assert len(warnings) == 1
    with pytest.raises(RuntimeError, match="no EGL display"):
        make_renderer(8, 8, "gl")


def test_bad_arguments_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="backend"):
        make_renderer(8, 8, "vulkan")
    with pytest.raises(ValueError, match="near"):
        make_renderer(8, 8, "numpy", near=1.0, far=0.5)
    with pytest.raises(ValueError, match="Primitive.kind"):
        Primitive("cone", np.eye(4), (1, 1, 1), (1, 1, 1))
    with pytest.raises(ValueError, match="Primitive.pose"):
        Primitive("box", np.eye(3), (1, 1, 1), (1, 1, 1))
    with pytest.raises(ValueError, match="Primitive.size of a cylinder"):
        Primitive("cylinder", np.eye(4), (1, 2, 1), (1, 1, 1))
    with pytest.raises(ValueError, match="Primitive.texture"):
        Primitive("box", np.eye(4), (1, 1, 1), (1, 1, 1), texture="wood")
    with pytest.raises(ValueError, match="Tube.colors"):
        Tube(np.zeros((3, 3)), 0.1, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="CameraSet.visible"):
        CameraSet(np.tile(np.eye(4), (2, 1, 1)), np.ones(3, bool), 60.0)


def test_camera_inside_a_tube_moves_out_to_the_clearance_and_others_stay():
    segments = tube_segments(Tube(np.array([[0.0, 0, 0], [1.0, 0, 0]]), 0.1, np.ones((1, 3))))
    inside = _camera((0.5, 0.0, 0.05), (0, 0, 1), down=(1, 0, 0))
    outside = _camera((0.5, 0.3, 0.0), (0, 1, 0))
    moved = cameras_outside_tubes(np.array([inside, outside]), [segments])
    np.testing.assert_allclose(moved[0, :3, 3], (0.5, 0.0, 0.1 + CAMERA_CLEARANCE_M))
    np.testing.assert_array_equal(moved[0, :3, :3], inside[:3, :3])
    np.testing.assert_array_equal(moved[1], outside)


def test_tube_segments_merge_straight_runs_but_keep_bends_and_colour_changes():
    straight = np.column_stack([np.linspace(0, 2, 51), np.zeros(51), np.zeros(51)])
    one_colour = np.tile([0.5, 0.5, 0.5], (50, 1))
    merged = tube_segments(Tube(straight, 0.08, one_colour))
    assert len(merged.starts) == 1
    np.testing.assert_allclose(merged.points[[0, -1]], straight[[0, -1]])
    banded = one_colour.copy()
    banded[25:] = (0.2, 0.2, 0.2)
    assert len(tube_segments(Tube(straight, 0.08, banded)).starts) == 2
    coincident = np.vstack([straight[:1], straight[:1], straight[1:]])
    assert len(tube_segments(Tube(coincident, 0.08, np.tile([0.5, 0.5, 0.5], (51, 1)))).starts) == 1
    assert tube_segments(Tube(np.zeros((4, 3)), 0.08, np.ones((3, 3)))) is None


@settings(max_examples=40, deadline=None)
@given(
    turn_deg=st.floats(-120, 120),
    nodes=st.integers(3, 80),
    length=st.floats(0.2, 6.0),
)
def test_merged_tube_stays_close_to_every_original_node(turn_deg, nodes, length):
    # a planar arc of the given total turn
    heading = np.deg2rad(turn_deg) * np.linspace(0, 1, nodes - 1)
    steps = (length / (nodes - 1)) * np.column_stack([np.cos(heading), np.sin(heading), np.zeros(nodes - 1)])
    points = np.vstack([[0, 0, 0], np.cumsum(steps, axis=0)])
    merged = tube_segments(Tube(points, 0.08, np.tile([0.5, 0.5, 0.5], (nodes - 1, 1))))
    np.testing.assert_allclose(merged.points[[0, -1]], points[[0, -1]])
    np.testing.assert_allclose(merged.starts[1:], merged.ends[:-1])
    nearest = render._closest_points_on_segments(points, merged.starts, merged.ends)
    deviation = np.linalg.norm(points[:, None] - nearest, axis=2).min(axis=1)
    # A chord over a stretch that turns by theta strays by at most stretch x theta / 8 on a smooth arc and
    # / 4 where the turn is one kink halfway (few nodes: nodes=3, turn_deg=2 is that case).
    bound = length * np.deg2rad(render.TUBE_MERGE_TURN_DEG) / 4 * 1.01 + 1e-9
    assert deviation.max() <= bound


def _outward_faces(positions, normals, triangles) -> np.ndarray:
    """Per non-degenerate triangle: does its counter-clockwise winding agree with its vertex normals?"""
    a, b, c = (positions[triangles[:, i]] for i in range(3))
    face = np.cross(b - a, c - a)
    keep = np.linalg.norm(face, axis=1) > 1e-9
    vertex_normals = normals[triangles].sum(axis=1)
    return np.einsum("ij,ij->i", face[keep], vertex_normals[keep]) > 0


@pytest.mark.parametrize("mesh", [render_gl.unit_box(), render_gl.unit_cylinder(), render_gl.unit_sphere()])
def test_unit_meshes_wind_counter_clockwise_seen_from_outside(mesh):
    assert np.all(_outward_faces(*mesh))


def test_tube_mesh_winds_counter_clockwise_seen_from_outside():
    _, tubes, _ = demo_scene()
    vertices, indices = render_gl.scene_mesh([], [tube_segments(t) for t in tubes])
    assert np.all(_outward_faces(vertices[:, :3], vertices[:, 3:6], indices.reshape(-1, 3)))
