"""Synthetic multi-view sequences with ground truth, for testing trackers, recognisers and segmenters.

:func:`synthesise` renders a pose sequence (from :func:`addon.body.procedural.sequence`, a
retargeted BVH/AMC motion, or any T×D poses) of a body mesh through a camera rig and writes::

    out/
      calibration.<ext>          the rig (any format of addon.body.calibration_io; jittered when asked)
      calibration_true.yml       the exact rig (OpenCV YAML), only when the written one is jittered
      ground_truth.npz           arrays, see below
      ground_truth.json          the same metadata, human-readable, plus the file layout
      <camera>/background.png    the background plate (8-bit BGR)
      <camera>/silhouette/NNNNNN.png   8-bit, 255 = body (noise applied here only)
      <camera>/depth/NNNNNN.png        16-bit, camera-frame z in millimetres, 0 = background
      <camera>/rgb/NNNNNN.png          flat colours: body grey-blue, head and hands skin, black background
      <camera>/composite/NNNNNN.png    the flat body over the background plate

Frames are numbered from 1 (``NNNNNN`` = 000001, as Blender's image sequences).  A dropped frame
(noise) has no image of any kind for that camera.

``ground_truth.npz`` (read back by :func:`read_ground_truth`): ``poses`` T×D (pose vectors,
addon.body.skeleton layout), ``joint_positions`` T×J×3 (metres, world), ``bone_lengths`` J,
``fps`` (), ``labels`` T (action names, str), ``dof_names`` D, ``joint_names`` J, ``camera_names`` C,
``dropped`` C×T bool, ``clamped`` T bool (frames whose input pose was clamped into the limits).
``ground_truth.json`` holds ``schema`` (= :data:`SCHEMA`), ``fps``, ``frames``, ``cameras``,
``calibration`` (file, format, jitter), ``segments`` (label, start, end, confidence: 0-based frames,
end exclusive, as :mod:`addon.body.intervals`), ``dropped`` (per camera, 0-based frame indices), ``clamped_frames``, ``unseen_cameras``,
``noise``, ``seed``, ``depth_units`` ("mm"), ``layout`` (path patterns).

Bad input: poses outside the limits are clamped into them (a warning says how many frames);
cameras that never see the subject warn; an output folder that cannot be written raises
:class:`InputError` before anything is rendered.  Everything is deterministic given ``seed``.
"""

import json
import os
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..body.calibration_io import FORMATS, write_calibration
from ..body.cameras import Camera, CameraRig
from ..body.errors import InputError
from ..body.fileio import atomic_path, leaves_nothing_on_failure, write_text_atomic
from ..body.intervals import intervals_from_labels, intervals_to_dicts
from ..body.skeleton import rotation_vector_to_matrix
from .render import posed_vertices

SCHEMA = "articula.synth/1"
BODY_BGR = (179, 153, 140)  # the Blender material colours of addon.blender.mesh, as 8-bit BGR
SKIN_BGR = (128, 158, 217)
SKIN_PARTS = ("head", "lhand", "rhand")
LIMBS = {"left arm": ("lshoulder", "lelbow", "lwrist"), "right arm": ("rshoulder", "relbow", "rwrist"),
         "left leg": ("lhip", "lknee", "lankle"), "right leg": ("rhip", "rknee", "rankle")}
CHUNK_FRAMES = 8


@dataclass
class Noise:
    """Observation noise: it touches the silhouette images and the written calibration only.

    ``erode``/``dilate``: pixels of morphological erosion / dilation of every silhouette;
    ``blobs``: mean number of false-positive blobs per silhouette (Poisson), ``blob_radius`` in
    pixels; ``missing_limbs``: probability that one limb (an arm or a leg) is cut out of a
    silhouette; ``jitter_degrees``/``jitter_metres``: standard deviation of the rotation and
    translation error of each written camera; ``drop_frames``: probability that a camera's frame
    is not written at all.  Footage only (the ``composite`` images; ``rgb`` stays flat, the skin
    labels): ``shading`` 0..1 darkens the body by its surface's angle to the viewing ray
    (Lambertian light from the camera), ``colour`` is the σ of per-pixel camera noise (8-bit levels).
    """

    erode: int = 0
    dilate: int = 0
    blobs: float = 0.0
    blob_radius: float = 6.0
    missing_limbs: float = 0.0
    jitter_degrees: float = 0.0
    jitter_metres: float = 0.0
    drop_frames: float = 0.0
    shading: float = 0.0
    colour: float = 0.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0:
                raise InputError(f"must be a non-negative number, got {value}", source="noise", where=name)
        for name in ("missing_limbs", "drop_frames", "shading"):
            if getattr(self, name) > 1:
                raise InputError("is a probability (0..1)", source="noise", where=name)


