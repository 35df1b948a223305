"""The Blender backend of the renderer interface (:mod:`addon.tracking.render`): Workbench renders.

A private scene holds one mesh object (the body's triangles, no modifiers) and one camera per
calibrated camera (:func:`addon.blender.cameras.create_blender_camera`).  For each pose and view
the skinned vertices (numpy LBS, which matches Blender's armature deform — see
``tests/test_blender_bridge.py``) are written into the mesh with ``foreach_set``; Workbench
renders it flat, single colour, without anti-aliasing, with the Z pass on, into an uncompressed
float multilayer EXR in ``/dev/shm`` that :func:`read_exr_channels` reads back.  Coverage is the
pixels whose Z is inside the clip range; depth is the Z pass (camera-frame z, metres).

Lens distortion has no Blender counterpart: vertices are moved along their camera ray so that the
ideal pinhole lands them on their distorted pixel (distortion applied at the vertices, as the fast
backend does).  Boxes use Blender's render border, cropped.

``workers=N`` spreads the poses over N worker processes, each with its own ``bpy``.
"""

import multiprocessing
import os
import struct
import sys
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..body.errors import InputError
from ..tracking.render import (
    FAR,
    NEAR,
    empty_result,
    pinhole_vertices,
    posed_vertices,
    silhouette_xor_counts,
    view_boxes,
)
from ..tracking.run import MeshBackend
from .cameras import create_blender_camera

SCENE_NAME = "Articula render"


def _exr_header(data, pos):
    """Attributes ``{name: raw bytes}`` of one EXR header starting at ``pos``, and the position after it."""
    attributes = {}
    while data[pos] != 0:
        end = data.index(b"\0", pos)
        kind_end = data.index(b"\0", end + 1)
        size = struct.unpack_from("<i", data, kind_end + 1)[0]
        attributes[data[pos:end].decode()] = data[kind_end + 5:kind_end + 5 + size]
        pos = kind_end + 5 + size
    return attributes, pos + 1


def _exr_channel_names(raw, path):
    names, at = [], 0
    while raw[at] != 0:
        end = raw.index(b"\0", at)
        names.append(raw[at:end].decode())
        if struct.unpack_from("<i", raw, end + 1)[0] != 2:
            raise InputError("channel is not 32-bit float", source=path, where=names[-1])
        at = end + 17  # pixel type, pLinear + 3 reserved, x and y sampling
    return names


def read_exr_channels(path):
    """``{channel name: H×W float32}`` of an uncompressed 32-bit float scanline OpenEXR file.

    Reads the single-part files and the multi-part files (one part per render pass) that Blender
    writes with ``exr_codec = "NONE"``.
    """
    data = Path(path).read_bytes()
    if data[:4] != struct.pack("<i", 20000630):
        raise InputError("not an OpenEXR file", source=path)
    multipart = bool(struct.unpack_from("<i", data, 4)[0] & 0x1000)
    headers, pos = [], 8
    while True:
        attributes, pos = _exr_header(data, pos)
        headers.append(attributes)
        if not multipart or data[pos] == 0:
            break
    pos += multipart  # the empty header closing a multi-part list
    channels = {}
    for attributes in headers:
        if attributes.get("compression", b"\0")[0] != 0:
            raise InputError("compressed EXR (expected NONE)", source=path, where="compression")
        names = _exr_channel_names(attributes["channels"], path)
        x0, y0, x1, y1 = struct.unpack("<4i", attributes["dataWindow"])
        width, height = x1 - x0 + 1, y1 - y0 + 1
        offsets = np.frombuffer(data, dtype="<u8", count=height, offset=pos)
        pos += 8 * height
        fields = [("part", "<i4")] if multipart else []
        line = np.dtype(fields + [("y", "<i4"), ("size", "<i4"), ("pixels", "<f4", (len(names), width))])
        if height > 1 and np.any(np.diff(offsets.astype(np.int64)) != line.itemsize):
            raise InputError("EXR lines are not stored in order", source=path)
        lines = np.frombuffer(data, dtype=line, count=height, offset=int(offsets[0]))
        channels.update({name: lines["pixels"][:, i] for i, name in enumerate(names)})
    return channels


def _render_scene():
    """A fresh scene set up for flat, single-colour, aliased Workbench renders with a Z pass."""
    old = bpy.data.scenes.get(SCENE_NAME)
    if old is not None:
        for obj in list(old.collection.objects):
            bpy.data.objects.remove(obj)
        bpy.data.scenes.remove(old)
    scene = bpy.data.scenes.new(SCENE_NAME)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "SINGLE"
    scene.display.render_aa = "OFF"
    scene.render.dither_intensity = 0.0
    scene.render.use_compositing = False
    scene.render.use_sequencer = False
    scene.view_layers[0].use_pass_z = True
    settings = scene.render.image_settings
    settings.media_type = "MULTI_LAYER_IMAGE"
    settings.color_depth = "32"
    settings.exr_codec = "NONE"
    return scene


def _depth_channel(channels, path):
    """The Z pass of a Blender multilayer EXR (``<view layer>.Depth.Z``)."""
    for name, values in channels.items():
        if name.endswith("Depth.Z"):
            return values
    raise InputError(f"no Z pass among {', '.join(channels)}", source=path)


