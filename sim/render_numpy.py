"""Pure-numpy backend of `panovine.sim.render`: vectorised ray casting, one ray per pixel centre.

The scene becomes convex pieces of three kinds: boxes, finite cylinders and spheres. The tube is a chain
of capsules: a cylinder per segment, a sphere at each end and at every node where it bends (a straight
node is already covered by its two cylinders).

Work is bounded by culling: each image is cut into TILE x TILE pixel tiles, each tile's rays fit in a
cone, and a piece is intersected only with the rays of tiles whose cone meets its bounding sphere. All
arithmetic runs in the camera frame, where a pixel's ray direction is (x, y, 1): the ray parameter is
then the depth along the optical axis, the quantity GL clips against. A ray takes the nearest surface it
enters between MIN_DEPTH_M and `far`; surfaces it would leave (back faces) never count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panovine.sim.render import MIN_DEPTH_M, SHADING, Primitive, Renderer, TubeSegments, focal_length_px

TILE = 16
CANDIDATES_PER_CHUNK = 1 << 18  # rays x pieces evaluated at once: bounds temporary memory (~50 MB)
BEND_NEEDS_SPHERE_COS = np.cos(np.deg2rad(1.0))
_KINDS = ("box", "cylinder", "sphere")


@dataclass
class _Pieces:
    """One kind of convex piece in world coordinates (fields a kind does not use hold placeholders)."""

    kind: str
    center: np.ndarray  # (P, 3)
    rotation: np.ndarray  # (P, 3, 3) world from local: boxes (local axes as columns)
    axis: np.ndarray  # (P, 3) unit: cylinders
    extent: np.ndarray  # (P, 3) half extents (box) / (radius, half height, -) cylinder / (radius, -, -) sphere
    color: np.ndarray  # (P, 3)
    checker: np.ndarray  # (P,) bool

    @property
    def bounding_radius(self) -> np.ndarray:
        if self.kind == "box":
            return np.linalg.norm(self.extent, axis=1)
        if self.kind == "cylinder":
            return np.hypot(self.extent[:, 0], self.extent[:, 1])
        return self.extent[:, 0]


def _pieces(primitives: list[Primitive], tubes: list[TubeSegments]) -> list[_Pieces]:
    rows: dict[str, list[tuple]] = {kind: [] for kind in _KINDS}
    for p in primitives:
        rotation, center = p.pose[:3, :3], p.pose[:3, 3]
        axis = rotation[:, 2] / np.linalg.norm(rotation[:, 2])
        extent = {"box": p.size, "cylinder": (p.size[0], p.size[2], 0.0), "sphere": (p.size[0], 0.0, 0.0)}[p.kind]
        rows[p.kind].append((center, rotation, axis, extent, p.color, p.texture == "checker"))
    for tube in tubes:
        dirs, lengths = tube.directions, np.linalg.norm(tube.ends - tube.starts, axis=1)
        for start, direction, length, color in zip(tube.starts, dirs, lengths, tube.colors):
            extent = (tube.radius, 0.5 * length, 0.0)
            rows["cylinder"].append((start + 0.5 * length * direction, np.eye(3), direction, extent, color, False))
        bent = np.flatnonzero(np.einsum("ij,ij->i", dirs[:-1], dirs[1:]) < BEND_NEEDS_SPHERE_COS) + 1
        # A bent node takes the colour of the segment that starts there.
        for node, color in [(0, tube.colors[0]), *((n, tube.colors[n]) for n in bent), (len(dirs), tube.colors[-1])]:
            rows["sphere"].append((tube.points[node], np.eye(3), np.zeros(3), (tube.radius, 0.0, 0.0), color, False))
    pieces = []
    for kind, items in rows.items():
        if items:
            center, rotation, axis, extent, color, checker = (np.array(column) for column in zip(*items))
            pieces.append(_Pieces(kind, center, rotation, axis, np.asarray(extent, float), color, checker.astype(bool)))
    return pieces


@dataclass(frozen=True)
class _Tiles:
    """Camera-frame rays by tile; a ray is (x, y, 1), so every dot product with it is linear in x, y."""

    pixels: np.ndarray  # (T, TILE*TILE) flat pixel index per tile (edge tiles repeat their last pixel)
    x: np.ndarray  # (T, TILE*TILE) float32
    y: np.ndarray  # (T, TILE*TILE) float32
    length_sq: np.ndarray  # (T, TILE*TILE) float32: x^2 + y^2 + 1
    axis: np.ndarray  # (T, 3) unit cone axis
    cos_half_angle: np.ndarray  # (T,)
    sin_half_angle: np.ndarray  # (T,)
    all_rays: np.ndarray  # (H*W, 3) camera-frame ray per pixel


def _make_tiles(height: int, width: int, focal: float) -> _Tiles:
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0

    def ray(row, col):
        return np.stack(np.broadcast_arrays((col - cx) / focal, (row - cy) / focal, 1.0), axis=-1)

    offsets = np.arange(TILE)
    pixel_lists, axes, half_angles = [], [], []
    for top in range(0, height, TILE):
        rows = np.minimum(top + offsets, height - 1)
        for left in range(0, width, TILE):
            cols = np.minimum(left + offsets, width - 1)
            pixel_lists.append((rows[:, None] * width + cols[None, :]).reshape(-1))
            center = ray((rows[0] + rows[-1]) / 2, (cols[0] + cols[-1]) / 2)
            center = center / np.linalg.norm(center)
            corners = ray(np.array([rows[0], rows[0], rows[-1], rows[-1]]) + np.array([-0.5, -0.5, 0.5, 0.5]),
                          np.array([cols[0], cols[-1], cols[0], cols[-1]]) + np.array([-0.5, 0.5, -0.5, 0.5]))
            corners /= np.linalg.norm(corners, axis=1, keepdims=True)
            axes.append(center)
            half_angles.append(np.arccos(np.clip(corners @ center, -1, 1)).max() + 1e-3)
    pixels = np.array(pixel_lists)
    all_rays = ray(*np.divmod(np.arange(height * width), width))
    half = np.array(half_angles)
    tile_rays = all_rays[pixels].astype(np.float32)
    return _Tiles(
        pixels,
        tile_rays[..., 0],
        tile_rays[..., 1],
        np.einsum("trk,trk->tr", tile_rays, tile_rays),
        np.array(axes),
        np.cos(half),
        np.sin(half),
        all_rays,
    )


def _cull(tiles: _Tiles, centers_cam: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(V, T, P) bool: the bounding sphere of piece p (centre in camera v's frame) may meet tile t's cone."""
    distance = np.linalg.norm(centers_cam, axis=-1)  # (V, P)
    sin_b = np.clip(radius[None] / np.maximum(distance, 1e-12), 0.0, 1.0)
    cos_b = np.sqrt(1.0 - sin_b**2)
    cos_angle = np.einsum("tk,vpk->vtp", tiles.axis, centers_cam) / np.maximum(distance, 1e-12)[:, None, :]
    # angle <= half_angle + asin(r / d)  <=>  cos(angle) >= cos(half_angle + asin(r / d))  (while the sum < pi)
    cos_half, sin_half = tiles.cos_half_angle[None, :, None], tiles.sin_half_angle[None, :, None]
    cos_limit = cos_half * cos_b[:, None] - sin_half * sin_b[:, None]
    return (cos_angle >= cos_limit) | (distance <= radius[None])[:, None, :]


