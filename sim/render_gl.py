"""OpenGL backend of `panovine.sim.render`: all views in one instanced draw call, one readback.

Scene geometry is flattened on the CPU into one world-space triangle list per frame (positions, normals,
colours, checker flag). Each draw instance is one camera: the vertex shader projects with that camera's
matrix, then squeezes the result into the camera's tile of an atlas framebuffer; four user clip planes
(gl_ClipDistance) cut every triangle at the tile's border, so no view leaks into its neighbour. Two more
clip at `far` and at MIN_DEPTH_M; the `near` plane only scales the depth buffer: with depth clamping on,
a surface nearer than `near` is drawn at the nearest depth instead of being clipped away (see
`panovine.sim.render`).

The projection keeps OpenCV's +y-down image axis as GL's +y: row 0 of the framebuffer (GL's bottom row)
is then image row 0 and the readback needs no flip. That mirror reverses the on-screen winding, so the
outward (counter-clockwise) faces are culled as clockwise "front" faces.
"""

from __future__ import annotations

import numpy as np

from panovine.sim.render import MIN_DEPTH_M, SHADING, Primitive, Renderer, TubeSegments, focal_length_px

# Tessellation: as coarse as still reads round at 320x240 (smooth normals hide the facets).
CYLINDER_SIDES = 20
SPHERE_RINGS, SPHERE_SIDES = 10, 20
TUBE_SIDES = 12
TUBE_END_RINGS = 4  # latitude rings of the hemispherical ends, pole to rim
_GL_CLIP_DISTANCE0 = 0x3000
_GL_DEPTH_CLAMP = 0x864F

_VERTEX_SHADER = """
#version 330
in vec3 in_position;
in vec3 in_normal;
in vec3 in_color;
in float in_checker;
in mat4 in_clip_from_world;  // per instance (camera)
in vec2 in_tile_center;      // per instance, atlas NDC
uniform vec2 tile_scale;
uniform float far;
out vec3 v_position;
out vec3 v_normal;
out vec3 v_color;
out float v_checker;
out float gl_ClipDistance[6];
void main() {
    vec4 clip = in_clip_from_world * vec4(in_position, 1.0);  // clip.w is the depth along the optical axis
    gl_ClipDistance[0] = clip.w + clip.x;
    gl_ClipDistance[1] = clip.w - clip.x;
    gl_ClipDistance[2] = clip.w + clip.y;
    gl_ClipDistance[3] = clip.w - clip.y;
    gl_ClipDistance[4] = far - clip.w;
    gl_ClipDistance[5] = clip.w - MIN_DEPTH;
    gl_Position = vec4(clip.xy * tile_scale + in_tile_center * clip.w, clip.zw);
    v_position = in_position;
    v_normal = in_normal;
    v_color = in_color;
    v_checker = in_checker;
}
"""

_FRAGMENT_SHADER = """
#version 330
in vec3 v_position;
in vec3 v_normal;
in vec3 v_color;
in float v_checker;
uniform vec3 light_towards;
out vec4 out_color;
void main() {
    vec3 n = normalize(v_normal);
    // Sample the checker just inside the surface so a face lying on a cell boundary is not noise.
    vec3 cell = floor((v_position - n * 1e-3) / CHECKER_SIZE);
    float dark = mod(cell.x + cell.y + cell.z, 2.0) * v_checker;
    float light = AMBIENT + DIFFUSE * (0.5 + 0.5 * dot(n, light_towards));
    out_color = vec4(v_color * mix(1.0, CHECKER_DARK, dark) * light, 1.0);
}
"""


def _with_shading_constants(source: str) -> str:
    """The shader with the shared shading constants defined after its #version line."""
    version, body = source.strip().split("\n", 1)
    constants = {
        "MIN_DEPTH": MIN_DEPTH_M,
        "CHECKER_SIZE": SHADING.checker_size_m,
        "CHECKER_DARK": SHADING.checker_dark,
        "AMBIENT": SHADING.ambient,
        "DIFFUSE": SHADING.diffuse,
    }
    defines = "".join(f"#define {name} {value:.6f}\n" for name, value in constants.items())
    return f"{version}\n{defines}{body}"