@dataclass
class GroundTruth:
    """What :func:`read_ground_truth` returns (see the module docstring for the fields)."""

    poses: np.ndarray
    joint_positions: np.ndarray
    bone_lengths: np.ndarray
    fps: float
    labels: np.ndarray
    dof_names: list
    joint_names: list
    camera_names: list
    dropped: np.ndarray
    clamped: np.ndarray


def check_writable(out_dir):
    """Create ``out_dir`` and prove a file can be written there, or raise InputError."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir, prefix=".articula-write-test-"):
            pass
    except OSError as exc:
        raise InputError(f"cannot write the output folder ({exc.strerror or exc})", source=str(out_dir)) from None
    return out_dir


def jittered_rig(rig, degrees, metres, rng):
    """The rig with each camera's pose disturbed by a random rotation (σ ``degrees``) and shift (σ ``metres``)."""
    cameras = []
    for camera in rig:
        dR = rotation_vector_to_matrix(rng.normal(0.0, np.radians(degrees), 3))
        cameras.append(Camera(camera.name, camera.width, camera.height, camera.K, camera.dist, dR @ camera.R,
                              camera.t + rng.normal(0.0, metres, 3)))
    return CameraRig(cameras)


def background_plate(width, height, rng):
    """A smooth, textured 8-bit BGR plate: a gradient, low-frequency colour noise and a few boxes
    (no per-pixel noise, which would make every PNG incompressible)."""
    y, x = np.mgrid[0:height, 0:width] / max(width, height)
    base = rng.uniform(60, 190, 3)
    slope = rng.uniform(-60, 60, (2, 3))
    plate = base + x[..., None] * slope[0] + y[..., None] * slope[1]
    coarse = rng.normal(0, 25, (6, 8, 3)).astype(np.float32)
    plate += cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    for _ in range(rng.integers(3, 7)):
        x0, y0 = rng.integers(0, width), rng.integers(0, height)
        w, h = rng.integers(width // 20, width // 4 + 2), rng.integers(height // 20, height // 3 + 2)
        plate[y0:y0 + h, x0:x0 + w] = rng.uniform(30, 230, 3)
    return np.clip(plate, 0, 255).astype(np.uint8)


def _part_triangles(mesh, skeleton):
    """Triangles of the skin-coloured parts, and of each limb (by the vertices' strongest bone)."""
    parts = mesh.vertex_parts[mesh.triangles]
    skin = np.isin(parts, [i for i, n in enumerate(mesh.part_names) if n in SKIN_PARTS]).all(axis=1)
    strongest = np.array(skeleton.bone_names)[mesh.bind_to(skeleton).argmax(axis=1)]
    limbs = {name: mesh.triangles[np.isin(strongest[mesh.triangles], bones).all(axis=1)]
             for name, bones in LIMBS.items()}
    return mesh.triangles[skin], limbs


def _visible(part_depth, depth):
    """Pixels where a part's surface is the nearest one (within 1 mm)."""
    return np.isfinite(part_depth) & (part_depth <= depth + 1e-3)


def _noisy_silhouette(silhouette, limbs, noise, rng):
    """One silhouette (H×W bool) with the noise of ``noise`` applied; ``limbs`` are visible limb masks."""
    out = silhouette.copy()
    if limbs and rng.random() < noise.missing_limbs:
        out &= ~limbs[rng.integers(len(limbs))]
    if noise.erode:
        out = cv2.erode(out.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(noise.erode)).astype(bool)
    if noise.dilate:
        out = cv2.dilate(out.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(noise.dilate)).astype(bool)
    h, w = out.shape
    for _ in range(rng.poisson(noise.blobs) if noise.blobs else 0):
        mask = np.zeros((h, w), np.uint8)
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = tuple(int(max(1, a)) for a in rng.uniform(0.5, 1.5, 2) * noise.blob_radius)
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        out |= mask.astype(bool)
    return out


def _write_png(path, image):
    ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                            cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
    if not ok:
        raise InputError("PNG encoding failed", source=str(path))
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data.tobytes())


