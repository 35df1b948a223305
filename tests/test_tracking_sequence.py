"""End-to-end tracking on a synthetic 4-view walk with known ground truth (thesis §3.7)."""

import numpy as np
import pytest

from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.body.procedural import walk
from addon.body.skeleton import default_skeleton
from addon.tracking.likelihood import SilhouetteLikelihood
from addon.tracking.render import CapsuleRenderer
from addon.tracking.presets import preset
from addon.tracking.track import summary, track

FRAMES = 8


@pytest.fixture(scope="module")
def scene():
    skeleton = default_skeleton()
    rig = default_ring(4, width=160, height_px=120)
    subject = skeleton.default_lengths * 1.06  # a taller subject than the model's default
    truth = walk(skeleton, frames=FRAMES, fps=30, bone_lengths=subject)
    renderer = CapsuleRenderer(skeleton, rig)
    silhouettes = renderer(truth, subject)
    return skeleton, rig, renderer, silhouettes, truth, subject


def joint_error_mm(skeleton, result, truth, lengths):
    return 1000 * np.linalg.norm(result.joint_positions - skeleton.joint_positions(truth, lengths), axis=-1).mean()


@pytest.fixture(scope="module")
def hpf_run(scene):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    config = preset("HPF", skeleton, evaluations=700)
    return track(silhouettes, skeleton, rig, renderer, truth[0], config, estimate_lengths=True, seed=5)


@pytest.mark.slow
def test_hpf_tracks_the_walk_with_estimated_lengths(scene, hpf_run):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    result = hpf_run
    assert result.complete and result.observed.all()
    ratio = result.bone_lengths[1:] / skeleton.default_lengths[1:]
    assert abs(np.median(ratio) - 1.06) < 0.03
    error = joint_error_mm(skeleton, result, truth, subject)
    assert error < 80.0, error
    assert np.all((result.survival > 0.2) & (result.survival <= 1.0))
    assert np.all(result.evaluations == 700)
    assert 0 < result.spread_mm.mean() < 100
    info = summary(result, skeleton)
    assert info["frames"] == FRAMES and info["unobserved_frames"] == []


@pytest.mark.slow
@pytest.mark.parametrize("name", ["APF", "APF-AD"])
def test_apf_tracks_and_is_deterministic(scene, name):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    config = preset(name, skeleton, evaluations=700)
    a = track(silhouettes[:4], skeleton, rig, renderer, truth[0], config, bone_lengths=subject, seed=2)
    b = track(silhouettes[:4], skeleton, rig, renderer, truth[0], config, bone_lengths=subject, seed=2)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert joint_error_mm(skeleton, a, truth[:4], subject) < 150.0  # seeds 0–3 gave APF 66–113 mm
    # β adapted to the target survival rate (eq. 3.17); above it only where β reached its cap of 1
    assert np.all(a.survival >= 0.49) and np.median(a.survival) == pytest.approx(0.5, abs=0.01)
    assert np.all(a.survival[a.betas < 1.0] <= 0.51)


@pytest.mark.slow
def test_resume_matches_an_uninterrupted_run(scene, tmp_path):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    config = preset("APO-HPF", skeleton, evaluations=400)
    args = (silhouettes[:5], skeleton, rig, renderer, truth[0], config)
    whole = track(*args, bone_lengths=subject, seed=1)
    checkpoint = tmp_path / "run.npz"
    seen = []
    first = track(*args, bone_lengths=subject, seed=1, checkpoint=checkpoint, checkpoint_every=2,
                  progress=lambda done, total, r: seen.append(done), should_stop=lambda: len(seen) == 3)
    assert not first.complete and first.frames == 3
    rest = track(*args, bone_lengths=subject, seed=1, checkpoint=checkpoint)
    assert rest.complete
    np.testing.assert_array_equal(rest.poses, whole.poses)
    np.testing.assert_array_equal(rest.spread_mm, whole.spread_mm)
    with pytest.raises(InputError, match="another run"):
        track(*args, bone_lengths=subject, seed=2, checkpoint=checkpoint)


@pytest.mark.slow
def test_empty_silhouette_frame_is_flagged_and_tracking_continues(scene):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    broken = silhouettes[:4].copy()
    broken[2] = False
    config = preset("HPF", skeleton, evaluations=400)
    result = track(broken, skeleton, rig, renderer, truth[0], config, bone_lengths=subject, seed=0)
    assert result.observed.tolist() == [True, True, False, True]
    assert result.evaluations[2] == 0
    assert joint_error_mm(skeleton, result, truth[:4], subject) < 90.0