# --- unit meshes: (positions (V,3), normals (V,3), triangles (T,3)), outward faces counter-clockwise ---


def unit_box() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cube [-1, 1]^3 with one flat-shaded quad per face."""
    positions, normals, triangles = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(n, u)  # u x v = n: corners below run counter-clockwise seen from outside
            base = len(positions)
            positions += [n - u - v, n + u - v, n + u + v, n - u + v]
            normals += [n] * 4
            triangles += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(positions), np.array(normals), np.array(triangles)


def _ring_quads(first_a: int, first_b: int, sides: int) -> np.ndarray:
    """Triangles joining ring a to ring b (b one step along +axis), both `sides` vertices around +axis."""
    k = np.arange(sides)
    a0, a1, b0, b1 = first_a + k, first_a + (k + 1) % sides, first_b + k, first_b + (k + 1) % sides
    return np.concatenate([np.stack([a0, a1, b1], 1), np.stack([a0, b1, b0], 1)])


def unit_cylinder(sides: int = CYLINDER_SIDES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radius 1, z from -1 to 1, smooth sides and flat caps."""
    angle = 2 * np.pi * np.arange(sides) / sides
    rim = np.stack([np.cos(angle), np.sin(angle), np.zeros(sides)], 1)
    up = np.array([0.0, 0.0, 1.0])
    side_positions = np.concatenate([rim - up, rim + up])
    side_normals = np.concatenate([rim, rim])
    triangles = [_ring_quads(0, sides, sides)]
    positions, normals = [side_positions], [side_normals]
    k = np.arange(sides)
    for sign in (-1.0, 1.0):
        base = sum(len(p) for p in positions)
        positions.append(np.vstack([sign * up, rim + sign * up]))
        normals.append(np.tile(sign * up, (sides + 1, 1)))
        fan = np.stack([np.full(sides, base), base + 1 + k, base + 1 + (k + 1) % sides], 1)
        triangles.append(fan if sign > 0 else fan[:, [0, 2, 1]])
    return np.concatenate(positions), np.concatenate(normals), np.concatenate(triangles)