def _unseen_cameras(rig, joint_positions):
    """Names of the cameras in which no joint of any frame projects inside the image, in front."""
    unseen = []
    for camera in rig:
        pixels, z = camera.project_with_depth(joint_positions)
        inside = (z > 0) & (pixels[..., 0] >= 0) & (pixels[..., 0] < camera.width) \
            & (pixels[..., 1] >= 0) & (pixels[..., 1] < camera.height)
        if not inside.any():
            unseen.append(camera.name)
    return unseen


def _shading(depth, camera):
    """|cos| of the angle between the surface normal and the viewing ray per pixel (H×W, NaN off the
    body and on its rim), from the depth image (camera-frame z, inf = background)."""
    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]].astype(float)
    z = np.where(np.isfinite(depth), depth, np.nan)
    points = np.stack([(u - camera.K[0, 2]) * z / camera.K[0, 0], (v - camera.K[1, 2]) * z / camera.K[1, 1], z], -1)
    normal = np.cross(np.gradient(points, axis=1), np.gradient(points, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.einsum("ijk,ijk->ij", normal, points)) / (np.linalg.norm(normal, axis=-1)
                                                                  * np.linalg.norm(points, axis=-1))
    return cos


def _footage(rgb, silhouette, depth, plate, camera, noise, rng):
    """The composite frame: the flat body over the plate, shaded and with camera noise (``noise``)."""
    composite = np.where(silhouette[..., None], rgb, plate).astype(np.float32)
    if noise.shading:
        light = np.nan_to_num(_shading(depth, camera), nan=0.3)
        composite *= np.where(silhouette, 1.0 - noise.shading * (1.0 - light), 1.0)[..., None]
    if noise.colour:
        composite += rng.normal(0.0, noise.colour, composite.shape).astype(np.float32)
    return np.clip(np.rint(composite), 0, 255).astype(np.uint8)


def _render_chunk(start, poses, lengths, skeleton, mesh, rig, renderer, noise, noise_rng, dropped, plates,
                  skin_triangles, limb_triangles, out_dir, writers, colour_rng=None):
    """Render frames ``start …`` of the sequence and write their images (through the ``writers`` pool)."""
    written = []
    vertices = posed_vertices(poses, lengths, mesh, skeleton)
    full = renderer.render_vertices(vertices, mesh.triangles, rig, depth=True)
    skin = renderer.render_vertices(vertices, skin_triangles, rig, depth=True)
    limbs = [renderer.render_vertices(vertices, tris, rig, depth=True) for tris in limb_triangles.values()] \
        if noise.missing_limbs else []
    for p in range(len(vertices)):
        frame = start + p
        for c, camera in enumerate(rig):
            if dropped[c, frame]:
                continue
            h, w = camera.height, camera.width
            depth = full.depth[p, c, :h, :w]
            silhouette = full.silhouettes[p, c, :h, :w]
            limb_masks = [_visible(limb.depth[p, c, :h, :w], depth) for limb in limbs]
            observed = _noisy_silhouette(silhouette, limb_masks, noise, noise_rng)
            rgb = np.zeros((h, w, 3), np.uint8)
            rgb[silhouette] = BODY_BGR
            rgb[_visible(skin.depth[p, c, :h, :w], depth)] = SKIN_BGR
            if noise.shading or noise.colour:
                composite = _footage(rgb, silhouette, depth, plates[camera.name], camera, noise, colour_rng)
            else:
                composite = np.where(silhouette[..., None], rgb, plates[camera.name])
            millimetres = np.where(silhouette, np.clip(np.round(depth * 1000), 1, 65535), 0).astype(np.uint16)
            name = f"{frame + 1:06d}.png"
            folder = out_dir / camera.name
            images = {"silhouette": observed.astype(np.uint8) * 255, "depth": millimetres, "rgb": rgb,
                      "composite": composite}
            written += [writers.submit(_write_png, folder / kind / name, image) for kind, image in images.items()]
    for job in written:
        job.result()  # re-raise any write error here


@leaves_nothing_on_failure
def synthesise(out_dir, poses, skeleton, mesh, rig, renderer, *, labels=None, bone_lengths=None, fps=30.0,
               noise=None, seed=0, calibration_format="opencv-yaml", progress=None):
    """Render and write a synthetic multi-view sequence (layout and schema in the module docstring).

    ``renderer`` is any backend of :mod:`addon.tracking.render`; ``labels`` (T) names the action
    of every frame (``"unlabelled"`` when None); ``progress`` is called with one-line messages.
    Returns the ``ground_truth.json`` content as a dict.
    """
    out_dir = check_writable(out_dir)
    noise = noise or Noise()
    if calibration_format not in FORMATS:
        raise InputError(f"unknown calibration format {calibration_format!r}; expected one of "
                         f"{', '.join(FORMATS)}", source="synth", where="calibration_format")
    poses = skeleton.validate_poses(poses, source="synth poses")
    T = len(poses)
    labels = np.array(["unlabelled"] * T if labels is None else [str(label) for label in labels])
    if len(labels) != T:
        raise InputError(f"{len(labels)} labels for {T} frames", source="synth", where="labels")
    lengths = skeleton.default_lengths if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
    clamped = ~skeleton.within_limits(poses)
    if clamped.any():
        warnings.warn(f"{int(clamped.sum())} of {T} poses were outside the joint limits and were clamped", stacklevel=2)
    poses = skeleton.clip_to_limits(poses)
    joints = skeleton.joint_positions(poses, lengths)
    unseen = _unseen_cameras(rig, joints)
    for name in unseen:
        warnings.warn(f"camera {name!r} never sees the subject", stacklevel=2)

    streams = np.random.SeedSequence(seed).spawn(5)  # the first four as before the footage noise came
    plate_rng, noise_rng, jitter_rng, drop_rng, colour_rng = (np.random.default_rng(s) for s in streams)
    dropped = drop_rng.random((len(rig), T)) < noise.drop_frames
    plates = {camera.name: background_plate(camera.width, camera.height, plate_rng) for camera in rig}
    for camera in rig:
        (out_dir / camera.name).mkdir(exist_ok=True)
        for kind in ("silhouette", "depth", "rgb", "composite"):
            (out_dir / camera.name / kind).mkdir(exist_ok=True)
        _write_png(out_dir / camera.name / "background.png", plates[camera.name])

    skin_triangles, limb_triangles = _part_triangles(mesh, skeleton)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as writers:  # PNG encoding releases the GIL
        for start in range(0, T, CHUNK_FRAMES):
            _render_chunk(start, poses[start:start + CHUNK_FRAMES], lengths, skeleton, mesh, rig, renderer, noise,
                          noise_rng, dropped, plates, skin_triangles, limb_triangles, out_dir, writers, colour_rng)
            if progress:
                progress(f"rendered frames {start + 1}–{min(start + CHUNK_FRAMES, T)} of {T}")

    calibration_file = out_dir / FORMATS[calibration_format].file_name
    jittered = noise.jitter_degrees > 0 or noise.jitter_metres > 0
    written = jittered_rig(rig, noise.jitter_degrees, noise.jitter_metres, jitter_rng) if jittered else rig
    write_calibration(calibration_file, written, calibration_format)
    if jittered:
        write_calibration(out_dir / "calibration_true.yml", rig, "opencv-yaml")
    segments = intervals_to_dicts(intervals_from_labels(labels))
    with atomic_path(out_dir / "ground_truth.npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, poses=poses, joint_positions=joints, bone_lengths=lengths, fps=float(fps),
                            labels=labels, dof_names=np.array(skeleton.dof_names),
                            joint_names=np.array(skeleton.joint_names), camera_names=np.array(rig.names),
                            dropped=dropped, clamped=clamped)
    summary = {"schema": SCHEMA, "fps": float(fps), "frames": T, "cameras": rig.names,
               "calibration": {"file": calibration_file.name, "format": calibration_format, "jittered": jittered,
                               "true_file": "calibration_true.yml" if jittered else None},
               "segments": segments, "dropped": {name: np.flatnonzero(dropped[c]).tolist()
                                                 for c, name in enumerate(rig.names)},
               "clamped_frames": np.flatnonzero(clamped).tolist(), "unseen_cameras": unseen,
               "noise": asdict(noise), "seed": seed, "depth_units": "mm",
               "layout": {kind: f"{{camera}}/{kind}/{{frame:06d}}.png"
                          for kind in ("silhouette", "depth", "rgb", "composite")}
               | {"background": "{camera}/background.png", "arrays": "ground_truth.npz"}}
    write_text_atomic(out_dir / "ground_truth.json", json.dumps(summary, indent=2))
    return summary


def read_ground_truth(path):
    """Read ``ground_truth.npz`` (or the folder holding it) into a :class:`GroundTruth`."""
    path = Path(path)
    if path.is_dir():
        path = path / "ground_truth.npz"
    fields = ("poses", "joint_positions", "bone_lengths", "fps", "labels", "dof_names", "joint_names",
              "camera_names", "dropped", "clamped")
    try:
        with np.load(path, allow_pickle=False) as data:
            values = {name: data[name] for name in fields}
    except FileNotFoundError:
        raise InputError("file not found", source=str(path)) from None
    except KeyError as exc:
        raise InputError(f"missing array {exc.args[0]!r}", source=str(path)) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"not a ground-truth NPZ ({exc})", source=str(path)) from None
    T, D = values["poses"].shape
    J = len(values["joint_names"])
    expected = {"joint_positions": (T, J, 3), "bone_lengths": (J,), "labels": (T,), "dof_names": (D,),
                "dropped": (len(values["camera_names"]), T), "clamped": (T,)}
    for name, shape in expected.items():
        if values[name].shape != shape:
            raise InputError(f"expected shape {shape}, got {values[name].shape}", source=str(path), where=name)
    return GroundTruth(values["poses"], values["joint_positions"], values["bone_lengths"], float(values["fps"]),
                       values["labels"].astype(str), [str(n) for n in values["dof_names"]],
                       [str(n) for n in values["joint_names"]], [str(n) for n in values["camera_names"]],
                       values["dropped"].astype(bool), values["clamped"].astype(bool))


