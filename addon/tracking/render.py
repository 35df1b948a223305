"""Silhouette and depth renders of the skinned body through calibrated cameras (thesis §3.6, App. B.1).

The likelihood of the particle filter compares, in every view, the silhouette (and depth) of the
body model in each particle's pose with the observation (eq. 3.32 ff.).  A *renderer* turns a
batch of P poses into those images::

    result = renderer.render(poses, bone_lengths, mesh, skeleton, rig, depth=True, boxes=None)
    result.silhouettes   # P×C×H×W bool
    result.depth         # P×C×H×W float32, camera-frame z in metres, np.inf where the body is absent

Conventions shared by every backend:

- Pixels follow :mod:`addon.body.cameras` (OpenCV: the centre of pixel (u, v) is at (u, v)); a pixel
  is covered when its centre lies inside a projected triangle (OpenGL's rule, which Blender's
  Workbench follows).
- Lens distortion is applied at the vertices (edges stay straight between projected vertices).
- Depth is the camera-frame z (distance along the optical axis), as Blender's Z pass.
- Views of different sizes, or per-camera ``boxes`` ``(x0, y0, x1, y1)`` (end exclusive) that crop
  the output for the partitioned likelihood, share one array: view ``c`` fills
  ``[:, c, :h_c, :w_c]`` where ``result.sizes[c] = (h_c, w_c)``; the padding is background.

The likelihoods (:mod:`addon.tracking.likelihood`) see renderers through two contracts, declared
as protocols: :class:`Renderer` (silhouettes and their XOR counts against observed crops, e.g.
:class:`CapsuleRenderer`, :class:`MeshRenderer`) and :class:`DepthRenderer` (depth and the joints
of the same forward kinematics, :class:`MeshDepthRenderer`); both draw through a
:class:`RenderBackend`.

Backends: :class:`FastRenderer` here (OpenGL on Mesa's llvmpipe through moderngl: all particles of a
view drawn as the tiles of one mosaic in a single draw call, App. B.1) and the Blender Workbench
backend in :mod:`addon.blender.render_backend`.

Why moderngl (measured on the default body, 6720 triangles, 160×120, 2 shared cores): one
``cv2.fillPoly`` call per image with every projected triangle gave 33 silhouettes/s and no depth;
the Blender backend about 45 renders/s (14 ms CPU each); the moderngl mosaic 250–450 renders/s with
depth (1.3 ms CPU each) and the same coverage rule as Workbench (IoU 1.000 median).  Back faces are
culled for closed, outward-wound meshes (a third less CPU, same images).
"""

import mmap
import multiprocessing
import os
import tempfile
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from ..body.errors import InputError
from ..body.skinning import lateral_axes, rest_fit, skin
from .shape import cross_factors, validate_widths

NEAR, FAR = 0.05, 100.0  # clip range (metres), Blender's camera defaults used by the Blender backend
GL_CLIP_DISTANCE0 = 0x3000
COVERED = 255  # a covered pixel in a silhouette mosaic (the byte target saturates camera z > 0)
MAX_MOSAIC = 4096  # largest mosaic side in pixels (one float colour + depth buffer: 128 MiB)
HELD_FRAMEBUFFERS = 6  # mosaic framebuffers kept for reuse per renderer
# fewer poses than this are counted in-process: one pose (a local-optimisation step) costs ≈ 4 ms
# here and 5–9 ms through a worker's round trip
SMALL_BATCH = 16


@dataclass
class RenderResult:
    """Silhouettes (P×C×H×W bool), depth (P×C×H×W float32 metres, inf = background, or None),
    the per-view valid size ``sizes`` (C×2: h, w) and the pixel boxes rendered (C×4: x0, y0, x1, y1)."""

    silhouettes: np.ndarray
    depth: np.ndarray | None
    sizes: np.ndarray
    boxes: np.ndarray


def view_boxes(rig, boxes=None):
    """Integer pixel boxes (C×4) per camera: the whole image, or ``boxes`` clipped to it."""
    full = np.array([[0, 0, cam.width, cam.height] for cam in rig], dtype=np.int64)
    if boxes is None:
        return full
    boxes = np.asarray(boxes, dtype=float)
    if boxes.shape != (len(full), 4) or not np.all(np.isfinite(boxes)):
        raise InputError(f"boxes must be C×4 = {(len(full), 4)} pixel boxes (x0, y0, x1, y1)", source="render",
                         where="boxes")
    lo = np.floor(boxes[:, :2]).astype(np.int64)
    hi = np.ceil(boxes[:, 2:]).astype(np.int64)
    lo = np.clip(lo, 0, full[:, 2:])
    hi = np.clip(hi, lo, full[:, 2:])
    return np.concatenate([lo, hi], axis=1)


def empty_result(n_poses, boxes, depth):
    """Background images for P poses over the given boxes (to be filled by a backend)."""
    sizes = np.stack([boxes[:, 3] - boxes[:, 1], boxes[:, 2] - boxes[:, 0]], axis=1)
    H, W = max(int(sizes[:, 0].max()), 1), max(int(sizes[:, 1].max()), 1)
    shape = (n_poses, len(boxes), H, W)
    return RenderResult(np.zeros(shape, dtype=bool), np.full(shape, np.inf, dtype=np.float32) if depth else None,
                        sizes, boxes)


def posed_vertices(poses, bone_lengths, mesh, skeleton, kinematics=None, widths=None):
    """World vertices (P×V×3 float32) of the mesh skinned to P poses at ``bone_lengths`` (FK eq.
    A.5, the mesh fitted to those lengths by :func:`rest_fit`, then LBS); ``kinematics``: the
    poses' forward kinematics at those lengths when the caller has it; ``widths`` (W or P×W, the
    factors of :data:`addon.tracking.shape.WIDTH_NAMES`; None: the mesh's own) widen its cross-sections."""
    fk = skeleton.forward_kinematics(poses, bone_lengths) if kinematics is None else kinematics
    cross = None if widths is None else cross_factors(skeleton.bone_names, validate_widths(widths))
    return skin(mesh, skeleton, fk.bone_transforms @ rest_fit(mesh, skeleton, bone_lengths, cross), dtype=np.float32)


