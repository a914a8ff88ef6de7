"""Signed distances and normals of boxes, cylinders and spheres, checked against brute force."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.sim.geometry import Shape, ShapeSet, axis_angle_matrix, rotation_from_euler_deg

coordinate = st.floats(-1.5, 1.5, allow_nan=False)
point = st.tuples(coordinate, coordinate, coordinate).map(np.array)
angles = st.tuples(st.floats(-180, 180), st.floats(-89, 89), st.floats(-180, 180))


def _surface_samples(shape: Shape, n: int = 40) -> np.ndarray:
    """Dense points on the shape's surface, in world coordinates (for a brute-force distance)."""
    u = np.linspace(-1, 1, n)
    if shape.kind == "box":
        a, b = np.meshgrid(u, u)
        faces = []
        for axis in range(3):
            for sign in (-1, 1):
                face = np.zeros((a.size, 3))
                others = [i for i in range(3) if i != axis]
                face[:, others[0]], face[:, others[1]], face[:, axis] = a.ravel(), b.ravel(), sign
                faces.append(face)
        local = np.vstack(faces) * shape.size
    else:
        theta = np.linspace(0, 2 * np.pi, 4 * n, endpoint=False)
        r, h = shape.size[0], shape.size[2]
        if shape.kind == "cylinder":
            t, z = np.meshgrid(theta, u)
            side = np.stack([r * np.cos(t.ravel()), r * np.sin(t.ravel()), h * z.ravel()], axis=1)
            rr, tt = np.meshgrid(np.linspace(0, r, n), theta)
            cap = np.stack([(rr * np.cos(tt)).ravel(), (rr * np.sin(tt)).ravel(), np.full(rr.size, h)], axis=1)
            local = np.vstack([side, cap, cap * [1, 1, -1]])
        else:
            t, ph = np.meshgrid(theta, np.linspace(0, np.pi, 2 * n))
            local = r * np.stack([(np.sin(ph) * np.cos(t)).ravel(), (np.sin(ph) * np.sin(t)).ravel(), np.cos(ph).ravel()], axis=1)
    return shape.center + local @ shape.rotation.T


def _inside(shape: Shape, p: np.ndarray) -> bool:
    local = (p - shape.center) @ shape.rotation
    if shape.kind == "box":
        return bool(np.all(np.abs(local) < shape.size))
    if shape.kind == "cylinder":
        return bool(np.hypot(local[0], local[1]) < shape.size[0] and abs(local[2]) < shape.size[2])
    return bool(np.linalg.norm(local) < shape.size[0])


@settings(max_examples=60, deadline=None)
@given(point, angles, st.sampled_from(["box", "cylinder", "sphere"]))
def test_distance_matches_brute_force(p, rpy, kind):
    size = {"box": np.array([0.4, 0.2, 0.3]), "cylinder": np.array([0.25, 0.25, 0.4]), "sphere": np.full(3, 0.3)}[kind]
    shape = Shape(kind, rotation_from_euler_deg(*rpy), np.array([0.1, -0.2, 0.05]), size)
    distance, normal, which = ShapeSet([shape]).distance(p[None])
    samples = _surface_samples(shape)
    brute = np.linalg.norm(samples - p, axis=1).min()
    sign = -1.0 if _inside(shape, p) else 1.0
    assert which[0] == 0
    assert abs(distance[0] - sign * brute) < 0.03  # sampling resolution
    assert np.isclose(np.linalg.norm(normal[0]), 1.0)
    if distance[0] > 0.02:
        # Outside, the normal points from the nearest surface point to p: stepping back along it by
        # the distance lands on the surface.
        on_surface = p - distance[0] * normal[0]
        again, _, _ = ShapeSet([shape]).distance(on_surface[None])
        assert abs(again[0]) < 1e-6


@settings(max_examples=40, deadline=None)
@given(st.lists(point, min_size=1, max_size=20))
def test_nearest_of_many_shapes_and_the_cutoff(points):
    points = np.array(points)
    shapes = [
        Shape("box", rotation_from_euler_deg(0, 0, 30), np.array([0.5, 0.0, 0.0]), np.array([0.2, 0.3, 0.1])),
        Shape("cylinder", np.eye(3), np.array([-0.6, 0.4, 0.2]), np.array([0.15, 0.15, 0.3])),
        Shape("sphere", np.eye(3), np.array([0.0, -0.8, -0.3]), np.full(3, 0.25)),
    ]
    shape_set = ShapeSet(shapes)
    distance, _, which = shape_set.distance(points)
    each = np.stack([shape_set.distance_to(points, i) for i in range(len(shapes))], axis=1)
    assert np.allclose(distance, each.min(axis=1))
    assert np.array_equal(which, each.argmin(axis=1))
    # A cutoff changes nothing for points within it of a shape.
    near, _, near_which = shape_set.distance(points, cutoff=0.1)
    close = distance <= 0.1
    assert np.allclose(near[close], distance[close]) and np.array_equal(near_which[close], which[close])
    assert np.all(near[~close] > 0.1)


def test_rotations_are_proper():
    r = rotation_from_euler_deg(10, -20, 30)
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    quarter = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    assert np.allclose(quarter @ [1, 0, 0], [0, 1, 0])  # right-handed about +z
