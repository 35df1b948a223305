"""The subject's shape (issue 18, item 2): width factors drawn by both renderers and estimated from silhouettes (§3.7)."""

import json

import numpy as np
import pytest

from addon.body.body_mesh import tracking_body_mesh
from addon.body.cameras import Camera, CameraRig, default_ring
from addon.body.errors import InputError
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton
from addon.tracking.likelihood import SilhouetteLikelihood
from addon.tracking.presets import preset
from addon.tracking.render import CapsuleRenderer, posed_vertices
from addon.tracking.shape import WIDTH_NAMES, estimate_shape
from addon.tracking.track import summary, track

# a subject broader in the arms and chest, slimmer in the legs than the default body
SUBJECT = {"torso width": 1.15, "torso depth": 0.9, "head": 1.1, "upper arms": 1.3, "forearms": 1.25,
           "thighs": 0.8, "shins": 0.85}


def width_factors(named):
    """Width factors (W,) from a name → factor dict (1 for the rest)."""
    return np.array([named.get(name, 1.0) for name in WIDTH_NAMES])


def standing(skeleton, frames=1):
    poses = np.zeros((frames, skeleton.n_dofs))
    poses[:, 2] = 0.95
    return skeleton.clip_to_limits(poses)


@pytest.fixture(scope="module")
def subject_take():
    """The subject standing with its arms out (the rest T-pose) and two walking frames (arms down, where the
    upper arms hide against the torso), drawn by the capsule renderer at its widths, 4 views at 320×240."""
    skeleton = default_skeleton()
    rig = default_ring(4, width=320, height_px=240)
    walking = walk(skeleton, frames=12, fps=30)[[4, 8]]
    poses = np.concatenate([walking[:1], walking])
    poses[0, 6:] = standing(skeleton)[0, 6:]
    truth = width_factors(SUBJECT)
    silhouettes = CapsuleRenderer(skeleton, rig).with_widths(truth)(poses, skeleton.default_lengths)
    return skeleton, rig, poses, silhouettes, truth


def test_factor_one_draws_the_default_body():
    skeleton = default_skeleton()
    rig = default_ring(4, width=160, height_px=120)
    poses = walk(skeleton, frames=3, fps=30)
    capsules = CapsuleRenderer(skeleton, rig)
    ones = np.ones(len(WIDTH_NAMES))
    assert np.array_equal(capsules(poses, skeleton.default_lengths),
                          capsules.with_widths(ones)(poses, skeleton.default_lengths))
    mesh = tracking_body_mesh(skeleton)
    np.testing.assert_array_equal(posed_vertices(poses, None, mesh, skeleton),
                                  posed_vertices(poses, None, mesh, skeleton, widths=ones))


def test_a_limb_factor_widens_its_bones_radially():
    skeleton = default_skeleton()
    mesh = tracking_body_mesh(skeleton)
    pose = standing(skeleton)
    before = posed_vertices(pose, None, mesh, skeleton)[0].astype(float)
    after = posed_vertices(pose, None, mesh, skeleton, widths=width_factors({"upper arms": 1.2}))[0].astype(float)
    joints = skeleton.joint_positions(pose)[0]
    head, tail = joints[skeleton.joint_index["lshoulder"]], joints[skeleton.joint_index["lelbow"]]
    axis = (tail - head) / np.linalg.norm(tail - head)
    arm = mesh.weights[:, mesh.bone_names.index("lshoulder")] > 0.999
    along_before, along_after = (before[arm] - head) @ axis, (after[arm] - head) @ axis
    radial_before = np.linalg.norm(before[arm] - head - np.outer(along_before, axis), axis=1)
    radial_after = np.linalg.norm(after[arm] - head - np.outer(along_after, axis), axis=1)
    assert arm.sum() > 10
    np.testing.assert_allclose(along_after, along_before, atol=1e-5)  # metres: along the bone, unchanged
    np.testing.assert_allclose(radial_after, 1.2 * radial_before, rtol=1e-4, atol=1e-6)
    shin = mesh.weights[:, mesh.bone_names.index("lknee")] > 0.999
    np.testing.assert_allclose(after[shin], before[shin], atol=1e-6)  # another group's bones stay


def test_torso_width_and_depth_show_in_the_views_facing_them():
    skeleton = default_skeleton()
    front = Camera.look_at("front", (0.0, -3.5, 0.9), (0.0, 0.0, 0.9), width=320, height=240)
    side = Camera.look_at("side", (3.5, 0.0, 0.9), (0.0, 0.0, 0.9), width=320, height=240)
    capsules = CapsuleRenderer(skeleton, CameraRig([front, side]))
    pose = standing(skeleton)
    area = capsules(pose, skeleton.default_lengths)[0].sum(axis=(1, 2))
    wide = capsules.with_widths(width_factors({"torso width": 1.3}))(pose, skeleton.default_lengths)[0].sum(axis=(1, 2))
    deep = capsules.with_widths(width_factors({"torso depth": 1.3}))(pose, skeleton.default_lengths)[0].sum(axis=(1, 2))
    assert wide[0] / area[0] > 1.05 and abs(wide[1] / area[1] - 1) < 0.01, (area, wide)  # seen from the front
    assert deep[1] / area[1] > 1.05 and abs(deep[0] / area[0] - 1) < 0.01, (area, deep)  # seen from the side