def unit_sphere(rings: int = SPHERE_RINGS, sides: int = SPHERE_SIDES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radius 1, latitude rings from the north pole (+z) down; normals are the positions."""
    polar = np.pi * np.arange(rings + 1) / rings
    azimuth = 2 * np.pi * np.arange(sides) / sides
    positions = np.stack(
        [
            np.outer(np.sin(polar), np.cos(azimuth)),
            np.outer(np.sin(polar), np.sin(azimuth)),
            np.outer(np.cos(polar), np.ones(sides)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    # Walking south is walking along -z, so join each ring to the one above it (b above a).
    triangles = np.concatenate([_ring_quads((j + 1) * sides, j * sides, sides) for j in range(rings)])
    return positions, positions.copy(), triangles


_UNIT_MESHES = {"box": unit_box(), "cylinder": unit_cylinder(), "sphere": unit_sphere()}


class _Mesh:
    """Accumulates world-space pieces, then packs them into one interleaved vertex array."""

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.vertex_count = 0

    def add(self, positions, normals, colors, checker, triangles) -> None:
        """positions/normals (V,3); colors (V,3); checker (V,); triangles (T,3) indexing this part."""
        self.parts.append((positions, normals, colors, checker, triangles + self.vertex_count))
        self.vertex_count += len(positions)

    def add_instances(self, unit, world_from_object: np.ndarray, scale: np.ndarray, colors, checker) -> None:
        """The unit mesh scaled by `scale` (M,3), placed by `world_from_object` (M,4,4)."""
        unit_positions, unit_normals, triangles = unit
        rotation, translation = world_from_object[:, :3, :3], world_from_object[:, :3, 3]
        positions = np.einsum("mij,mvj->mvi", rotation, unit_positions[None] * scale[:, None]) + translation[:, None]
        # Normals transform with the inverse transpose: for rotation @ diag(scale) that is rotation @ diag(1/scale).
        normals = np.einsum("mij,mvj->mvi", rotation, unit_normals[None] / scale[:, None])
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        count, per = len(world_from_object), len(unit_positions)
        offsets = (np.arange(count) * per)[:, None, None]
        self.add(
            positions.reshape(-1, 3),
            normals.reshape(-1, 3),
            np.repeat(colors, per, axis=0),
            np.repeat(checker, per),
            (triangles[None] + offsets).reshape(-1, 3),
        )

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        vertices = np.empty((self.vertex_count, 10), np.float32)
        start = 0
        for positions, normals, colors, checker, _ in self.parts:
            rows = vertices[start : start + len(positions)]
            rows[:, 0:3], rows[:, 3:6], rows[:, 6:9], rows[:, 9] = positions, normals, colors, checker
            start += len(positions)
        indices = np.concatenate([t for *_, t in self.parts]).astype(np.uint32)
        return vertices, indices


def _add_primitives(mesh: _Mesh, primitives: list[Primitive]) -> None:
    for kind, unit in _UNIT_MESHES.items():
        group = [p for p in primitives if p.kind == kind]
        if not group:
            continue
        mesh.add_instances(
            unit,
            np.array([p.pose for p in group]),
            np.array([p.size for p in group]),
            np.array([p.color for p in group]),
            np.array([float(p.texture == "checker") for p in group]),
        )


def _perpendicular_frames(tangents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit u, v with (u, v, tangent) right-handed, from the world axis least aligned with each tangent."""
    helper = np.eye(3)[np.argmin(np.abs(tangents), axis=1)]
    u = np.cross(tangents, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(tangents, u)


def _add_tube(mesh: _Mesh, tube: TubeSegments) -> None:
    """Rings at every node in the plane bisecting the bend there (mitred), stretched across the bend so
    the wall stays `radius` from both segments' axes; one quad strip per segment in its own colour."""
    points, segment_dirs = tube.points, tube.directions
    sides = TUBE_SIDES
    node_dirs = np.vstack([segment_dirs[:1], segment_dirs[:-1] + segment_dirs[1:], segment_dirs[-1:]])
    folded = np.linalg.norm(node_dirs, axis=1) < 1e-6  # a full reversal: no bisector, use the segment
    node_dirs[folded] = np.vstack([segment_dirs, segment_dirs[-1:]])[folded]
    node_dirs /= np.linalg.norm(node_dirs, axis=1, keepdims=True)
    u, v = _perpendicular_frames(node_dirs)
    # Independent frames twist arbitrarily from node to node; carry each frame to the next node and
    # accumulate the angle it lands at, so ring vertex k runs straight along the body.
    carried = u[:-1] - np.einsum("ij,ij->i", u[:-1], node_dirs[1:])[:, None] * node_dirs[1:]
    step = np.arctan2(np.einsum("ij,ij->i", carried, v[1:]), np.einsum("ij,ij->i", carried, u[1:]))
    twist = np.concatenate([[0.0], np.cumsum(step)])
    angle = twist[:, None] + 2 * np.pi * np.arange(sides)[None] / sides
    radial = np.cos(angle)[..., None] * u[:, None] + np.sin(angle)[..., None] * v[:, None]  # (N, sides, 3)

    bend = np.zeros_like(points)
    bend[1:-1] = segment_dirs[1:] - segment_dirs[:-1]
    bend_norm = np.linalg.norm(bend, axis=1, keepdims=True)
    bend_dir = np.divide(bend, bend_norm, out=np.zeros_like(bend), where=bend_norm > 1e-9)
    half_cos = np.ones(len(points))
    half_cos[1:-1] = np.einsum("ij,ij->i", node_dirs[1:-1], segment_dirs[1:])
    stretch = 1.0 / np.maximum(half_cos, 0.3) - 1.0  # capped: a fold would otherwise spike to infinity
    radial = radial + (stretch[:, None] * np.einsum("nsk,nk->ns", radial, bend_dir))[..., None] * bend_dir[:, None]
    rings = points[:, None] + tube.radius * radial

    # Per segment: its start ring then its end ring, with normals perpendicular to that segment's axis.
    count = len(segment_dirs)
    ring_pairs = np.stack([rings[:-1], rings[1:]], axis=1)  # (S, 2, sides, 3)
    radial_pairs = np.stack([radial[:-1], radial[1:]], axis=1)
    along = np.einsum("sevk,sk->sev", radial_pairs, segment_dirs)
    normals = radial_pairs - along[..., None] * segment_dirs[:, None, None]
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    per = 2 * sides
    strip = _ring_quads(0, sides, sides)
    triangles = (strip[None] + (np.arange(count) * per)[:, None, None]).reshape(-1, 3)
    mesh.add(
        ring_pairs.reshape(-1, 3),
        normals.reshape(-1, 3),
        np.repeat(tube.colors, per, axis=0),
        np.zeros(count * per),
        triangles,
    )
    # Round ends, as on the capsules the ray caster uses, built on the end rings so no crack opens.
    _add_end_cap(mesh, points[-1], segment_dirs[-1], radial[-1], tube.radius, tube.colors[-1], flip=False)
    _add_end_cap(mesh, points[0], -segment_dirs[0], radial[0], tube.radius, tube.colors[0], flip=True)


def _add_end_cap(mesh: _Mesh, center, outward, rim_radial, radius: float, color, flip: bool) -> None:
    """A hemisphere over an end ring. Ring vertices run counter-clockwise about the body's direction, so
    the base end (outward = -direction) needs its winding flipped."""
    sides = len(rim_radial)
    polar = 0.5 * np.pi * np.arange(TUBE_END_RINGS + 1) / TUBE_END_RINGS  # 0 at the pole, pi/2 at the rim
    directions = np.cos(polar)[:, None, None] * outward + np.sin(polar)[:, None, None] * rim_radial[None]
    directions = directions.reshape(-1, 3)
    triangles = np.concatenate([_ring_quads((j + 1) * sides, j * sides, sides) for j in range(TUBE_END_RINGS)])
    if flip:
        triangles = triangles[:, [0, 2, 1]]
    count = len(directions)
    mesh.add(center + radius * directions, directions, np.tile(color, (count, 1)), np.zeros(count), triangles)


def scene_mesh(primitives: list[Primitive], tubes: list[TubeSegments]) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 10) float32 [position, normal, colour, checker], triangle indices (T*3,) uint32)."""
    mesh = _Mesh()
    _add_primitives(mesh, primitives)
    for tube in tubes:
        _add_tube(mesh, tube)
    if not mesh.parts:
        return np.zeros((0, 10), np.float32), np.zeros(0, np.uint32)
    vertices, triangles = mesh.arrays()
    return vertices, triangles.reshape(-1)


def clip_from_camera(height: int, width: int, hfov_deg: float, near: float, far: float) -> np.ndarray:
    """Perspective for the OpenCV camera frame, keeping +y as image-down (see the module docstring)."""
    focal = focal_length_px(width, hfov_deg)
    depth_scale = (far + near) / (far - near)
    depth_offset = -2.0 * far * near / (far - near)
    return np.array(
        [
            [2 * focal / width, 0, 0, 0],
            [0, 2 * focal / height, 0, 0],
            [0, 0, depth_scale, depth_offset],
            [0, 0, 1, 0],
        ]
    )


class _GrowingBuffer:
    """A GL buffer reused across frames; reallocated only when the data outgrows it."""

    def __init__(self, ctx) -> None:
        self.ctx, self.buffer = ctx, None

    def write(self, data: bytes) -> bool:
        """Uploads data; True when the buffer object was replaced (vertex arrays must be rebuilt)."""
        if self.buffer is not None and self.buffer.size >= len(data):
            self.buffer.write(data)
            return False
        if self.buffer is not None:
            self.buffer.release()
        self.buffer = self.ctx.buffer(data, dynamic=True)
        return True


class GLRenderer(Renderer):
    backend = "gl"

    def __init__(self, height: int, width: int, near: float, far: float) -> None:
        super().__init__(height, width, near, far)
        import moderngl

        self._moderngl = moderngl
        self.ctx = moderngl.create_standalone_context(backend="egl", require=330)
        try:
            self.program = self.ctx.program(
                vertex_shader=_with_shading_constants(_VERTEX_SHADER),
                fragment_shader=_with_shading_constants(_FRAGMENT_SHADER),
            )
            self.program["light_towards"].value = tuple(SHADING.light_direction)
            self.program["far"].value = self.far
            self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
            self.ctx.front_face = "cw"
            for plane in range(6):
                self.ctx.enable_direct(_GL_CLIP_DISTANCE0 + plane)
            self.ctx.enable_direct(_GL_DEPTH_CLAMP)
            self._vertices, self._indices, self._instances = (_GrowingBuffer(self.ctx) for _ in range(3))
            self._vao = None
            self._framebuffer = None
            self._tile_capacity = 0
            self._columns = self._rows = 0
        except Exception:
            self.ctx.release()
            raise

    def _ensure_atlas(self, tiles: int) -> None:
        if tiles <= self._tile_capacity:
            return
        if self._framebuffer is not None:
            for attachment in (*self._framebuffer.color_attachments, self._framebuffer.depth_attachment):
                attachment.release()
            self._framebuffer.release()
        self._columns = int(np.ceil(np.sqrt(tiles)))
        self._rows = -(-tiles // self._columns)
        size = (self._columns * self.width, self._rows * self.height)
        self._framebuffer = self.ctx.framebuffer(
            color_attachments=[self.ctx.renderbuffer(size, components=4)],
            depth_attachment=self.ctx.depth_renderbuffer(size),
        )
        self._tile_capacity = tiles
        self.program["tile_scale"].value = (1.0 / self._columns, 1.0 / self._rows)

    def _render_views(self, primitives, tubes, world_from_camera, hfov_deg) -> np.ndarray:
        vertices, indices = scene_mesh(primitives, tubes)
        projection = clip_from_camera(self.height, self.width, hfov_deg, self.near, self.far)
        clip_from_world = projection[None] @ np.linalg.inv(world_from_camera)
        # Every GL call acts on the thread's current context; another renderer in this process may have
        # made its own current since the last frame.
        with self.ctx:
            return self._draw(vertices, indices, clip_from_world)

    def _draw(self, vertices: np.ndarray, indices: np.ndarray, clip_from_world: np.ndarray) -> np.ndarray:
        views = len(clip_from_world)
        self._ensure_atlas(views)
        tile = np.arange(views)
        tile_centers = np.column_stack(
            [-1 + (2 * (tile % self._columns) + 1) / self._columns, -1 + (2 * (tile // self._columns) + 1) / self._rows]
        )
        # GLSL reads a mat4 attribute column by column: send each matrix transposed.
        instances = np.column_stack([clip_from_world.transpose(0, 2, 1).reshape(views, 16), tile_centers])

        fbo = self._framebuffer
        fbo.use()
        fbo.clear(*SHADING.sky_rgb, 1.0, depth=1.0)
        if len(indices):
            replaced = [
                self._vertices.write(vertices.tobytes()),
                self._indices.write(indices.tobytes()),
                self._instances.write(instances.astype(np.float32).tobytes()),
            ]
            if any(replaced) or self._vao is None:
                if self._vao is not None:
                    self._vao.release()
                self._vao = self.ctx.vertex_array(
                    self.program,
                    [
                        (self._vertices.buffer, "3f 3f 3f 1f", "in_position", "in_normal", "in_color", "in_checker"),
                        (self._instances.buffer, "16f 2f/i", "in_clip_from_world", "in_tile_center"),
                    ],
                    index_buffer=self._indices.buffer,
                    index_element_size=4,
                )
            self._vao.render(self._moderngl.TRIANGLES, vertices=len(indices), instances=views)
        atlas = np.frombuffer(fbo.read(components=3, alignment=1), np.uint8)
        atlas = atlas.reshape(self._rows, self.height, self._columns, self.width, 3)
        return atlas.transpose(0, 2, 1, 3, 4).reshape(-1, self.height, self.width, 3)[:views].copy()

    def close(self) -> None:
        if self.ctx is None:
            return
        self.ctx.release()  # destroys the context and with it every GL object it owns
        self.ctx = None