class _paths_for_workers:  # used like a function
    """Hide Blender's script folder of Python's ``bpy`` from ``sys.path`` while workers are spawned.

    Spawned processes start with the parent's ``sys.path``; the ``bpy`` module of Blender's
    scripts would then shadow the ``bpy`` wheel (which adds its script folders itself).
    """

    def __enter__(self):
        self._saved = list(sys.path)
        sys.path[:] = [p for p in sys.path if not os.path.isfile(os.path.join(p, "bpy", "__init__.py"))]

    def __exit__(self, *exc):
        sys.path[:] = self._saved
        return False


class BlenderRenderer:
    """Workbench renders through calibrated cameras, in this process or in ``workers`` processes."""

    def __init__(self, workers=0, scratch_dir=None):
        self.workers = int(workers)
        shm = Path("/dev/shm")
        self._scratch = tempfile.TemporaryDirectory(prefix="articula-render-",
                                                    dir=scratch_dir or (shm if shm.is_dir() else None))
        self._pool = None
        if self.workers > 0:
            with _paths_for_workers():
                self._pool = multiprocessing.get_context("spawn").Pool(self.workers)

    def close(self):
        """Stop the worker processes and remove the scratch folder."""
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None
        self._scratch.cleanup()

    def render(self, poses, bone_lengths, mesh, skeleton, rig, depth=False, boxes=None, widths=None):
        """Silhouettes (and depth) of P poses in every camera of ``rig`` (:class:`RenderResult`;
        ``widths``: :func:`addon.tracking.render.posed_vertices`)."""
        vertices = posed_vertices(poses, bone_lengths, mesh, skeleton, widths=widths)
        return self.render_vertices(vertices, mesh.triangles, rig, depth=depth, boxes=boxes)

    def xor_counts(self, poses, bone_lengths, mesh, skeleton, rig, boxes, observed, kinematics=None, widths=None):
        """XOR pixel counts (P×C) of the box silhouettes against observed crops (counted in numpy)."""
        silhouettes = self.render(poses, bone_lengths, mesh, skeleton, rig, boxes=boxes, widths=widths).silhouettes
        return silhouette_xor_counts(silhouettes, observed)

    def render_vertices(self, vertices, triangles, rig, depth=False, boxes=None):
        """The same for posed world vertices (P×V×3) sharing the triangles (F×3)."""
        vertices = np.asarray(vertices, dtype=np.float32)
        boxes = view_boxes(rig, boxes)
        if self._pool is None:
            return _render_here(vertices, triangles, rig, depth, boxes, self._scratch.name)
        parts = np.array_split(np.arange(len(vertices)), self.workers)
        jobs = [(vertices[p], triangles, rig, depth, boxes, self._scratch.name) for p in parts if len(p)]
        result = empty_result(len(vertices), boxes, depth)
        start = 0
        for silhouettes, depths in self._pool.starmap(_worker_render, jobs):
            result.silhouettes[start:start + len(silhouettes)] = silhouettes
            if depth:
                result.depth[start:start + len(silhouettes)] = depths
            start += len(silhouettes)
        return result


def _render_here(vertices, triangles, rig, depth, boxes, scratch):
    scene = _render_scene()
    data = bpy.data.meshes.new(SCENE_NAME)
    data.from_pydata(vertices[0].tolist(), [], np.asarray(triangles).tolist())
    data.update()
    body = bpy.data.objects.new(SCENE_NAME, data)
    scene.collection.objects.link(body)
    result = empty_result(len(vertices), boxes, depth)
    target = os.path.join(scratch, f"view_{os.getpid()}.exr")
    scene.render.filepath = target
    try:
        for c, camera in enumerate(rig):
            h, w = (int(s) for s in result.sizes[c])
            if h == 0 or w == 0:
                continue
            obj = create_blender_camera(scene, camera, clip_start=NEAR, clip_end=FAR)
            x0, y0, x1, y1 = boxes[c]
            render = scene.render
            render.use_border = render.use_crop_to_border = (w, h) != (camera.width, camera.height)
            # Blender truncates border × size (float32) to pixels: aim at pixel middles to be exact
            render.border_min_x, render.border_max_x = (x0 + 0.5) / camera.width, min(1.0, (x1 + 0.5) / camera.width)
            render.border_min_y = (camera.height - y1 + 0.5) / camera.height
            render.border_max_y = min(1.0, (camera.height - y0 + 0.5) / camera.height)
            for p in range(len(vertices)):
                data.vertices.foreach_set("co", pinhole_vertices(camera, vertices[p]).ravel())
                data.update()
                bpy.ops.render.render(write_still=True, scene=scene.name)
                z = _depth_channel(read_exr_channels(target), target)
                if z.shape != (h, w):
                    raise InputError(f"Blender rendered {z.shape[1]}x{z.shape[0]}, expected {w}x{h}",
                                     source=camera.name, where="box")
                covered = z < FAR
                result.silhouettes[p, c, :h, :w] = covered
                if depth:
                    result.depth[p, c, :h, :w] = np.where(covered, z, np.inf)
            bpy.data.objects.remove(obj)
    finally:
        bpy.data.objects.remove(body)
        bpy.data.meshes.remove(data)
        bpy.data.scenes.remove(scene)
    return result


def _worker_render(vertices, triangles, rig, depth, boxes, scratch):
    result = _render_here(vertices, triangles, rig, depth, boxes, scratch)
    return result.silhouettes, result.depth


def workbench_backend(workers=0):
    """Workbench as the tracker's mesh backend (:class:`addon.tracking.run.MeshBackend`): box renders
    cropped from whole views, since its own box renders are off by a pixel at 5.0.1."""
    backend = BlenderRenderer(workers=workers)
    return MeshBackend(backend, backend.close, crop_here=True)
