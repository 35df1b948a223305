"""Synthetic footage in Blender: per-camera image sequences as movie clips behind the cameras.

:func:`attach_footage` loads ``<folder>/<camera>/<kind>/NNNNNN.png`` (the layout of
:mod:`addon.tracking.synth`) as one movie clip per camera and shows it as that camera's
background (behind the armature and the mesh, :func:`show_fit`: looking through a camera shows the
fit); :func:`build_synthetic_scene` makes a whole tracking-ready scene: a multi-action
procedural sequence of the default body rendered through a camera ring, the armature with the
motion baked (the ground truth), the body mesh, the calibrated cameras with their footage and one
timeline marker per action.
"""

from pathlib import Path

import bpy
import numpy as np

from ..body.body_mesh import default_body_mesh
from ..body.cameras import default_ring
from ..body.errors import InputError
from ..body.intervals import intervals_from_labels
from ..body.procedural import sequence
from ..body.skeleton import default_skeleton
from ..tracking.synth import Noise, synthesise
from . import armature, cameras, commands, mesh, timeline

FOOTAGE_PROPERTY = "articula_footage"
DEMO_SEGMENTS = (("walk", 45), ("wave", 40), ("jump", 40), ("punch", 35), ("crouch", 50))


def demo_segments(frames):
    """The demo's actions (:data:`DEMO_SEGMENTS`) rescaled to ``frames`` frames in all (≥ 1 each; the
    rounding remainder goes to the largest fractions)."""
    if frames < len(DEMO_SEGMENTS):
        raise InputError(f"the demo sequence needs at least {len(DEMO_SEGMENTS)} frames, got {frames}",
                         source="demo")
    total = sum(n for _, n in DEMO_SEGMENTS)
    exact = np.array([n * (frames - len(DEMO_SEGMENTS)) / total for _, n in DEMO_SEGMENTS])
    lengths = 1 + np.floor(exact).astype(int)
    lengths[np.argsort(np.floor(exact) - exact)[:frames - lengths.sum()]] += 1
    return tuple((name, int(n)) for (name, _), n in zip(DEMO_SEGMENTS, lengths))


def attach_footage(camera_objects, folder, kind="composite"):
    """One movie clip per camera from its image sequence, shown as the camera's background.

    The clip starts at the scene frame of its first image's number (frame 1 = ``000001.png``),
    so dropped frames leave gaps rather than shifting the footage.  The folder is stored on the
    camera object (``articula_footage``).  Returns the clips.
    """
    clips = []
    for obj in camera_objects:
        folder_of_camera = Path(folder) / obj.name / kind
        images = sorted(folder_of_camera.glob("*.png"))
        if not images:
            raise InputError(f"no {kind} images for camera {obj.name!r}", source=str(folder_of_camera))
        try:
            first_frame = int(images[0].stem)
        except ValueError:
            raise InputError("image names must be frame numbers (000001.png)", source=str(images[0])) from None
        clip = bpy.data.movieclips.load(str(images[0].resolve()))
        clip.name = f"{obj.name} {kind}"
        clip.frame_start = first_frame
        obj.data.show_background_images = True
        background = obj.data.background_images.new()
        background.source = "MOVIE_CLIP"
        background.clip = clip
        background.alpha = 1.0
        background.display_depth = "BACK"
        background.frame_method = "FIT"
        obj[FOOTAGE_PROPERTY] = str(folder_of_camera.resolve())
        clips.append(clip)
    return clips


def show_fit(armature_object):
    """Make the fit visible through the cameras: the armature drawn in front of everything, its body
    meshes shaded with their wireframe, the footage behind them (:func:`attach_footage`)."""
    armature_object.show_in_front = True
    for child in armature_object.children:
        if child.type == "MESH":
            child.show_wire = True
            child.hide_viewport = False


def build_synthetic_scene(out_dir, segments=DEMO_SEGMENTS, n_cameras=4, fps=30.0, width=640, height=480, seed=0,
                          noise=None, renderer=None, scene=None, progress=None):
    """Synthesise a multi-action sequence into ``out_dir`` and build the scene around it.

    ``renderer`` defaults to the fast backend (:class:`addon.tracking.render.FastRenderer`);
    ``seed`` varies the subject's size by up to ±5 % and drives the noise.  Returns a dict with
    the objects, the poses, labels and the synthesis summary (``ground_truth.json``).
    """
    from ..tracking.render import FastRenderer

    scene = scene or bpy.context.scene
    skeleton = default_skeleton()
    rng = np.random.default_rng(seed)
    lengths = skeleton.default_lengths * rng.uniform(0.95, 1.05)
    poses, labels = sequence(skeleton, segments, fps=fps, rng=rng, bone_lengths=lengths)
    body_mesh = default_body_mesh(skeleton, lengths)
    rig = default_ring(n=n_cameras, radius=3.5, height=1.4, target=(0, 0, 0.9), width=width, height_px=height)
    own_renderer = renderer is None
    renderer = renderer or FastRenderer()
    try:
        summary = synthesise(out_dir, poses, skeleton, body_mesh, rig, renderer, labels=labels, bone_lengths=lengths,
                             fps=fps, noise=noise or Noise(), seed=seed, progress=progress)
    finally:
        if own_renderer:
            renderer.release()
    made = assemble_scene(scene, out_dir, skeleton, lengths, body_mesh, poses, labels, rig, fps)
    return made | {"poses": poses, "labels": labels, "bone_lengths": lengths, "rig": rig, "summary": summary}


def assemble_scene(scene, footage_dir, skeleton, bone_lengths, body_mesh, poses, labels, rig, fps):
    """Armature with ``poses`` baked (action "ground truth", with a fake user), body mesh, cameras with their footage
    from ``footage_dir`` and one timeline marker per action; the scene's frame range and rate follow."""
    body = armature.create_armature(skeleton, bone_lengths, name="Articula Body", collection=scene.collection)
    body_object = mesh.create_body_object(body_mesh, body, collection=scene.collection)
    action = armature.bake_poses(body, poses, frame_start=1, action_name="ground truth")
    action.use_fake_user = True  # kept in the file when a track replaces it on the armature
    camera_objects = cameras.create_rig(scene, rig)
    clips = attach_footage(camera_objects, footage_dir)
    show_fit(body)
    markers = timeline.write_markers(scene, intervals_from_labels(labels), frame_start=1)
    commands.set_frame_range(scene, len(poses), fps)
    return {"armature": body, "mesh": body_object, "action": action, "cameras": camera_objects, "clips": clips,
            "markers": markers}