def _entry(enter_t, exit_t, far: float) -> np.ndarray:
    """The depth at which rays enter a convex piece, given where they are inside it (enter_t..exit_t);
    inf where they miss it, start inside it, or enter beyond `far`."""
    hit = (enter_t <= exit_t) & (enter_t >= MIN_DEPTH_M) & (enter_t <= far)
    return np.where(hit, enter_t, np.inf)


def _dot_rays(vectors: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(K, R) dot products of camera-frame vectors (K, 3) with the rays (x, y, 1) of their pair."""
    v = vectors.astype(np.float32)
    return v[:, 0:1] * x + v[:, 1:2] * y + v[:, 2:3]


def _slab(origin, direction, half):
    """Parameters where rays cross the planes -half and +half of one axis, entry first. A ray parallel
    to the planes gets (-inf, inf) between them and an empty or NaN interval outside: no hit."""
    t1, t2 = (-half - origin) / direction, (half - origin) / direction
    return np.minimum(t1, t2), np.maximum(t1, t2)


@np.errstate(divide="ignore", invalid="ignore")  # parallel rays and misses give inf/NaN: "no hit"
def _intersect(pieces: _Pieces, index, origin_rel, camera_from_world, x, y, length_sq, far) -> np.ndarray:
    """Entry depth (K, R) into piece `index` (K,) of the rays (x, y, 1) of K (camera, tile, piece) pairs.
    origin_rel: camera origin minus piece centre in the camera frame (K, 3). Per-pair terms are formed
    in float64, per-ray ones in float32 (depth resolution stays below 0.01 mm within 20 m)."""
    f32 = np.float32
    if pieces.kind == "box":
        axes_cam = np.einsum("kij,kjl->kil", camera_from_world, pieces.rotation[index])  # local axes as columns
        origin = np.einsum("kil,ki->kl", axes_cam, origin_rel).astype(f32)
        half = pieces.extent[index].astype(f32)
        enter = exit_ = None
        for axis in range(3):
            lo, hi = _slab(origin[:, axis : axis + 1], _dot_rays(axes_cam[:, :, axis], x, y), half[:, axis : axis + 1])
            enter = lo if enter is None else np.maximum(enter, lo)
            exit_ = hi if exit_ is None else np.minimum(exit_, hi)
        return _entry(enter, exit_, far)

    od = _dot_rays(origin_rel, x, y)
    oo = np.einsum("kj,kj->k", origin_rel, origin_rel)
    radius_sq = pieces.extent[index, 0] ** 2
    if pieces.kind == "sphere":
        disc = od**2 - length_sq * (oo - radius_sq).astype(f32)[:, None]
        t0 = (-od - np.sqrt(disc)) / length_sq
        return _entry(t0, t0, far)

    axis_cam = np.einsum("kij,kj->ki", camera_from_world, pieces.axis[index])
    da = _dot_rays(axis_cam, x, y)
    oa64 = np.einsum("kj,kj->k", origin_rel, axis_cam)
    oa = oa64.astype(f32)[:, None]
    # |o x a|^2 - r^2 in float64: the difference of two large numbers when far along the axis
    c = (oo - oa64**2 - radius_sq).astype(f32)[:, None]
    a = length_sq - da**2
    b = od - oa * da
    root = np.sqrt(b**2 - a * c)
    side_lo, side_hi = (-b - root) / a, (-b + root) / a
    cap_lo, cap_hi = _slab(oa, da, pieces.extent[index, 1].astype(f32)[:, None])
    return _entry(np.maximum(side_lo, cap_lo), np.minimum(side_hi, cap_hi), far)


def _normals(pieces: _Pieces, index: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World-frame outward normals at surface points of pieces `index`."""
    rel = points - pieces.center[index]
    if pieces.kind == "sphere":
        n = rel
    elif pieces.kind == "box":
        rotation = pieces.rotation[index]
        local = np.einsum("nji,nj->ni", rotation, rel)
        face = np.argmax(np.abs(local) / pieces.extent[index], axis=1)
        rows = np.arange(len(index))
        n = rotation[rows, :, face] * np.sign(local[rows, face])[:, None]
    else:
        axis = pieces.axis[index]
        along = np.einsum("ni,ni->n", rel, axis)
        radial = rel - along[:, None] * axis
        radius, half = pieces.extent[index, 0], pieces.extent[index, 1]
        on_cap = np.abs(along) / half > np.linalg.norm(radial, axis=1) / radius
        n = np.where(on_cap[:, None], np.sign(along)[:, None] * axis, radial)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def shade(color: np.ndarray, normal: np.ndarray, position: np.ndarray, checker: np.ndarray) -> np.ndarray:
    """RGB 0..1 of surface points: the formula of the GL fragment shader."""
    cell = np.floor((position - normal * 1e-3) / SHADING.checker_size_m)
    dark = np.mod(cell.sum(axis=1), 2.0) * checker
    light = SHADING.ambient + SHADING.diffuse * (0.5 + 0.5 * (normal @ SHADING.light_direction))
    return color * (1.0 + (SHADING.checker_dark - 1.0) * dark)[:, None] * light[:, None]


class NumpyRenderer(Renderer):
    backend = "numpy"

    def __init__(self, height: int, width: int, near: float, far: float) -> None:
        super().__init__(height, width, near, far)
        self._tiles_for_hfov: dict[float, _Tiles] = {}

    def _tiles(self, hfov_deg: float) -> _Tiles:
        if hfov_deg not in self._tiles_for_hfov:
            focal = focal_length_px(self.width, hfov_deg)
            self._tiles_for_hfov[hfov_deg] = _make_tiles(self.height, self.width, focal)
        return self._tiles_for_hfov[hfov_deg]

    def _render_views(self, primitives, tubes, world_from_camera, hfov_deg) -> np.ndarray:
        tiles = self._tiles(hfov_deg)
        views, pixels_per_view = len(world_from_camera), self.height * self.width
        camera_from_world = world_from_camera[:, :3, :3].transpose(0, 2, 1)
        origins = world_from_camera[:, :3, 3]
        depth = np.full(views * pixels_per_view, np.inf, np.float32)
        winner_kind = np.full(views * pixels_per_view, -1)
        winner_piece = np.zeros(views * pixels_per_view, np.int64)
        pieces = _pieces(primitives, tubes)
        per_chunk = max(1, CANDIDATES_PER_CHUNK // tiles.pixels.shape[1])
        for kind_index, kind_pieces in enumerate(pieces):
            rel_cam = np.einsum("vij,vpj->vpi", camera_from_world, origins[:, None] - kind_pieces.center[None])
            view, tile, piece = np.nonzero(_cull(tiles, -rel_cam, kind_pieces.bounding_radius))
            for pairs in _rounds(view * len(tiles.pixels) + tile, per_chunk):
                v, t, p = view[pairs], tile[pairs], piece[pairs]
                rays_xy = tiles.x[t], tiles.y[t], tiles.length_sq[t]
                entry = _intersect(kind_pieces, p, rel_cam[v, p], camera_from_world[v], *rays_xy, self.far)
                rays = v[:, None] * pixels_per_view + tiles.pixels[t]
                nearer = entry < depth[rays]
                rays = rays[nearer]
                depth[rays] = entry[nearer]
                winner_kind[rays] = kind_index
                winner_piece[rays] = np.broadcast_to(p[:, None], nearer.shape)[nearer]

        image = np.tile(np.asarray(SHADING.sky_rgb, float), (views * pixels_per_view, 1))
        for kind_index, kind_pieces in enumerate(pieces):
            rays = np.flatnonzero(winner_kind == kind_index)
            piece = winner_piece[rays]
            view = rays // pixels_per_view
            direction = np.einsum("nji,nj->ni", camera_from_world[view], tiles.all_rays[rays % pixels_per_view])
            points = origins[view] + depth[rays, None] * direction
            normals = _normals(kind_pieces, piece, points)
            image[rays] = shade(kind_pieces.color[piece], normals, points, kind_pieces.checker[piece])
        rgb = np.rint(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
        return rgb.reshape(views, self.height, self.width, 3)


def _rounds(group: np.ndarray, per_chunk: int):
    """Index arrays over the (camera, tile, piece) pairs, at most `per_chunk` long, in which no
    (camera, tile) group appears twice: each round updates a pixel's depth at most once, so plain
    indexed writes need no scatter-min. `group` must be sorted (np.nonzero's order)."""
    if len(group) == 0:
        return
    starts = np.flatnonzero(np.diff(group, prepend=group[0] - 1))
    rank = np.arange(len(group)) - np.repeat(starts, np.diff(np.append(starts, len(group))))
    order = np.argsort(rank, kind="stable")
    round_ends = np.searchsorted(rank[order], np.arange(1, rank.max() + 2))
    begin = 0
    for end in round_ends:
        for chunk in range(begin, end, per_chunk):
            yield order[chunk : min(chunk + per_chunk, end)]
        begin = end