def test_bad_widths_and_renderers_without_widths_are_refused(subject_take):
    skeleton, rig, poses, silhouettes, _ = subject_take
    with pytest.raises(InputError, match="7 positive width factors"):
        CapsuleRenderer(skeleton, rig).with_widths(np.ones(3))
    with pytest.raises(InputError, match="positive"):
        CapsuleRenderer(skeleton, rig).with_widths(-np.ones(len(WIDTH_NAMES)))

    class Plain:  # a renderer of the protocol that cannot draw other widths
        chunk = 8

        def xor_counts(self, poses, bone_lengths, boxes, observed, kinematics=None):
            return np.zeros((len(poses), len(observed)))

    likelihood = SilhouetteLikelihood(silhouettes[0], skeleton, skeleton.default_lengths, Plain(), rig)
    with pytest.raises(InputError, match="cannot draw other widths"):
        estimate_shape(skeleton, poses[:1], [likelihood], np.random.default_rng(0), Plain(), lambda k, r: likelihood)


def _estimate(skeleton, rig, poses, silhouettes, seed, particles=200, layers=8):
    renderer = CapsuleRenderer(skeleton, rig)

    def frame(k, drawn):
        return SilhouetteLikelihood(silhouettes[k], skeleton, skeleton.default_lengths, drawn, rig)

    likelihoods = [frame(k, renderer) for k in range(len(poses))]
    shape = estimate_shape(skeleton, poses, likelihoods, np.random.default_rng(seed), renderer, frame,
                           lengths=False, particles=particles, layers=layers)
    return shape, likelihoods, renderer


def test_the_estimate_depends_only_on_the_seed(subject_take):
    skeleton, rig, poses, silhouettes, _ = subject_take
    first = _estimate(skeleton, rig, poses[:1], silhouettes[:1], 3, particles=30, layers=2)[0]
    again = _estimate(skeleton, rig, poses[:1], silhouettes[:1], 3, particles=30, layers=2)[0]
    np.testing.assert_array_equal(first.widths, again.widths)
    np.testing.assert_array_equal(first.bone_lengths, skeleton.default_lengths)  # lengths kept when not asked


@pytest.mark.slow
def test_widths_are_recovered_from_several_frames(subject_take):
    skeleton, rig, poses, silhouettes, truth = subject_take
    shape, likelihoods, renderer = _estimate(skeleton, rig, poses, silhouettes, 0)
    error = np.abs(shape.widths - truth)
    assert error.max() < 0.1, dict(zip(WIDTH_NAMES, shape.widths.round(3)))  # the default body: up to 0.3 off
    default = np.mean([lk.cost(pose[None])[0] for lk, pose in zip(likelihoods, poses)])
    fitted = np.mean([SilhouetteLikelihood(s, skeleton, skeleton.default_lengths, renderer.with_widths(shape.widths),
                                           rig).cost(pose[None])[0] for s, pose in zip(silhouettes, poses)])
    assert fitted < 0.5 * default, (default, fitted)


@pytest.mark.slow
def test_track_with_estimate_shape_records_and_uses_the_widths(subject_take):
    skeleton, rig, _, _, truth = subject_take
    poses = walk(skeleton, frames=3, fps=30)
    silhouettes = CapsuleRenderer(skeleton, rig).with_widths(truth)(poses, skeleton.default_lengths)
    config = preset("HPF", skeleton, 300)
    plain = track(silhouettes, skeleton, rig, CapsuleRenderer(skeleton, rig), poses[0], config, seed=1)
    shaped = track(silhouettes, skeleton, rig, CapsuleRenderer(skeleton, rig), poses[0], config, seed=1,
                   estimate_shape=True, shape_frames=2)
    assert plain.widths is None and "widths" not in summary(plain, skeleton)
    # closer to the subject than the default body, where the walk shows them (the upper arms hide against the torso)
    assert np.abs(shaped.widths - truth).mean() < 0.5 * np.abs(1.0 - truth).mean(), shaped.widths
    assert list(summary(shaped, skeleton)["widths"]) == list(WIDTH_NAMES)
    np.testing.assert_array_equal(shaped.arrays()["widths"], shaped.widths)
    widened = CapsuleRenderer(skeleton, rig).with_widths(shaped.widths)
    costs = [SilhouetteLikelihood(s, skeleton, skeleton.default_lengths, widened, rig).cost(pose[None])[0]
             for s, pose in zip(silhouettes, shaped.poses)]
    np.testing.assert_allclose(shaped.fit, costs)  # every frame was fitted with the widened body


def test_track_help_documents_estimate_shape(runner):
    done = runner("track", "--help", check=True)
    assert "--estimate-shape" in done.stdout and "widths" in done.stdout


@pytest.mark.slow
def test_track_estimate_shape_writes_the_widths(tmp_path, runner):
    take, out = tmp_path / "take", tmp_path / "tracked"
    runner("synth", "--out", take, "--actions", "walk:2", "--cameras", "3", "--width", "160", "--height", "120",
           check=True)
    runner("track", "--synth", take, "--frames", "2", "--preset", "HPF", "--evaluations", "70", "--no-blend",
           "--no-recovery", "--estimate-shape", "--out", out, check=True, timeout=300)
    widths = json.loads((out / "summary.json").read_text())["widths"]
    assert list(widths) == list(WIDTH_NAMES) and all(0.5 <= w <= 1.6 for w in widths.values())
    np.testing.assert_allclose(np.load(out / "track.npz")["widths"], list(widths.values()), atol=1e-4)