def test_bad_input(scene):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    config = preset("HPF", skeleton, evaluations=100)
    with pytest.raises(InputError, match="expected 4 silhouettes"):
        SilhouetteLikelihood(silhouettes[0, :3], skeleton, subject, renderer, rig)
    outside = truth[0].copy()
    outside[skeleton.dof_index("lknee_rx")] = -1.0
    with pytest.raises(InputError, match="initial pose: outside the joint limits: lknee_rx"):
        track(silhouettes, skeleton, rig, renderer, outside, config)
    nan = silhouettes[:2].astype(float)
    nan[1, 0, 0, 0] = np.nan
    with pytest.raises(InputError, match="silhouettes, frame 1: contains NaN"):
        track(nan, skeleton, rig, renderer, truth[0], config)


@pytest.mark.slow
def test_local_optimisation_refines_the_hierarchical_estimate(scene):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    # a local search's result follows the BLAS kernel of the machine (one seed: 29–41 mm on three kernels), and
    # over seeds 0–9 the gain was 2–45 mm: so the claim is over seeds, never worse and better on average
    errors = {name: [] for name in ("HPF", "HPF+LocalOpt")}
    for seed in (0, 1, 2):
        for name in errors:
            config = preset(name, skeleton, evaluations=500)
            result = track(silhouettes[:4], skeleton, rig, renderer, truth[0], config, bone_lengths=subject, seed=seed)
            errors[name].append(joint_error_mm(skeleton, result, truth[:4], subject))
    gains = np.subtract(errors["HPF"], errors["HPF+LocalOpt"])
    assert np.all(gains > -2.0) and gains.mean() > 5.0, errors


@pytest.mark.slow
def test_mesh_backend_tracks_through_the_render_interface(scene):
    pytest.importorskip("moderngl")
    from addon.body.body_mesh import default_body_mesh
    from addon.tracking.render import mesh_renderer
    from addon.tracking.render import FastRenderer

    skeleton, rig, renderer, silhouettes, truth, subject = scene
    backend = FastRenderer()
    try:
        mesh = mesh_renderer(default_body_mesh(skeleton), skeleton, rig, backend)
        observed = mesh(truth[:2], subject)
        config = preset("APO-HPF", skeleton, evaluations=480)  # measured: 36–61 mm over seeds 0–7 (160: 55–103)
        result = track(observed, skeleton, rig, mesh, truth[0], config, bone_lengths=subject, seed=0)
    finally:
        backend.release()
    assert result.complete and joint_error_mm(skeleton, result, truth[:2], subject) < 80.0


def test_no_recorded_joint_is_under_the_floor(scene):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    config = preset("HPF", skeleton, evaluations=300)
    run = {"bone_lengths": subject, "seed": 1}
    free = track(silhouettes[:3], skeleton, rig, renderer, truth[0], config, **run)
    floor = free.joint_positions[..., 2].min() + 0.03  # the silhouettes hold the lowest joint 3 cm under it
    floored = track(silhouettes[:3], skeleton, rig, renderer, truth[0], config, likelihood_options={"floor": floor},
                    **run)
    lowest = floored.joint_positions[..., 2].min(axis=-1)
    assert np.all(lowest >= floor - 1e-9) and np.any(lowest < floor + 0.01)  # on the floor, not lifted above it
    assert np.allclose(floored.joint_positions, skeleton.joint_positions(floored.poses, subject))


def test_frame_0_keeps_the_first_pose_when_it_explains_the_frame_better(scene):
    skeleton, rig, renderer, silhouettes, truth, subject = scene
    still = np.repeat(silhouettes[:1], 3, axis=0)  # the subject standing still at the first pose, exactly known
    result = track(still, skeleton, rig, renderer, truth[0], preset("HPF", skeleton, evaluations=150),
                   bone_lengths=subject, seed=2)
    costs = [SilhouetteLikelihood(frame, skeleton, subject, renderer, rig) for frame in still]
    # a 150-evaluation filter does not find a better pose than the exact one: frame 0 keeps it
    assert result.held[0] and not result.held[1:].any() and summary(result, skeleton)["held_frames"] == [0]
    np.testing.assert_allclose(result.poses[0], truth[0])
    for t in range(len(still)):  # the fit is the recorded pose's
        assert result.fit[t] == pytest.approx(costs[t].cost(result.poses[t:t + 1], costs[t].region(
            None, result.poses[t], True))[0])
    assert costs[1].cost(result.poses[1:2])[0] > 0  # the later frames are the filter's own estimates
