"""Signed distances from many points to many solid shapes at once (boxes, cylinders, spheres), with
the outward surface normal at the nearest point. The physics uses it for every contact question:
penetration of the body (a chain of spheres of the body radius), support from below, pushes on
free objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHAPE_KINDS = ("box", "cylinder", "sphere")
_AXES = np.eye(3)


def rotation_from_euler_deg(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """World-from-object rotation: yaw about z, then pitch about y, then roll about x (degrees)."""
    r, p, y = np.deg2rad([roll, pitch, yaw])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by `angle` (rad) about the unit vector `axis`, right-handed (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


@dataclass(frozen=True)
class Shape:
    kind: str  # 'box' | 'cylinder' | 'sphere'
    rotation: np.ndarray  # (3, 3) world-from-object
    center: np.ndarray  # (3,)
    size: np.ndarray  # (3,) box half extents / (radius, radius, half height), axis local z / (r, r, r)

    @property
    def pose(self) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.center
        return pose


class ShapeSet:
    """A fixed collection of shapes, stored per kind as stacked arrays so that one query answers
    for all points against all shapes with array operations."""

    def __init__(self, shapes: list[Shape]):
        self.shapes = list(shapes)
        self._groups = []
        for kind in SHAPE_KINDS:
            index = np.array([i for i, s in enumerate(self.shapes) if s.kind == kind], dtype=int)
            if index.size:
                rotation = np.stack([self.shapes[i].rotation for i in index])
                center = np.stack([self.shapes[i].center for i in index])
                size = np.stack([self.shapes[i].size for i in index])
                bound = np.linalg.norm(size, axis=1)  # radius of a sphere around the whole shape
                self._groups.append((kind, index, rotation, center, size, bound))

    def __len__(self) -> int:
        return len(self.shapes)

    def distance(self, points: np.ndarray, cutoff: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (N, 3) points: signed distance to the nearest shape (negative inside), the outward
        unit normal there (N, 3), and that shape's index (N,) (-1 and +inf when no shape is near).
        With a `cutoff`, shapes farther than it from every point are skipped: distances beyond the
        cutoff are then only known to be beyond it."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        n = points.shape[0]
        best = np.full(n, np.inf)
        normal = np.zeros((n, 3))
        normal[:, 2] = 1.0
        which = np.full(n, -1, dtype=int)
        if n == 0:
            return best, normal, which
        low, high = points.min(axis=0), points.max(axis=0)
        for kind, index, rotation, center, size, bound in self._groups:
            if np.isfinite(cutoff):
                gap = np.linalg.norm(np.maximum(np.maximum(low - center, center - high), 0.0), axis=1)
                near = gap <= bound + cutoff
                if not np.any(near):
                    continue
                index, rotation, center, size = index[near], rotation[near], center[near], size[near]
            local = np.einsum("nbj,bji->nbi", points[:, None, :] - center[None], rotation)
            d, n_local = _LOCAL_SDF[kind](local, size[None])
            k = np.argmin(d, axis=1)
            d_k = d[np.arange(n), k]
            closer = d_k < best
            if np.any(closer):
                rows = np.nonzero(closer)[0]
                best[rows] = d_k[rows]
                which[rows] = index[k[rows]]
                normal[rows] = np.einsum("nij,nj->ni", rotation[k[rows]], n_local[rows, k[rows]])
        return best, normal, which

    def distance_to(self, points: np.ndarray, shape_index: int) -> np.ndarray:
        """Signed distance of (N, 3) points to one shape of the set."""
        shape = self.shapes[shape_index]
        local = (np.asarray(points, float).reshape(-1, 3) - shape.center) @ shape.rotation
        d, _ = _LOCAL_SDF[shape.kind](local[:, None, :], shape.size[None, None])
        return d[:, 0]


def _box(local: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.abs(local) - half
    outside_vec = np.maximum(q, 0.0)
    outside = np.linalg.norm(outside_vec, axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    sign = np.where(local >= 0, 1.0, -1.0)
    # Outside: towards the point from the nearest surface point. Inside: out through the nearest face.
    with np.errstate(invalid="ignore", divide="ignore"):
        normal_out = sign * outside_vec / outside[..., None]
    normal_in = _AXES[np.argmax(q, axis=-1)] * sign
    is_out = outside > 0
    return outside + inside, np.where(is_out[..., None], normal_out, normal_in)


def _cylinder(local: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    radius, half_height = size[..., 0], size[..., 2]
    radial = np.linalg.norm(local[..., :2], axis=-1)
    q_r = radial - radius
    q_z = np.abs(local[..., 2]) - half_height
    out_r, out_z = np.maximum(q_r, 0.0), np.maximum(q_z, 0.0)
    outside = np.hypot(out_r, out_z)
    inside = np.minimum(np.maximum(q_r, q_z), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        radial_dir = np.where(radial[..., None] > 1e-12, local[..., :2] / radial[..., None], np.array([1.0, 0.0]))
    z_sign = np.where(local[..., 2] >= 0, 1.0, -1.0)
    radial_normal = np.concatenate([radial_dir, np.zeros_like(radial)[..., None]], axis=-1)
    cap_normal = np.zeros_like(local)
    cap_normal[..., 2] = z_sign
    with np.errstate(invalid="ignore", divide="ignore"):
        normal_out = (radial_normal * out_r[..., None] + cap_normal * out_z[..., None]) / outside[..., None]
    normal_in = np.where((q_r > q_z)[..., None], radial_normal, cap_normal)
    return outside + inside, np.where((outside > 0)[..., None], normal_out, normal_in)


def _sphere(local: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dist = np.linalg.norm(local, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = np.where(dist[..., None] > 1e-12, local / dist[..., None], np.array([0.0, 0.0, 1.0]))
    return dist - size[..., 0], normal


_LOCAL_SDF = {"box": _box, "cylinder": _cylinder, "sphere": _sphere}
