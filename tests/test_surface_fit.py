"""The tracker's mesh surface fitted to another body's silhouettes at a known pose (issue 18, item 2)."""

import json

import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh, tracking_body_mesh
from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton
from addon.body.skinning import skin
from addon.tracking.shape import WIDTH_NAMES
from addon.tracking.surface_fit import fit_surface, model_mask, surface_mesh

# another body than the tracker's: the finer default mesh, broader arms and chest, slimmer legs
SUBJECT = {"torso width": 1.15, "torso depth": 0.9, "head": 1.1, "upper arms": 1.3, "forearms": 1.25,
           "thighs": 0.8, "shins": 0.85}


def masks(mesh, skeleton, lengths, poses, rig):
    """K×C×H×W silhouettes of a mesh baked at ``lengths`` (rest fit the identity), posed."""
    posed = skin(mesh, skeleton, skeleton.forward_kinematics(poses, lengths).bone_transforms)
    return np.array([[model_mask(camera, vertices, mesh.triangles) for camera in rig] for vertices in posed])


def iou(a, b):
    return float(np.mean((a & b).sum(axis=(-2, -1)) / np.maximum((a | b).sum(axis=(-2, -1)), 1)))


@pytest.fixture(scope="module")
def scene():
    skeleton = default_skeleton()
    lengths = skeleton.default_lengths
    rig = default_ring(4, width=320, height_px=240)
    walking = walk(skeleton, frames=12, fps=30)
    first, later = walking[[2]], walking[[6, 10]]  # fitted on one frame, judged on others
    widths = np.array([SUBJECT.get(name, 1.0) for name in WIDTH_NAMES])
    subject = surface_mesh(default_body_mesh(skeleton), skeleton, lengths, widths=widths)
    return skeleton, lengths, rig, first, later, subject


def test_the_surface_takes_up_another_body(scene):
    skeleton, lengths, rig, first, later, subject = scene
    model = tracking_body_mesh(skeleton)
    observed, held_out = masks(subject, skeleton, lengths, first, rig), masks(subject, skeleton, lengths, later, rig)
    offsets, matches = fit_surface(model, skeleton, lengths, first, observed, rig)
    fitted = surface_mesh(model, skeleton, lengths, offsets)
    base = surface_mesh(model, skeleton, lengths)
    assert np.all(matches > 30), matches
    # the gap to a perfect outline closes by 46 % on the fitted frame (0.887 → 0.939) and by 23 % on
    # frames it was not fitted to (0.882 → 0.909), where the arms hang against the torso
    for poses, silhouettes, share in ((first, observed, 0.4), (later, held_out, 0.2)):
        before, after = iou(masks(base, skeleton, lengths, poses, rig), silhouettes), \
            iou(masks(fitted, skeleton, lengths, poses, rig), silhouettes)
        assert after - before >= share * (1.0 - before), (before, after)
    # the broader arms move out, the slimmer thighs in
    arm = model.weights[:, model.bone_names.index("lshoulder")] > 0.999
    thigh = model.weights[:, model.bone_names.index("lhip")] > 0.999
    assert np.median(offsets[arm]) > 0.004 and np.median(offsets[thigh]) < -0.004, \
        (np.median(offsets[arm]), np.median(offsets[thigh]))


def test_the_model_own_silhouettes_leave_it_as_it_is(scene):
    skeleton, lengths, rig, first, later, _ = scene
    model = tracking_body_mesh(skeleton)
    base = surface_mesh(model, skeleton, lengths)
    offsets, _ = fit_surface(model, skeleton, lengths, first, masks(base, skeleton, lengths, first, rig), rig)
    pixel = np.linalg.norm(rig[0].center - skeleton.joint_positions(first)[0, 0]) / rig[0].K[0, 0]  # metres
    assert np.abs(offsets).mean() < 0.5 * pixel, (np.abs(offsets).mean(), pixel)  # within the outlines' quantisation
    fitted = surface_mesh(model, skeleton, lengths, offsets)
    assert iou(masks(fitted, skeleton, lengths, later, rig), masks(base, skeleton, lengths, later, rig)) > 0.95