def read_take_rig(path):
    """The camera rig a synthetic take folder was written with (its ``calibration`` file, jittered when asked)."""
    from ..body.calibration_io import read_calibration

    info = Path(path) / "ground_truth.json"
    try:
        name = json.loads(info.read_text())["calibration"]["file"]
    except FileNotFoundError:
        raise InputError("not a synthetic take (no ground_truth.json)", source=str(path)) from None
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"no calibration entry ({exc})", source=str(info)) from None
    return read_calibration(Path(path) / name)


def camera_frames(out_dir, camera_name, kind="silhouette"):
    """Sorted paths of one camera's images of ``kind`` (silhouette, depth, rgb, composite)."""
    folder = Path(out_dir) / camera_name / kind
    if not folder.is_dir():
        raise InputError(f"no {kind} images", source=str(folder))
    return sorted(folder.glob("*.png"))


# ---------------------------------------------------------------------------------------------------
# One range sensor facing the subject (thesis App. B): depth-only sequences with sensor noise.
#
# :func:`synthesise_depth` writes::
#
#     out/
#       calibration.yml              the one depth camera (OpenCV YAML)
#       depth/NNNNNN.png             16-bit camera-frame z in millimetres, 0 = no reading; the room
#                                    (back wall, floor) is in the image unless ``room`` is off
#       background_depth.png         the room without the subject, noise-free (the sensor's plate)
#       mask/NNNNNN.png              8-bit, 255 = the subject (ground truth, noise-free)
#       ground_truth.npz / .json     as :func:`synthesise` (``dropped``: the empty frames)

