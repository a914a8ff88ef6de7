"""The simulator's cameras: every view of a scene rendered in one call, black for hidden cameras.

Scene description (world frame: metres, z up, gravity along -z):
- `Primitive`: a box, a cylinder (along its local z) or a sphere, with a flat colour or a world-aligned
  checker (`texture="checker"`, squares of `SHADING.checker_size_m`) so motion over a floor is visible;
- `Tube`: the robot's body, a swept circle along a polyline with a colour per segment and round ends;
- `CameraSet`: world-from-camera poses in the OpenCV convention (+z forward, +x right, +y down), a
  revealed flag per camera and the horizontal field of view (square pixels, principal point centred).

Backends (`panovine.sim.backends.make_renderer`):
- "gl": moderngl on a headless EGL context (Mesa llvmpipe on CPU-only machines). All views are drawn by
  one instanced draw call into a tile atlas: each instance is one camera, user clip planes keep it inside
  its tile, and the atlas is read back once (`sim/render_gl.py`).
- "numpy": vectorised ray casting against the same shapes (tube = capsules), with per-tile frustum
  culling so that each ray is only tested against shapes near it (`sim/render_numpy.py`).
- "auto": "gl" when an EGL context can be made, otherwise "numpy" (the reason is logged once).
Both backends shade alike (ambient + one wrapped directional light, the same checker) and agree except
along edges (single pixels) and on the tube's outline (GL draws 12-sided rings, numpy exact capsules).
Straight runs of the tube are merged into single segments first (`tube_segments`), for both backends.

Cameras on the body: a camera sits on the surface of the tube that carries it, so it must never see that
tube from the inside. Two rules together guarantee it: only surfaces that a ray enters from outside are
drawn (back faces are culled; the ray caster takes entry points only), and any camera found inside a tube,
or closer than `CAMERA_CLEARANCE_M` to its surface, is first moved out along the surface normal to that
clearance. Nothing in front of a lens is clipped away (only surfaces nearer than MIN_DEPTH_M = 0.1 mm):
a ray that meets the body right next to the lens sees the body, not the scene behind it. `near` (2 cm
by default) only sets the GL depth buffer's range: surfaces nearer than it are kept but share the
nearest depth, so GL orders them by drawing order (scene before bodies) where numpy orders them truly.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PRIMITIVE_KINDS = ("box", "cylinder", "sphere")
TEXTURES = (None, "checker")
CAMERA_CLEARANCE_M = 0.002
TUBE_MERGE_TURN_DEG = 2.0
MIN_DEPTH_M = 1e-4


@dataclass(frozen=True)
class Shading:
    """How both backends light a surface, so that they produce the same picture:
    brightness = ambient + diffuse * (1 + n.l) / 2, a "wrapped" directional light, so that faces turned
    away from the light still differ from each other and shapes read in every view; a world-aligned
    checker darkens every other `checker_size_m` square by `checker_dark`."""

    sky_rgb: tuple[float, float, float] = (0.80, 0.86, 0.92)
    ambient: float = 0.22
    diffuse: float = 0.78
    light_towards: tuple[float, float, float] = (0.35, 0.22, 1.0)  # surface -> light (normalised in use)
    checker_size_m: float = 0.25
    checker_dark: float = 0.55

    @property
    def light_direction(self) -> np.ndarray:
        d = np.asarray(self.light_towards, np.float64)
        return d / np.linalg.norm(d)


SHADING = Shading()


def _as_array(owner: object, name: str, shape: tuple[int | None, ...], value) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        want = ", ".join("N" if s is None else str(s) for s in shape)
        raise ValueError(f"{type(owner).__name__}.{name} must have shape ({want}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{type(owner).__name__}.{name} must be finite")
    object.__setattr__(owner, name, array)
    return array


@dataclass(frozen=True, eq=False)
class Primitive:
    """A solid in the scene. `size`: half extents for a box, (radius, radius, half height) for a cylinder
    along its local z, (r, r, r) for a sphere. `color`: RGB in 0..1."""

    kind: str
    pose: np.ndarray  # (4, 4) world from object
    size: np.ndarray  # (3,)
    color: np.ndarray  # (3,)
    texture: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in PRIMITIVE_KINDS:
            raise ValueError(f"Primitive.kind must be one of {PRIMITIVE_KINDS}, got {self.kind!r}")
        if self.texture not in TEXTURES:
            raise ValueError(f"Primitive.texture must be one of {TEXTURES}, got {self.texture!r}")
        _as_array(self, "pose", (4, 4), self.pose)
        size = _as_array(self, "size", (3,), self.size)
        if np.any(size <= 0):
            raise ValueError(f"Primitive.size must be positive, got {size}")
        if (self.kind == "cylinder" and size[0] != size[1]) or (self.kind == "sphere" and np.ptp(size) > 0):
            raise ValueError(f"Primitive.size of a {self.kind} must repeat its radius, got {size}")
        _as_array(self, "color", (3,), self.color)


@dataclass(frozen=True, eq=False)
class Tube:
    """The body: a circle of `radius` swept along the centreline `points`; segment i (points i..i+1) has
    colour `colors[i]`. Both ends are closed by hemispheres."""

    points: np.ndarray  # (N, 3)
    radius: float
    colors: np.ndarray  # (N - 1, 3)

    def __post_init__(self) -> None:
        points = _as_array(self, "points", (None, 3), self.points)
        if len(points) < 2:
            raise ValueError(f"Tube.points needs at least 2 points, got {len(points)}")
        _as_array(self, "colors", (len(points) - 1, 3), self.colors)
        if not self.radius > 0:
            raise ValueError(f"Tube.radius must be positive, got {self.radius}")


@dataclass(frozen=True, eq=False)
class CameraSet:
    world_from_camera: np.ndarray  # (C, 4, 4), OpenCV convention
    visible: np.ndarray  # (C,) bool
    hfov_deg: float

    def __post_init__(self) -> None:
        poses = _as_array(self, "world_from_camera", (None, 4, 4), self.world_from_camera)
        visible = np.asarray(self.visible, dtype=bool)
        if visible.shape != (len(poses),):
            raise ValueError(f"CameraSet.visible must have shape ({len(poses)},), got {visible.shape}")
        object.__setattr__(self, "visible", visible)
        if not 0 < self.hfov_deg < 180:
            raise ValueError(f"CameraSet.hfov_deg must be in (0, 180), got {self.hfov_deg}")


def focal_length_px(width: int, hfov_deg: float) -> float:
    """Pinhole focal length in pixels; pixels are square, so the vertical field follows the aspect."""
    return (width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0)


@dataclass(frozen=True)
class TubeSegments:
    """A tube without zero-length segments, as both backends consume it."""

    starts: np.ndarray  # (S, 3)
    ends: np.ndarray  # (S, 3)
    radius: float
    colors: np.ndarray  # (S, 3)

    @property
    def points(self) -> np.ndarray:
        return np.vstack([self.starts, self.ends[-1:]])

    @property
    def directions(self) -> np.ndarray:
        d = self.ends - self.starts
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def tube_segments(tube: Tube) -> TubeSegments | None:
    """The tube as both backends draw it; None if it has no length.

    Segments shorter than 0.1 mm (coincident nodes, e.g. at the base) are dropped. Runs of segments of
    one colour are merged into chords while the body turns by less than TUBE_MERGE_TURN_DEG along them:
    the physics keeps a node every few cm, but straight stretches need no vertices, and a merged chord
    strays from the arc by at most length x turn / 8 (4 mm over a metre at 2 degrees; / 4 where the
    whole turn is one kink halfway along, as on a polyline of few nodes)."""
    lengths = np.linalg.norm(np.diff(tube.points, axis=0), axis=1)
    keep = lengths > 1e-4
    if not keep.any():
        return None
    points = np.vstack([tube.points[:1], tube.points[1:][keep]])
    colors = tube.colors[keep]
    directions = np.diff(points, axis=0)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", directions[:-1], directions[1:]), -1.0, 1.0))
    # Interior node i+1 stays when the accumulated turn crosses a multiple of the limit, or the colour changes.
    turn_steps = np.floor(np.cumsum(turn) / np.deg2rad(TUBE_MERGE_TURN_DEG))
    crosses = np.diff(np.concatenate([[0.0], turn_steps])) > 0
    recolored = np.any(colors[1:] != colors[:-1], axis=1)
    node_kept = np.concatenate([[True], crosses | recolored, [True]])
    kept = points[node_kept]
    # A merged chord takes the colour of its first original segment (all of the run share it).
    chord_colors = colors[np.flatnonzero(node_kept)[:-1]]
    return TubeSegments(kept[:-1], kept[1:], float(tube.radius), chord_colors)


def _closest_points_on_segments(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(P, S, 3): for every point, its closest point on every segment."""
    axis = ends - starts
    rel = points[:, None, :] - starts[None, :, :]
    along = np.clip(np.einsum("psk,sk->ps", rel, axis) / np.einsum("sk,sk->s", axis, axis), 0.0, 1.0)
    return starts[None] + along[..., None] * axis[None]