def test_bad_silhouettes_and_offsets_are_refused(scene):
    skeleton, lengths, rig, first, _, _ = scene
    model = tracking_body_mesh(skeleton)
    with pytest.raises(InputError, match="silhouettes"):
        fit_surface(model, skeleton, lengths, first, np.zeros((1, 3, 240, 320), bool), rig)
    with pytest.raises(InputError, match="surface offsets"):
        surface_mesh(model, skeleton, lengths, np.zeros(5))


@pytest.mark.slow
def test_track_with_estimate_shape_fits_and_draws_the_surface(scene):
    pytest.importorskip("moderngl")
    from addon.tracking.likelihood import SilhouetteLikelihood
    from addon.tracking.presets import preset
    from addon.tracking.render import FastRenderer, mesh_renderer
    from addon.tracking.track import summary, track

    skeleton, lengths, rig, first, later, subject = scene
    poses = np.concatenate([first, later])
    observed = masks(subject, skeleton, lengths, poses, rig)
    backend = FastRenderer()
    try:
        renderer = mesh_renderer(tracking_body_mesh(skeleton), skeleton, rig, backend)
        result = track(observed, skeleton, rig, renderer, poses[0], preset("HPF", skeleton, 200), seed=1,
                       estimate_shape=True)
        fitted = renderer.with_surface(result.bone_lengths, result.surface)
        costs = [SilhouetteLikelihood(s, skeleton, lengths, fitted, rig).cost(pose[None])[0]
                 for s, pose in zip(observed, result.poses)]
        plain, shaped = (SilhouetteLikelihood(observed[0], skeleton, lengths, drawn, rig).cost(poses[:1])[0]
                         for drawn in (renderer, fitted))
    finally:
        backend.release()
    assert result.widths is None and result.surface.shape == (tracking_body_mesh(skeleton).n_vertices,)
    np.testing.assert_allclose(result.fit, costs)  # every frame was fitted with the fitted surface
    assert shaped < 0.8 * plain, (shaped, plain)  # at the first pose the fitted body explains more
    assert set(summary(result, skeleton)["surface_offsets_mm"]) == {"mean_abs", "max_abs", "outward_share"}
    np.testing.assert_array_equal(result.arrays()["surface"], result.surface)


@pytest.mark.slow
def test_track_estimate_shape_with_the_mesh_writes_the_fitted_body(tmp_path, runner):
    pytest.importorskip("moderngl")
    from addon.body.tracker_body import load_tracker_body

    take, out = tmp_path / "take", tmp_path / "tracked"
    runner("synth", "--out", take, "--actions", "walk:2", "--cameras", "3", "--width", "160", "--height", "120",
           check=True)
    done = runner("track", "--synth", take, "--frames", "2", "--preset", "HPF", "--evaluations", "70", "--no-blend",
                  "--no-recovery", "--renderer", "fast", "--estimate-shape", "--out", out, check=True, timeout=300)
    arrays = np.load(out / "track.npz")
    _, lengths, mesh = load_tracker_body(out / "body.npz")
    assert "the fitted body" in done.stdout + done.stderr
    assert mesh.n_vertices == len(arrays["surface"]) and np.allclose(lengths, arrays["bone_lengths"])
    summary = json.loads((out / "summary.json").read_text())
    assert 0 < summary["surface_offsets_mm"]["mean_abs"] <= summary["surface_offsets_mm"]["max_abs"] <= 120
    again = tmp_path / "again"  # the written body tracks the next take as the user's own character would
    runner("track", "--synth", take, "--frames", "1", "--preset", "HPF", "--evaluations", "70", "--no-blend",
           "--no-recovery", "--renderer", "fast", "--body", out / "body.npz", "--out", again, check=True, timeout=300)
    assert (again / "track.npz").exists()