DEPTH_SCHEMA = "articula.synth-depth/1"
# the default upper-body take: arms out (the fork of the online initialisation), arms hanging (the
# anthropometric measurements), then fast arm actions
UPPER_BODY_SEGMENTS = (("arm_circles", 30), ("rest", 20), ("wave", 45), ("punch", 45), ("clap", 45))


def upper_body_take(skeleton, segments=UPPER_BODY_SEGMENTS, fps=30.0, rng=None, bone_lengths=None, blend_seconds=0.3):
    """Poses (T×D) and labels (T) of stationary actions ``[(name, frames), …]`` of
    :data:`addon.body.procedural.ACTIONS` or ``UPPER_BODY_ACTIONS`` (``rest``), each cross-faded
    from the previous one's last pose over ``blend_seconds`` (smoothstep, as ``sequence``)."""
    from ..body.procedural import ACTIONS, UPPER_BODY_ACTIONS, sequence

    if not segments:
        raise InputError("a take needs at least one (action, frames) segment", source="synth depth")
    pieces, labels = [], []
    for name, frames in segments:
        if name in UPPER_BODY_ACTIONS:
            poses = UPPER_BODY_ACTIONS[name](skeleton, frames=int(frames), fps=fps, bone_lengths=bone_lengths, rng=rng)
        elif name in ACTIONS:
            poses = sequence(skeleton, [(name, int(frames))], fps=fps, rng=rng, bone_lengths=bone_lengths)[0]
        else:
            raise InputError(f"unknown action {name!r}; known: {', '.join([*ACTIONS, *UPPER_BODY_ACTIONS])}",
                             source="synth depth")
        if pieces:
            n = min(len(poses), max(1, round(blend_seconds * fps)))
            w = (np.arange(1, n + 1) / (n + 1))[:, None]
            w = w * w * (3 - 2 * w)
            poses[:n, 2:] = w * poses[:n, 2:] + (1 - w) * pieces[-1][-1, 2:]
        pieces.append(poses)
        labels += [name] * len(poses)
    return np.concatenate(pieces), np.array(labels)