def pinhole_vertices(camera, vertices):
    """Vertices moved along their camera rays so that the ideal pinhole of ``camera`` (no distortion)
    projects them onto their distorted pixels: how a renderer without lens distortion applies it."""
    if not np.any(camera.dist):
        return vertices
    pixels, z = camera.project_with_depth(vertices)
    normalized = (pixels - camera.K[[0, 1], [2, 2]]) / camera.K[[0, 1], [0, 1]]
    cam = np.concatenate([normalized * z[..., None], z[..., None]], axis=-1)
    return ((cam - camera.t) @ camera.R).astype(np.float32)


_VERTEX_SHADER = """
#version 330
in vec3 position;
uniform mat3 R;            // world -> camera, row-major in numpy, sent transposed
uniform vec3 t;
uniform vec4 K;            // fx, fy, cx, cy
uniform float dist[5];     // k1 k2 p1 p2 k3
uniform vec2 box_origin;   // first pixel of the rendered box
uniform float stride;      // box pixels per mosaic pixel along each axis (1: every pixel)
uniform ivec2 tile;        // tile size (w, h)
uniform int columns;       // tiles per mosaic row
uniform int vertices_per_pose;
uniform int first_pose;    // the pose of the mosaic's first tile
uniform vec2 mosaic;       // mosaic size in pixels
uniform vec2 clip_range;   // near, far
out float camera_z;
out float gl_ClipDistance[4];

void main() {
    vec3 c = R * position + t;
    camera_z = c.z;
    vec2 n = c.xy / c.z;
    float r2 = dot(n, n);
    float radial = 1.0 + r2 * (dist[0] + r2 * (dist[1] + r2 * dist[4]));
    vec2 d = vec2(n.x * radial + 2.0 * dist[2] * n.x * n.y + dist[3] * (r2 + 2.0 * n.x * n.x),
                  n.y * radial + dist[2] * (r2 + 2.0 * n.y * n.y) + 2.0 * dist[3] * n.x * n.y);
    vec2 pixel = (d * K.xy + K.zw - box_origin) / stride; // OpenCV pixel inside the box, on its sublattice
    int index = gl_VertexID / vertices_per_pose - first_pose;
    vec2 corner = vec2(index % columns, index / columns) * vec2(tile);
    vec2 window = corner + pixel + 0.5;                   // pixel centres at half-integers
    vec2 ndc = 2.0 * window / mosaic - 1.0;
    float near = clip_range.x, far = clip_range.y;
    float z_clip = c.z * (far + near) / (far - near) - 2.0 * far * near / (far - near);
    gl_Position = vec4(ndc * c.z, z_clip, c.z);
    // clip every triangle to its own tile
    vec2 lo = 2.0 * corner / mosaic - 1.0, hi = 2.0 * (corner + vec2(tile)) / mosaic - 1.0;
    gl_ClipDistance[0] = gl_Position.x - lo.x * gl_Position.w;
    gl_ClipDistance[1] = hi.x * gl_Position.w - gl_Position.x;
    gl_ClipDistance[2] = gl_Position.y - lo.y * gl_Position.w;
    gl_ClipDistance[3] = hi.y * gl_Position.w - gl_Position.y;
}
"""

_FRAGMENT_SHADER = """
#version 330
in float camera_z;
out float depth;
void main() { depth = camera_z; }
"""

_SILHOUETTE_SHADER = """
#version 330
out float covered;
void main() { covered = 1.0; }
"""