def cameras_outside_tubes(world_from_camera: np.ndarray, tubes: Sequence[TubeSegments]) -> np.ndarray:
    """Moves every camera that lies inside a tube, or within CAMERA_CLEARANCE_M of its surface, out along
    the surface normal to that clearance (see the module docstring). Orientation is kept."""
    poses = world_from_camera.copy()
    for tube in tubes:
        origins = poses[:, :3, 3]
        nearest = _closest_points_on_segments(origins, tube.starts, tube.ends)
        offsets = origins[:, None, :] - nearest
        distances = np.linalg.norm(offsets, axis=2)
        closest = np.argmin(distances, axis=1)
        rows = np.arange(len(poses))
        distance = distances[rows, closest]
        wanted = tube.radius + CAMERA_CLEARANCE_M
        too_close = distance < wanted
        if not too_close.any():
            continue
        offset = offsets[rows, closest]
        # A camera exactly on the centreline has no outward direction: push it along its own -y (image
        # up), which is away from the body for a body-mounted camera looking outwards.
        degenerate = distance < 1e-9
        offset[degenerate] = -poses[degenerate, :3, 1]
        normal = offset / np.linalg.norm(offset, axis=1, keepdims=True)
        base = nearest[rows, closest]
        poses[too_close, :3, 3] = base[too_close] + wanted * normal[too_close]
    return poses