@dataclass
class DepthNoise:
    """Range-sensor noise for :func:`synthesise_depth`.

    ``sigma_mm``: standard deviation of the depth error at 1 m, growing with z² (structured
    light, about 1.5 mm·z² for a Kinect-class sensor); ``dropout``: probability that a pixel has
    no reading; ``edge_dropout``: probability that a pixel next to a depth step larger than
    ``edge_step`` metres has none (the sensor's shadows at occluding contours); ``holes``: mean
    number of missing blobs per frame (Poisson) of ``hole_radius`` pixels; ``empty_frames``:
    probability that a whole frame has no reading.
    """

    sigma_mm: float = 1.5
    dropout: float = 0.02
    edge_dropout: float = 0.5
    edge_step: float = 0.05
    holes: float = 0.5
    hole_radius: float = 3.0
    empty_frames: float = 0.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value < 0:
                raise InputError(f"must be a non-negative number, got {value}", source="depth noise", where=name)
        for name in ("dropout", "edge_dropout", "empty_frames"):
            if getattr(self, name) > 1:
                raise InputError("is a probability (0..1)", source="depth noise", where=name)


def upper_body_camera(width=160, height=120, distance=1.9, camera_height=1.25, fov_deg=58.0, name="depth"):
    """A Kinect-like depth camera ``distance`` metres in front of a subject standing at the origin
    facing −Y, looking horizontally at the chest (58° horizontal field of view)."""
    return Camera.look_at(name, (0.0, -distance, camera_height), (0.0, 0.0, camera_height), width=width,
                          height=height, fov_deg=fov_deg)