class FastRenderer:
    """OpenGL rasteriser on a headless EGL context (moderngl; Mesa llvmpipe on a CPU).

    Per view, the P posed meshes are drawn in one call as tiles of a mosaic (App. B.1): a vertex
    shader projects them through the calibrated camera (distortion included), clip distances keep
    every triangle inside its own tile, the depth buffer keeps the nearest surface and a float colour
    buffer receives its camera-frame z.  Coverage is OpenGL's pixel-centre rule, as Blender's.
    :meth:`xor_counts` also counts on a sublattice of the boxes (``stride``; :attr:`strides`).
    """

    strides = True  # xor_counts takes a stride (the coarse layers of addon.tracking.filter)

    def __init__(self, max_mosaic=MAX_MOSAIC, workers=0):
        """``workers`` extra processes, each with its own OpenGL context, share the particles of
        :meth:`xor_counts` with this one (llvmpipe shades vertices on one thread per context)."""
        try:
            import moderngl
        except ImportError:
            raise InputError("the fast renderer needs the moderngl package (pip install moderngl)",
                             source="render") from None
        try:
            self._ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:  # noqa: BLE001 - glcontext raises plain Exceptions when EGL/libGL is missing
            raise InputError(f"no headless OpenGL 3.3 context through EGL ({exc}); install Mesa's EGL "
                             "(libegl1, libgl1-mesa-dri) or use the Blender backend", source="render") from None
        self._moderngl = moderngl
        self._texture_limit = int(self._ctx.info["GL_MAX_TEXTURE_SIZE"])
        self._max_mosaic = min(int(max_mosaic), self._texture_limit)
        self._program = self._ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        # silhouettes only: a constant fragment (no interpolated camera z), COVERED in the byte target
        self._silhouette_program = self._ctx.program(vertex_shader=_VERTEX_SHADER,
                                                     fragment_shader=_SILHOUETTE_SHADER)
        self._framebuffers = {}
        self._outward_key, self._outward = None, False
        # GL buffers and host memory kept between calls instead of made for each: the vertices, the
        # indices of the most poses drawn so far (rebuilt only when more come), the vertex arrays
        # over them, the read-back and the XOR scratch
        self._vertices = self._ctx.buffer(reserve=4)
        self._indices, self._indices_key = self._ctx.buffer(reserve=4), None
        self._arrays = {}
        self._pixels = np.empty(0, np.uint8)
        self._scratch = np.empty(0, np.uint8)
        # two rasteriser threads per worker at least: its own thread shades the next mosaic's
        # vertices while they fill the last (with one, a worker finishing its share left a core idle)
        threads = max(2, (os.cpu_count() or 2) // (int(workers) + 1))
        self._workers = [_Worker(max_mosaic, threads) for _ in range(int(workers))]
        self._exchange = _VertexExchange() if self._workers else None

    def release(self):
        """Free the OpenGL context and stop the workers (the renderer is unusable afterwards)."""
        for worker in self._workers:
            worker.stop()
        self._workers = []
        if self._exchange is not None:
            self._exchange.close()
            self._exchange = None
        with self._ctx:
            for colour, depth, fbo in self._framebuffers.values():
                fbo.release()
                colour.release()
                if depth is not None:
                    depth.release()
            self._framebuffers.clear()
            for vao in self._arrays.values():
                vao.release()
            self._arrays.clear()
            self._vertices.release()
            self._indices.release()
            self._program.release()
            self._silhouette_program.release()
        self._ctx.release()

    def _framebuffer(self, size, dtype, with_depth, slot):
        """A mosaic framebuffer of at least ``size``: float camera z ("f4") with a depth buffer,
        or, for silhouettes only, one byte ("u1") and no depth buffer (coverage is the same
        whatever is nearest); two slots, so that one mosaic is drawn while the other is read.

        Sizes are rounded up to llvmpipe's 64-pixel tiles (the mosaic fills the corner, through
        the viewport) and the last :data:`HELD_FRAMEBUFFERS` are kept: box sizes change every layer.
        """
        size = tuple(min(-(-int(n) // 64) * 64, self._texture_limit) for n in size)
        key = (size, dtype, with_depth, slot)
        held = self._framebuffers.pop(key, None)
        if held is None:
            colour = self._ctx.texture(size, 1, dtype=dtype)
            depth = self._ctx.depth_texture(size) if with_depth else None
            held = (colour, depth, self._ctx.framebuffer([colour], depth))
        self._framebuffers[key] = held  # most recently used last
        while len(self._framebuffers) > HELD_FRAMEBUFFERS:
            for resource in self._framebuffers.pop(next(iter(self._framebuffers)))[::-1]:
                if resource is not None:
                    resource.release()
        return held

    def render(self, poses, bone_lengths, mesh, skeleton, rig, depth=False, boxes=None, widths=None):
        """Silhouettes (and depth) of P poses in every camera of ``rig``; see :class:`RenderResult`
        (``widths``: :func:`posed_vertices`)."""
        vertices = posed_vertices(poses, bone_lengths, mesh, skeleton, widths=widths)
        return self.render_vertices(vertices, mesh.triangles, rig, depth=depth, boxes=boxes)

    def render_vertices(self, vertices, triangles, rig, depth=False, boxes=None):
        """The same for posed world vertices (P×V×3) sharing the triangles (F×3).

        Back faces are culled when the triangles close consistently oriented, outward-facing
        surfaces (:func:`closed_outward`): the nearest surface is then always a front face.
        """
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        P = vertices.shape[0]
        triangles = np.asarray(triangles, dtype=np.int32)
        boxes = view_boxes(rig, boxes)
        result = empty_result(P, boxes, depth)
        if P == 0 or len(triangles) == 0:
            return result
        with self._ctx:  # current on this thread, whatever other GL context (Blender's) was
            for c, start, count, mosaic in self._mosaics(vertices, triangles, rig, boxes, depth, 1):
                _, h, _, w = mosaic.shape
                tiles = mosaic.transpose(0, 2, 1, 3).reshape(-1, h, w)[:count]
                covered = tiles > 0
                result.silhouettes[start:start + count, c, :h, :w] = covered
                if depth:
                    result.depth[start:start + count, c, :h, :w] = np.where(covered, tiles, np.inf)
        return result

    def xor_counts(self, poses, bone_lengths, mesh, skeleton, rig, boxes, observed, kinematics=None, widths=None,
                   stride=1):
        """Pixel counts |X ⊕ Z| (P×C) of the P poses' silhouettes against the observed silhouettes
        inside the boxes (``observed[c]``: view c's h_c×w_c crop, nonzero = foreground; eq. 3.27);
        ``kinematics``: the poses' forward kinematics when the caller has it; ``widths``: :func:`posed_vertices`;
        ``stride`` s > 1: s² × the count on every s-th pixel of every s-th row of the boxes
        (the box's pixels (x0 + s·i, y0 + s·j), drawn exactly as at s = 1: s² fewer pixels to fill).

        Each mosaic is compared with its view's crop as it is read back, without building the
        P×C×H×W silhouette array.  Views with an empty box count 0.  With workers, the views are
        shared out between the processes (:func:`view_shares`); every view is drawn exactly as
        without them, so the counts are the same.
        """
        poses = np.atleast_2d(poses)
        boxes = view_boxes(rig, boxes)
        if not (isinstance(stride, int | np.integer) and stride >= 1):
            raise InputError(f"stride must be an integer ≥ 1, got {stride!r}", source="render", where="stride")
        crops = []
        for c, (x0, y0, x1, y1) in enumerate(boxes):
            crop = np.asarray(observed[c])
            if crop.shape != (y1 - y0, x1 - x0):
                raise InputError(f"observed crop of view {c} is {crop.shape}, its box {(y1 - y0, x1 - x0)}",
                                 source="render", where="observed")
            crops.append(np.where(crop > 0, np.uint8(COVERED), np.uint8(0)))
        vertices = np.ascontiguousarray(posed_vertices(poses, bone_lengths, mesh, skeleton, kinematics, widths),
                                        dtype=np.float32)
        triangles = np.asarray(mesh.triangles, dtype=np.int32)
        if not self._workers or len(vertices) < SMALL_BATCH:
            return self._xor_counts(vertices, triangles, rig, boxes, crops, stride)
        shares = view_shares(boxes, len(self._workers) + 1)
        posed = self._exchange.put(vertices)
        for worker, views in zip(self._workers, shares[1:]):
            theirs = [crop if v in views else crop[:0, :0] for v, crop in enumerate(crops)]
            worker.send(("counts", (posed, triangles, rig, only_views(boxes, views), theirs, stride)))
        try:
            counts = self._xor_counts(vertices, triangles, rig, only_views(boxes, shares[0]), crops, stride)
        finally:
            theirs = [worker.receive() for worker in self._workers]  # always drain the pipes
        return counts + sum(theirs)

    def _xor_counts(self, vertices, triangles, rig, boxes, crops, stride=1):
        """:meth:`xor_counts` of posed vertices in this process, for checked boxes and crops
        (``COVERED`` where foreground): a covered pixel reads back as ``COVERED``, so the
        mismatch is the XOR of the bytes; with ``stride`` s > 1, s² × the XOR on the box's pixels
        (x0 + s·i, y0 + s·j) alone."""
        counts = np.zeros((len(vertices), len(boxes)))
        crops = [np.ascontiguousarray(crop[::stride, ::stride]) for crop in crops]  # contiguous: the XOR's fast loop
        if len(vertices) == 0 or len(triangles) == 0:
            drawn = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
            return counts + stride ** 2 * np.array([np.count_nonzero(crop) if d else 0 for crop, d in zip(crops, drawn)])
        with self._ctx:
            for c, start, count, mosaic in self._mosaics(vertices, triangles, rig, boxes, False, stride):
                if self._scratch.size < mosaic.size:
                    self._scratch = np.empty(mosaic.size, np.uint8)
                counts[start:start + count, c] = tile_mismatches(mosaic, crops[c], self._scratch)[:count]
        return counts * stride ** 2

    def _closed_outward(self, vertices, triangles):
        """:func:`closed_outward`, remembered for the last triangle list (skinning keeps the
        surface closed and outward: the answer only depends on the triangles)."""
        key = (triangles.shape, hash(triangles.tobytes()))
        if self._outward_key != key:
            self._outward_key, self._outward = key, closed_outward(vertices, triangles)
        return self._outward

    def _mosaics(self, vertices, triangles, rig, boxes, depth, stride):
        """Draw the posed meshes view by view into mosaics; yields (view, first pose, count, pixels)
        with the mosaic's pixels as rows × h × columns × w (camera z, or nonzero bytes where covered);
        with ``stride`` s, tile pixel (i, j) is box pixel (s·i, s·j) (h, w: the box's ⌈h/s⌉, ⌈w/s⌉).

        Mosaics alternate between two framebuffers and each is read back only after the next one
        is drawn: llvmpipe's rasteriser threads fill one while this thread shades the next's vertices.
        """
        P, V = vertices.shape[:2]
        dtype = "f4" if depth else "u1"  # a byte per pixel is 4× less to read back; z > 0 saturates it
        ctx, gl = self._ctx, self._moderngl
        program = self._program if depth else self._silhouette_program
        flags = (gl.DEPTH_TEST if depth else 0) | (gl.CULL_FACE if self._closed_outward(vertices[0], triangles) else 0)
        vao = self._vertex_array(program, vertices, triangles)
        program["vertices_per_pose"].value = V
        program["clip_range"].value = (NEAR, FAR)
        pending = None

        def read(fbo, c, start, count, slot, shape):
            size = int(np.prod(shape)) * np.dtype(dtype).itemsize
            if self._pixels.size < size:
                self._pixels = np.empty(size, np.uint8)
            fbo.read_into(self._pixels, viewport=(0, 0, shape[3] * shape[2], shape[1] * shape[0]), components=1,
                          dtype=dtype)
            return c, start, count, self._pixels[:size].view(dtype).reshape(shape)

        for c, camera in enumerate(rig):
            x0, y0, x1, y1 = (int(b) for b in boxes[c])
            h, w = -(-(y1 - y0) // stride), -(-(x1 - x0) // stride)
            if h == 0 or w == 0:
                continue
            program["R"].write(camera.R.T.astype("f4").tobytes())  # GLSL matrices are column-major
            program["t"].value = tuple(camera.t)
            program["K"].value = (camera.K[0, 0], camera.K[1, 1], camera.K[0, 2], camera.K[1, 2])
            program["dist"].value = tuple(camera.dist)
            program["box_origin"].value = (float(x0), float(y0))
            program["stride"].value = float(stride)
            program["tile"].value = (w, h)
            columns = max(1, self._max_mosaic // w)
            per_mosaic = columns * max(1, self._max_mosaic // h)
            for start in range(0, P, per_mosaic):
                count = min(per_mosaic, P - start)
                rows, cols = -(-count // columns), min(columns, count)
                size = (cols * w, rows * h)
                slot = 1 - pending[4] if pending else 0
                fbo = self._framebuffer(size, dtype, depth, slot)[2]
                fbo.viewport = (0, 0, *size)  # the mosaic fills the corner of a larger framebuffer
                fbo.use()
                ctx.enable_only(flags)
                for plane in range(4):
                    ctx.enable_direct(GL_CLIP_DISTANCE0 + plane)
                ctx.depth_func = "<"
                ctx.front_face = "cw"  # rows grow downwards in the mosaic, so outward faces turn clockwise
                ctx.cull_face = "back"
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                program["columns"].value = cols
                program["first_pose"].value = start
                program["mosaic"].value = (float(size[0]), float(size[1]))
                vao.render(gl.TRIANGLES, vertices=3 * count * len(triangles), first=3 * start * len(triangles))
                if pending:  # read the previous mosaic while llvmpipe rasterises this one
                    yield read(*pending)
                pending = (fbo, c, start, count, slot, (rows, h, cols, w))
        if pending:
            yield read(*pending)

    def _vertex_array(self, program, vertices, triangles):
        """The vertex array drawing ``vertices`` (P×V×3) with ``triangles`` for every pose: the
        vertices written into the held buffer, the indices (pose p's triangles offset by p·V)
        rebuilt only for more poses or other triangles than the held ones."""
        P, V = vertices.shape[:2]
        if self._vertices.size < vertices.nbytes:
            self._vertices.orphan(vertices.nbytes)
        self._vertices.write(vertices)
        key = (V, triangles.shape, hash(triangles.tobytes()))
        if self._indices_key is None or self._indices_key[0] != key or self._indices_key[1] < P:
            poses = max(P, self._indices_key[1] if self._indices_key and self._indices_key[0] == key else 0)
            indices = triangles[None] + (np.arange(poses, dtype=np.int32) * V)[:, None, None]
            self._indices.orphan(indices.nbytes)
            self._indices.write(indices)
            self._indices_key = (key, poses)
        vao = self._arrays.get(id(program))
        if vao is None:
            vao = self._ctx.vertex_array(program, [(self._vertices, "3f", "position")], index_buffer=self._indices,
                                         index_element_size=4)
            self._arrays[id(program)] = vao
        return vao


def tile_mismatches(mosaic, crop, scratch=None):
    """Mismatching pixels per tile (row order) of a silhouette mosaic (rows × h × columns × w bytes,
    ``COVERED`` where covered) against an observed crop (h × w, ``COVERED`` where foreground);
    ``scratch``: bytes (at least the mosaic's) to hold the XOR in, instead of a fresh array.

    The XOR of two such bytes is 0 or 255 ≡ −1 (mod 256), so the byte sum of at most 255 rows of
    a column, negated, is its exact count: byte arithmetic throughout, half the time of summing
    into wider integers.
    """
    rows, h, columns, w = mosaic.shape
    out = None if scratch is None else scratch[:mosaic.size].reshape(mosaic.shape)
    mismatch = np.bitwise_xor(mosaic, crop[None, :, None, :], out=out)
    counts = np.zeros((rows, columns, w), dtype=np.int64)
    for y in range(0, h, 255):
        column_sums = mismatch[:, y:y + 255].sum(axis=1, dtype=np.uint8)
        np.negative(column_sums, out=column_sums)
        counts += column_sums
    return counts.sum(axis=-1).reshape(-1)


def view_shares(boxes, n):
    """Views split into ``n`` shares of about equal pixel area (largest first, each to the
    least-loaded share); a list of view-index lists, share 0 first."""
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    shares, load = [[] for _ in range(n)], np.zeros(n)
    for view in np.argsort(-areas, kind="stable"):
        target = int(np.argmin(load))
        shares[target].append(int(view))
        load[target] += areas[view]
    return shares


def only_views(boxes, views):
    """The boxes with every view outside ``views`` emptied (nothing drawn there, counts 0)."""
    kept = np.zeros_like(boxes)
    kept[views] = boxes[views]
    return kept


class _VertexExchange:
    """Posed vertices (float32) handed to the workers through a memory-mapped file, in /dev/shm
    where there is one: 500 poses of the tracking mesh (4 MB) cost ≈ 50 ms through a pipe and
    ≈ 2 ms through shared pages.  The owner writes; workers map it read-only (:func:`_mapped`)."""

    def __init__(self):
        self._map, self.path = None, None

    def put(self, vertices):
        """Write ``vertices``; returns ``(path, shape)`` for the workers."""
        if self._map is None or len(self._map) < vertices.nbytes:
            self.close()
            folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
            fd, self.path = tempfile.mkstemp(prefix="articula-vertices-", dir=folder)
            try:
                os.ftruncate(fd, vertices.nbytes)
                self._map = mmap.mmap(fd, vertices.nbytes)
            finally:
                os.close(fd)
        np.frombuffer(self._map, dtype=np.float32, count=vertices.size)[:] = vertices.ravel()
        return self.path, vertices.shape

    def close(self):
        if self._map is not None:
            self._map.close()
            self._map = None
        if self.path is not None:
            try:
                os.remove(self.path)
            except OSError:  # already gone, or still mapped elsewhere (Windows)
                pass
            self.path = None


def _mapped(cache, path, shape):
    """A worker's read-only view of the owner's :class:`_VertexExchange` file (kept open in
    ``cache`` until the owner moves to a larger file)."""
    if cache.get("path") != path:
        if cache.get("map") is not None:
            cache["map"].close()
        with open(path, "rb") as file:
            cache["map"], cache["path"] = mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ), path
    return np.frombuffer(cache["map"], dtype=np.float32, count=int(np.prod(shape))).reshape(shape)


class _Worker:
    """A process holding its own :class:`FastRenderer`, answering requests for the XOR counts of
    posed vertices (skinned once, by the caller; passed through a :class:`_VertexExchange`)."""

    def __init__(self, max_mosaic, raster_threads):
        context = multiprocessing.get_context("spawn")  # a fresh process: GL contexts do not survive fork
        self._connection, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, max_mosaic, raster_threads), daemon=True)
        self._process.start()
        child.close()

    def send(self, request):
        self._connection.send(request)

    def receive(self):
        status, value = self._connection.recv()
        if status != "ok":
            raise InputError(f"render worker failed: {value}", source="render")
        return value

    def stop(self):
        try:
            self._connection.send(("stop", None))
        except (BrokenPipeError, OSError):
            pass
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.terminate()
        self._connection.close()


def _serve(connection, max_mosaic, raster_threads):
    """A worker's loop: counts for each request until told to stop."""
    os.environ.setdefault("LP_NUM_THREADS", str(raster_threads))  # llvmpipe's rasteriser threads
    renderer = FastRenderer(max_mosaic)
    mapping = {}
    try:
        while True:
            kind, payload = connection.recv()
            if kind == "stop":
                break
            try:
                (path, shape), *rest = payload
                connection.send(("ok", renderer._xor_counts(_mapped(mapping, path, shape), *rest)))
            except Exception as exc:  # noqa: BLE001 - reported to the caller, which raises it
                connection.send(("error", f"{type(exc).__name__}: {exc}"))
    except EOFError:
        pass
    finally:
        if mapping.get("map") is not None:
            mapping["map"].close()
        renderer.release()


def closed_outward(vertices, triangles):
    """True when every directed edge has its reverse (a closed, consistently wound surface) and the
    signed volume is positive (counter-clockwise seen from outside)."""
    V = len(vertices)
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]).astype(np.int64)
    forward = np.sort(edges[:, 0] * V + edges[:, 1])
    backward = np.sort(edges[:, 1] * V + edges[:, 0])
    if not np.array_equal(forward, backward) or np.any(forward[1:] == forward[:-1]):
        return False
    a, b, c = (vertices[triangles[:, k]].astype(np.float64) for k in range(3))
    return bool(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0)


@runtime_checkable
class RenderBackend(Protocol):
    """What draws a mesh: :class:`FastRenderer`, or the Blender Workbench backend."""

    def render(self, poses, bone_lengths, mesh, skeleton, rig, depth=False, boxes=None, widths=None):
        """A :class:`RenderResult` of P poses of the skinned ``mesh`` in every view (or box), its
        cross-sections widened by ``widths`` (:func:`posed_vertices`)."""

    def render_vertices(self, vertices, triangles, rig, depth=False, boxes=None):
        """A :class:`RenderResult` of posed vertices (P×V×3)."""

    def xor_counts(self, poses, bone_lengths, mesh, skeleton, rig, boxes, observed, kinematics=None, widths=None):
        """XOR pixel counts (P×C) of the rendered silhouettes against observed box crops."""


@runtime_checkable
class Renderer(Protocol):
    """Model silhouettes of pose particles, as the silhouette likelihood (eq. 3.27) needs them."""

    chunk: int

    def __call__(self, poses, bone_lengths, boxes=None):
        """P×C×H×W bool silhouettes; view ``c``'s box fills ``[:, c, :h_c, :w_c]``."""

    def xor_counts(self, poses, bone_lengths, boxes, observed, kinematics=None):
        """XOR pixel counts (P×C) against the observed box crops (C uint8 0/1 images);
        ``kinematics``: the poses' forward kinematics when the caller has it.  A renderer whose
        ``strides`` attribute is true also takes ``stride`` (s² × the count on the boxes' pixels
        (x0 + s·i, y0 + s·j): :meth:`FastRenderer.xor_counts`)."""


@runtime_checkable
class DepthRenderer(Protocol):
    """Model depth of pose particles, as the depth likelihood (eq. 3.28) needs it."""

    def __call__(self, poses, bone_lengths, boxes=None):
        """P×C×H×W float32 camera-frame z (inf = no body)."""

    def depth_and_joints(self, poses, bone_lengths, boxes=None):
        """The depth and the joint positions (P×J×3) of the one forward-kinematics pass it skins with."""


# (from-joint, to-joint, radius in metres) of the default body's limb capsules
DEFAULT_CAPSULES = (
    ("pelvis", "spine", 0.13), ("spine", "neck", 0.13), ("neck", "head_top", 0.085),
    ("spine", "lshoulder", 0.06), ("spine", "rshoulder", 0.06),
    ("lshoulder", "lelbow", 0.045), ("rshoulder", "relbow", 0.045),
    ("lelbow", "lwrist", 0.035), ("relbow", "rwrist", 0.035),
    ("lwrist", "lhand", 0.035), ("rwrist", "rhand", 0.035),
    ("pelvis", "lhip", 0.08), ("pelvis", "rhip", 0.08),
    ("lhip", "lknee", 0.07), ("rhip", "rknee", 0.07),
    ("lknee", "lankle", 0.05), ("rknee", "rankle", 0.05),
    ("lankle", "ltoe", 0.04), ("rankle", "rtoe", 0.04),
)


class CapsuleRenderer:
    """A renderer drawing one capsule per limb segment in every camera (OpenCV thick lines).

    The projected radius of a capsule is ``f·r / z`` at the mean depth of its end points.  Used
    where no mesh is wanted (tests, quick tracking) and as the sphere/capsule body of §3.6.3.
    Output follows :mod:`addon.tracking.render`: view ``c``'s box fills ``[:, c, :h_c, :w_c]``.

    ``widths`` (None, or the factors of :data:`addon.tracking.shape.WIDTH_NAMES`, W or P×W: one
    row per pose; :meth:`with_widths`) scale each capsule's radius by the factors of the joint it
    starts at; a cross-section with unequal factors (the torso's width and depth) is an ellipse
    about the posed bone's lateral axis, drawn at its extent across the capsule in each view.
    """

    chunk = 64

    def __init__(self, skeleton, rig, capsules=DEFAULT_CAPSULES, widths=None):
        self.skeleton = skeleton
        self.cameras = list(rig)
        self.capsules = capsules
        self.starts = np.array([skeleton.joint_index[a] for a, _, _ in capsules])
        self.ends = np.array([skeleton.joint_index[b] for _, b, _ in capsules])
        self.radii = np.array([r for _, _, r in capsules])
        self.full = np.array([[0, 0, c.width, c.height] for c in self.cameras])
        self.widths = None if widths is None else validate_widths(widths)
        # each capsule's cross-section factors (…×S×2), from the joint it starts at: fixed with the widths
        self.factors = None if widths is None else cross_factors([a for a, _, _ in capsules], self.widths)
        rest = skeleton.rest_positions()
        axes = rest[self.ends] - rest[self.starts]
        self.rest_lateral = lateral_axes(axes / np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12))
        # the bone whose transform carries each capsule's end (its lateral axis orients the cross-section)
        self.bones = np.array([skeleton.bone_names.index(skeleton.joint_names[skeleton.parents[skeleton.joint_index[b]]])
                               for _, b, _ in capsules])

    def with_widths(self, widths):
        """This renderer with other width factors (W, or P×W for P poses at a time)."""
        return CapsuleRenderer(self.skeleton, self.cameras, self.capsules, widths)

    def __call__(self, poses, bone_lengths, boxes=None):
        kinematics = self.skeleton.forward_kinematics(poses, bone_lengths)
        return self.draw_joints(kinematics.joint_positions, boxes, kinematics.bone_transforms)

    def xor_counts(self, poses, bone_lengths, boxes, observed, kinematics=None):
        """XOR pixel counts (P×C) of P poses against the observed box crops (C uint8 0/1 images);
        ``kinematics``: their forward kinematics when the caller has it."""
        if kinematics is None:
            kinematics = self.skeleton.forward_kinematics(poses, bone_lengths)
        return self.joint_xor_counts(kinematics.joint_positions, boxes, observed, kinematics.bone_transforms)

    def draw_joints(self, joints, boxes=None, bone_transforms=None):
        """Silhouettes of posed joint positions (P×J×3); with ``widths``, ``bone_transforms``
        (P×B×4×4) orient the cross-sections (without them: round, of the factors' geometric mean)."""
        boxes = self.full if boxes is None else np.asarray(boxes, dtype=int)
        heights, widths = boxes[:, 3] - boxes[:, 1], boxes[:, 2] - boxes[:, 0]
        out = np.zeros((len(joints), len(self.cameras), max(heights.max(), 1), max(widths.max(), 1)), dtype=bool)
        for c, p, canvas in self._draw(joints, boxes, bone_transforms):
            out[p, c, :heights[c], :widths[c]] = canvas.view(bool)
        return out

    def joint_xor_counts(self, joints, boxes, observed, bone_transforms=None):
        """XOR pixel counts (P×C) of posed joints against the observed box crops (C uint8 0/1 images),
        without building the silhouette array: |M ⊕ S| = |M| + |S| − 2|M ∧ S|; ``bone_transforms``:
        :meth:`draw_joints`."""
        counts = np.zeros((len(joints), len(self.cameras)))
        sizes = [cv2.countNonZero(o) if o.size else 0 for o in observed]
        for c, p, canvas in self._draw(joints, boxes, bone_transforms):
            counts[p, c] = cv2.countNonZero(canvas) + sizes[c] - 2 * cv2.countNonZero(cv2.bitwise_and(canvas, observed[c]))
        return counts

    def capsule_radii(self, joints, camera, bone_transforms=None):
        """Radii (P×S, m) of the capsules seen from ``camera``: the default radii, or with ``widths``
        the extent of each elliptic cross-section across the capsule's image (see the class)."""
        if self.widths is None:
            return np.broadcast_to(self.radii, (len(joints), len(self.radii)))
        factors = np.broadcast_to(self.factors, (len(joints), len(self.radii), 2))
        if bone_transforms is None:
            return self.radii * np.sqrt(factors[..., 0] * factors[..., 1])
        axis = joints[:, self.ends] - joints[:, self.starts]
        axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
        lateral = np.einsum("psij,sj->psi", bone_transforms[:, self.bones, :3, :3], self.rest_lateral)
        lateral -= axis * np.sum(lateral * axis, axis=-1, keepdims=True)
        lateral /= np.maximum(np.linalg.norm(lateral, axis=-1, keepdims=True), 1e-12)
        ray = 0.5 * (joints[:, self.starts] + joints[:, self.ends]) - camera.center
        across = np.cross(axis, ray)  # the direction the capsule's image is wide in, in 3D
        length = np.linalg.norm(across, axis=-1, keepdims=True)
        across = np.where(length > 1e-9, across / np.maximum(length, 1e-12), lateral)
        third = np.cross(axis, lateral)
        return self.radii * np.hypot(factors[..., 0] * np.sum(lateral * across, axis=-1),
                                     factors[..., 1] * np.sum(third * across, axis=-1))

    def _draw(self, joints, boxes, bone_transforms=None):
        """Yield (camera, particle, canvas) with the particle's capsules drawn into its box (reused canvas)."""
        for c, camera in enumerate(self.cameras):
            h, w = boxes[c, 3] - boxes[c, 1], boxes[c, 2] - boxes[c, 0]
            if h <= 0 or w <= 0:
                continue
            canvas = np.zeros((h, w), dtype=np.uint8)
            pixels, depth = camera.project_with_depth(joints)
            pixels = pixels - boxes[c, :2]
            a, b = pixels[:, self.starts], pixels[:, self.ends]
            z = np.maximum(0.5 * (depth[:, self.starts] + depth[:, self.ends]), 1e-3)
            radii = self.capsule_radii(joints, camera, bone_transforms)
            thickness = np.maximum(np.rint(2 * camera.K[0, 0] * radii / z), 1).astype(int).tolist()
            a = np.rint(np.clip(a, -4 * camera.width, 4 * camera.width) * 16).astype(np.int64).tolist()
            b = np.rint(np.clip(b, -4 * camera.width, 4 * camera.width) * 16).astype(np.int64).tolist()
            for p in range(len(joints)):
                canvas[:] = 0
                for s in range(len(self.radii)):
                    cv2.line(canvas, a[p][s], b[p][s], 1, thickness[p][s], cv2.LINE_8, 4)
                yield c, p, canvas


class MeshRenderer:
    """The skinned body mesh as a likelihood renderer, through a backend of :mod:`addon.tracking.render`
    (``backend.render(poses, bone_lengths, mesh, skeleton, rig, depth, boxes)``).

    Calling it gives silhouettes (P×C×H×W); :meth:`xor_counts` gives the mismatch counts of
    eq. 3.27 directly through the backend (on the GPU side for :meth:`FastRenderer.xor_counts`),
    or with ``crop_here`` from rendered silhouettes in chunks of :attr:`chunk` poses.  ``crop_here`` renders
    whole views and crops the boxes in numpy (for backends whose own box renders are off by a
    pixel: the Blender backend at 5.0.1).
    """

    chunk = 256

    def __init__(self, mesh, skeleton, rig, backend, crop_here=False, widths=None):
        self.mesh, self.skeleton, self.rig, self.backend = mesh, skeleton, rig, backend
        self.crop_here = crop_here
        self.widths = None if widths is None else validate_widths(widths)
        # the width factors reach the backend only when set (backends without them draw the mesh as it is)
        self._shape = {} if self.widths is None else {"widths": self.widths}

    def with_widths(self, widths):
        """This renderer with the mesh widened by other width factors (W, or P×W for P poses at a time;
        :func:`posed_vertices`)."""
        return MeshRenderer(self.mesh, self.skeleton, self.rig, self.backend, self.crop_here, widths)

    def with_surface(self, bone_lengths, offsets):
        """This renderer drawing the mesh fitted to ``bone_lengths`` and its (one set of) widths, every
        vertex moved by its offset along its rest normal (:mod:`addon.tracking.surface_fit`)."""
        from .surface_fit import surface_mesh

        if self.widths is not None and self.widths.ndim != 1:
            raise InputError("a fitted surface takes one set of width factors, not one per pose", source="renderer")
        return MeshRenderer(surface_mesh(self.mesh, self.skeleton, bone_lengths, offsets, self.widths), self.skeleton,
                            self.rig, self.backend, self.crop_here)

    @property
    def strides(self):
        """Whether :meth:`xor_counts` takes a ``stride``: through a backend that counts on sublattices."""
        return not self.crop_here and getattr(self.backend, "strides", False)

    def __call__(self, poses, bone_lengths, boxes=None):
        backend, mesh, skeleton, rig = self.backend, self.mesh, self.skeleton, self.rig
        if not self.crop_here or boxes is None:
            return backend.render(poses, bone_lengths, mesh, skeleton, rig, depth=False, boxes=boxes,
                                  **self._shape).silhouettes
        whole = backend.render(poses, bone_lengths, mesh, skeleton, rig, depth=False, **self._shape).silhouettes
        boxes = np.asarray(boxes, dtype=int)
        out = np.zeros((len(whole), len(boxes), max((boxes[:, 3] - boxes[:, 1]).max(), 1),
                        max((boxes[:, 2] - boxes[:, 0]).max(), 1)), dtype=bool)
        for c, (x0, y0, x1, y1) in enumerate(boxes):
            out[:, c, :y1 - y0, :x1 - x0] = whole[:, c, y0:y1, x0:x1]
        return out

    def xor_counts(self, poses, bone_lengths, boxes, observed, kinematics=None, stride=1):
        """XOR pixel counts (P×C) of P poses against the observed box crops (C 0/1 images);
        ``kinematics``: their forward kinematics when the caller has it; ``stride`` (with
        :attr:`strides`): :meth:`FastRenderer.xor_counts`."""
        if not self.crop_here:
            coarse = {"stride": stride} if stride != 1 else {}
            return self.backend.xor_counts(poses, bone_lengths, self.mesh, self.skeleton, self.rig, boxes, observed,
                                           kinematics=kinematics, **self._shape, **coarse)
        return rendered_xor_counts(self, poses, bone_lengths, boxes, observed)


def mesh_renderer(mesh, skeleton, rig, backend, crop_here=False):
    """A :class:`MeshRenderer` of ``mesh`` through ``backend``."""
    return MeshRenderer(mesh, skeleton, rig, backend, crop_here)


def rendered_xor_counts(renderer, poses, bone_lengths, boxes, observed):
    """XOR pixel counts (P×C) from a renderer's silhouettes, drawn in chunks of ``renderer.chunk`` poses."""
    lengths = np.asarray(bone_lengths, dtype=float)
    counts = np.zeros((len(poses), len(observed)))
    chunk = renderer.chunk
    widths = getattr(renderer, "widths", None)
    for start in range(0, len(poses), chunk):
        part = slice(start, start + chunk)
        drawn = renderer.with_widths(widths[part]) if widths is not None and widths.ndim == 2 else renderer
        rendered = drawn(poses[part], lengths if lengths.ndim == 1 else lengths[part], boxes=boxes)
        counts[part] = silhouette_xor_counts(rendered, observed)
    return counts


def silhouette_xor_counts(rendered, observed):
    """XOR pixel counts (P×C) of rendered box silhouettes (P×C×H×W) against the observed crops."""
    counts = np.zeros((len(rendered), len(observed)))
    for v, crop in enumerate(observed):
        h, w = crop.shape
        if h == 0 or w == 0:
            continue
        mismatch = rendered[:, v, :h, :w] ^ (crop > 0)
        counts[:, v] = mismatch.reshape(len(mismatch), -1).sum(axis=1)
    return counts


class MeshDepthRenderer:
    """Depth of the skinned body mesh for P poses through a backend of :mod:`addon.tracking.render`.

    ``renderer(poses, bone_lengths, boxes) → P×C×H×W float32`` camera-frame z (inf = no body),
    view ``c``'s box in ``[:, c, :h_c, :w_c]``.  :meth:`depth_and_joints` also returns the joint
    positions of the one forward-kinematics pass it skins with (the likelihood's collision term
    needs them).
    """

    def __init__(self, mesh, skeleton, rig, backend):
        self.mesh, self.skeleton, self.rig, self.backend = mesh, skeleton, rig, backend

    def __call__(self, poses, bone_lengths, boxes=None):
        return self.depth_and_joints(poses, bone_lengths, boxes)[0]

    def depth_and_joints(self, poses, bone_lengths, boxes=None):
        fk = self.skeleton.forward_kinematics(poses, bone_lengths)
        vertices = skin(self.mesh, self.skeleton, fk.bone_transforms @ rest_fit(self.mesh, self.skeleton, bone_lengths))
        depth = self.backend.render_vertices(vertices, self.mesh.triangles, self.rig, depth=True, boxes=boxes).depth
        return depth, fk.joint_positions