class Renderer(abc.ABC):
    """Renders (C, H, W, 3) uint8 RGB views; all-black for cameras whose `visible` flag is False.
    Use `close()` (or a `with` block) to release the backend's resources."""

    backend: str

    def __init__(self, height: int, width: int, near: float, far: float) -> None:
        if height < 1 or width < 1:
            raise ValueError(f"image size must be positive, got {height}x{width}")
        if not 0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        self.height, self.width, self.near, self.far = int(height), int(width), float(near), float(far)

    def render(self, primitives: Sequence[Primitive], tubes: Sequence[Tube], cameras: CameraSet) -> np.ndarray:
        frames = np.zeros((len(cameras.visible), self.height, self.width, 3), np.uint8)
        if not cameras.visible.any():
            return frames
        segments = [s for s in (tube_segments(t) for t in tubes) if s is not None]
        poses = cameras_outside_tubes(cameras.world_from_camera[cameras.visible], segments)
        frames[cameras.visible] = self._render_views(list(primitives), segments, poses, float(cameras.hfov_deg))
        return frames

    @abc.abstractmethod
    def _render_views(
        self, primitives: list[Primitive], tubes: list[TubeSegments], world_from_camera: np.ndarray, hfov_deg: float
    ) -> np.ndarray:
        """(V, H, W, 3) uint8 for the V cameras given (all of them visible)."""

    def close(self) -> None:
        """Release backend resources. Idempotent."""

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