def room_depth(camera, wall_y=1.5, floor_z=0.0):
    """Depth (H×W, metres; inf where no surface) of a back wall at y = ``wall_y`` and the floor."""
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    pixels = np.stack([u, v], axis=-1).astype(float)
    ray = camera.unproject(pixels, np.ones(pixels.shape[:2])) - camera.center  # world step per metre of z
    c = camera.center
    depth = np.full(pixels.shape[:2], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, level in ((1, wall_y), (2, floor_z)):
            s = (level - c[axis]) / ray[..., axis]
            depth = np.where((s > 0) & (s < depth), s, depth)
    return depth


def _noisy_depth(depth, noise, rng):
    """Depth (H×W metres, inf = nothing) with sensor noise; NaN where the sensor has no reading."""
    out = depth + rng.standard_normal(depth.shape) * (noise.sigma_mm / 1000.0) * np.where(np.isfinite(depth),
                                                                                          depth, 0.0) ** 2
    missing = rng.random(depth.shape) < noise.dropout
    if noise.edge_dropout:
        finite = np.where(np.isfinite(depth), depth, 1e3)
        step = np.zeros(depth.shape, dtype=bool)
        step[:, 1:] |= np.abs(np.diff(finite, axis=1)) > noise.edge_step
        step[1:, :] |= np.abs(np.diff(finite, axis=0)) > noise.edge_step
        step = cv2.dilate(step.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
        missing |= step & (rng.random(depth.shape) < noise.edge_dropout)
    h, w = depth.shape
    for _ in range(rng.poisson(noise.holes) if noise.holes else 0):
        mask = np.zeros((h, w), np.uint8)
        cv2.circle(mask, (int(rng.integers(0, w)), int(rng.integers(0, h))),
                   int(max(1, rng.uniform(0.5, 1.5) * noise.hole_radius)), 1, -1)
        missing |= mask.astype(bool)
    return np.where(missing | ~np.isfinite(out), np.nan, out)


def _millimetres(depth):
    """16-bit millimetres of a depth image in metres; 0 where NaN or inf."""
    return np.where(np.isfinite(depth), np.clip(np.round(depth * 1000.0), 1, 65535), 0).astype(np.uint16)


@leaves_nothing_on_failure
def synthesise_depth(out_dir, poses, skeleton, mesh, camera, renderer, *, labels=None, bone_lengths=None, fps=30.0,
                     noise=None, room=True, wall_y=1.5, seed=0, progress=None):
    """Render and write a depth-only sequence seen by one range sensor (layout above this function).

    ``camera`` is one :class:`Camera` (e.g. :func:`upper_body_camera`); ``renderer`` any backend of
    :mod:`addon.tracking.render`; ``noise`` a :class:`DepthNoise` (default: the default noise);
    ``room`` puts a back wall at y = ``wall_y`` and the floor behind the subject.  Returns the
    ``ground_truth.json`` content as a dict.
    """
    out_dir = check_writable(out_dir)
    noise = DepthNoise() if noise is None else noise
    if not isinstance(camera, Camera):
        raise InputError("synthesise_depth takes one Camera", source="synth depth", where="camera")
    rig = CameraRig([camera])
    poses = skeleton.validate_poses(poses, source="synth poses")
    T = len(poses)
    labels = np.array(["unlabelled"] * T if labels is None else [str(label) for label in labels])
    if len(labels) != T:
        raise InputError(f"{len(labels)} labels for {T} frames", source="synth depth", where="labels")
    lengths = skeleton.default_lengths if bone_lengths is None else np.asarray(bone_lengths, dtype=float)
    clamped = ~skeleton.within_limits(poses)
    if clamped.any():
        warnings.warn(f"{int(clamped.sum())} of {T} poses were outside the joint limits and were clamped", stacklevel=2)
    poses = skeleton.clip_to_limits(poses)
    joints = skeleton.joint_positions(poses, lengths)
    if _unseen_cameras(rig, joints):
        warnings.warn(f"camera {camera.name!r} never sees the subject", stacklevel=2)
    noise_rng, drop_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    dropped = (drop_rng.random(T) < noise.empty_frames)[None]
    background = room_depth(camera, wall_y) if room else np.full((camera.height, camera.width), np.inf)
    for kind in ("depth", "mask"):
        (out_dir / kind).mkdir(exist_ok=True)
    _write_png(out_dir / "background_depth.png", _millimetres(background))
    h, w = camera.height, camera.width
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as writers:
        for start in range(0, T, CHUNK_FRAMES):
            chunk = renderer.render(poses[start:start + CHUNK_FRAMES], lengths, mesh, skeleton, rig, depth=True)
            jobs = []
            for p in range(len(chunk.depth)):
                frame = start + p
                body = chunk.depth[p, 0, :h, :w].astype(float)
                observed = np.full((h, w), np.nan) if dropped[0, frame] else \
                    _noisy_depth(np.minimum(body, background), noise, noise_rng)
                name = f"{frame + 1:06d}.png"
                jobs.append(writers.submit(_write_png, out_dir / "depth" / name, _millimetres(observed)))
                jobs.append(writers.submit(_write_png, out_dir / "mask" / name,
                                           np.isfinite(body).astype(np.uint8) * 255))
            for job in jobs:
                job.result()
            if progress:
                progress(f"rendered depth frames {start + 1}–{min(start + CHUNK_FRAMES, T)} of {T}")
    write_calibration(out_dir / "calibration.yml", rig, "opencv-yaml")
    with atomic_path(out_dir / "ground_truth.npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, poses=poses, joint_positions=joints, bone_lengths=lengths, fps=float(fps),
                            labels=labels, dof_names=np.array(skeleton.dof_names),
                            joint_names=np.array(skeleton.joint_names), camera_names=np.array(rig.names),
                            dropped=dropped, clamped=clamped)
    summary = {"schema": DEPTH_SCHEMA, "fps": float(fps), "frames": T, "cameras": rig.names,
               "calibration": {"file": "calibration.yml", "format": "opencv-yaml", "jittered": False,
                               "true_file": None},
               "segments": intervals_to_dicts(intervals_from_labels(labels)),
               "empty_frames": np.flatnonzero(dropped[0]).tolist(), "clamped_frames": np.flatnonzero(clamped).tolist(),
               "noise": asdict(noise), "room": bool(room), "wall_y": float(wall_y), "seed": seed, "depth_units": "mm",
               "layout": {"depth": "depth/{frame:06d}.png", "mask": "mask/{frame:06d}.png",
                          "background": "background_depth.png", "arrays": "ground_truth.npz"}}
    write_text_atomic(out_dir / "ground_truth.json", json.dumps(summary, indent=2))
    return summary


@dataclass(frozen=True)
class RealLike:
    """What makes a take like real footage (:func:`real_like_take`): ``distortion`` (k1 k2 p1 p2 k3
    of every camera, rendered and calibrated), ``drift`` (the lighting gain moves by ± this over the
    take, a slow sine), ``sensor_noise`` (σ of per-pixel noise, 8-bit levels, with the body's
    ``shading``), ``off_camera``/``off_px`` (that camera's frames lose ``off_px`` columns, centred:
    a few pixels off the calibrated size, read with ``--size-policy crop``)."""

    distortion: tuple = (-0.12, 0.03, 0.0, 0.0, 0.0)
    drift: float = 0.12
    sensor_noise: float = 4.0
    shading: float = 0.4
    off_camera: int = 1
    off_px: int = 8


def real_like_take(out_dir, poses, second_poses, skeleton, mesh, rig, renderer, *, bone_lengths=None,
                   second_lengths=None, fps=30.0, seed=0, options=RealLike()):
    """A synthetic take like real footage: :func:`synthesise` of ``poses`` (the ground truth, its
    silhouettes the true ones) through ``rig`` with lens distortion, and beside it ``footage/<camera>/``
    — RGB frames with no plate, a second, independently moving body (``second_poses``, occluding by
    depth), the lighting drifting, sensor noise, and one camera's frames cropped off its size.
    Returns the ground truth summary, with the options under ``real_like``."""
    out_dir = Path(out_dir)
    T = len(poses)
    if len(second_poses) != T:
        raise InputError(f"{len(second_poses)} poses of the second body for {T} frames", source="synth")
    if not 0 <= options.off_camera < len(rig) or options.off_px % 2 or options.off_px >= rig[options.off_camera].width:
        raise InputError("off_camera must be a camera of the rig and off_px an even number of columns under its width",
                         source="synth", where="real_like")
    distorted = CameraRig([Camera(c.name, c.width, c.height, c.K.copy(), np.asarray(options.distortion, float),
                                  c.R.copy(), c.t.copy()) for c in rig])
    noise = Noise(shading=options.shading, colour=options.sensor_noise)
    summary = synthesise(out_dir, poses, skeleton, mesh, distorted, renderer, bone_lengths=bone_lengths, fps=fps,
                         noise=noise, seed=seed)
    gain = 1.0 + options.drift * np.sin(np.linspace(0.0, np.pi, T) + 0.3)
    with tempfile.TemporaryDirectory() as tmp:
        second = Path(tmp) / "second"
        synthesise(second, second_poses, skeleton, mesh, distorted, renderer, bone_lengths=second_lengths, fps=fps,
                   noise=noise, seed=seed)  # the same seed: the same plates
        for c, camera in enumerate(distorted):
            crop = options.off_px // 2 if c == options.off_camera else 0
            (out_dir / "footage" / camera.name).mkdir(parents=True, exist_ok=True)
            for t in range(T):
                name = f"{t + 1:06d}.png"
                images = [cv2.imread(str(take / camera.name / kind / name), cv2.IMREAD_UNCHANGED)
                          for take in (out_dir, second) for kind in ("composite", "depth")]
                (first, first_depth), (other, other_depth) = images[:2], images[2:]
                front = (other_depth > 0) & ((first_depth == 0) | (other_depth < first_depth))
                frame = np.where(front[..., None], other, first).astype(np.float32) * gain[t]
                frame = np.clip(np.rint(frame), 0, 255).astype(np.uint8)[:, crop:camera.width - crop]
                _write_png(out_dir / "footage" / camera.name / name, frame)
    summary["real_like"] = asdict(options) | {"footage": "footage/{camera}/{frame:06d}.png"}
    write_text_atomic(out_dir / "ground_truth.json", json.dumps(summary, indent=2))
    return summary
