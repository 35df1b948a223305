"""Upper-body tracking with one depth camera (App. B): layers, online initialisation, anthropometry,
short synthetic clips, empty frames, bad input."""

import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh
from addon.body.cameras import CameraRig
from addon.body.errors import InputError
from addon.body.procedural import scaled_lengths
from addon.body.skeleton import default_skeleton
from addon.tracking.depth import depth_files, read_depth
from addon.tracking.synth import (
    DepthNoise,
    read_ground_truth,
    synthesise_depth,
    upper_body_camera,
    upper_body_take,
)
from addon.tracking.presets import upper_body_config
from addon.tracking.upper_body import (
    UPPER_BODY_JOINTS,
    DepthSequence,
    track_upper_body,
    upper_body_mesh,
)

SKELETON = default_skeleton()
CAMERA = upper_body_camera(160, 120)
RIG = CameraRig([CAMERA])
JOINTS = [SKELETON.joint_index[j] for j in UPPER_BODY_JOINTS]
SMALL = (60, 50, 50)  # particles per layer: enough for slow clips, quick in tests


@pytest.fixture(scope="module")
def backend():
    from addon.tracking.render import FastRenderer

    try:
        renderer = FastRenderer()
    except InputError as exc:
        pytest.skip(str(exc))
    yield renderer
    renderer.release()


def clip(backend, folder, segments, scale=1.0, noise=None, seed=0):
    """Synthesise a take of ``segments`` into ``folder``; returns (frames, background, ground truth)."""
    lengths = scaled_lengths(SKELETON, scale)
    poses, labels = upper_body_take(SKELETON, segments, rng=np.random.default_rng(seed), bone_lengths=lengths)
    synthesise_depth(folder, poses, SKELETON, default_body_mesh(SKELETON, lengths), CAMERA, backend, labels=labels,
                     bone_lengths=lengths, noise=noise or DepthNoise(), seed=seed)
    return (DepthSequence(depth_files(folder / "depth"), CAMERA), read_depth(folder / "background_depth.png", CAMERA),
            read_ground_truth(folder))


def errors_mm(result, truth, frames=slice(None)):
    return 1000 * np.linalg.norm(result.track.joint_positions[frames][:, JOINTS]
                                 - truth.joint_positions[frames][:, JOINTS], axis=-1).mean(axis=1)


def test_three_layers_torso_right_arm_left_arm():
    config = upper_body_config(SKELETON)
    assert [layer.name for layer in config.layers] == ["torso", "right arm", "left arm"]
    torso, right, left = (set(layer.dofs) for layer in config.layers)
    assert set(range(6)) <= torso and set(SKELETON.joint_dofs("rshoulder")) <= right
    assert set(SKELETON.joint_dofs("lelbow")) <= left and not (right & left)
    assert torso | right | left == set(range(SKELETON.n_dofs))
    legs = [d for j in ("lhip", "rknee", "lankle") for d in SKELETON.joint_dofs(j)]
    assert np.all(config.sigma[legs] == 0)  # not tracked
    with pytest.raises(InputError, match="particle"):
        upper_body_config(SKELETON, (10, 10))


@pytest.mark.slow
def test_online_initialisation_and_tracking_of_a_wave(backend, tmp_path):
    frames, background, truth = clip(backend, tmp_path, [("arm_circles", 3), ("wave", 8)])
    result = track_upper_body(frames, RIG, SKELETON, upper_body_mesh(SKELETON), backend, particles=SMALL,
                              background=background, estimate_lengths=False)
    assert result.init_frame == 0 and result.init_cost < 0.2
    error = errors_mm(result, truth)
    assert error[0] < 50  # the fork frame: IK to head and hands, then one filter step
    assert error.mean() < 45, error.round()
    assert np.isfinite(result.detections[:, 1:, 0]).mean() > 0.8  # both hands found on most frames
    assert np.isfinite(result.ik_weight).any()
    assert result.track.observed.all()


@pytest.mark.slow
def test_empty_frames_keep_the_prediction_and_are_flagged(backend, tmp_path):
    frames, background, truth = clip(backend, tmp_path, [("clap", 8)])
    depth = [frames[t] for t in range(len(frames))]
    depth[3] = np.full_like(depth[3], np.nan)  # the sensor gave nothing
    depth[4] = np.zeros_like(depth[4])  # or zeros
    result = track_upper_body(depth, RIG, SKELETON, upper_body_mesh(SKELETON), backend, initial_pose=truth.poses[0],
                              particles=SMALL, background=background, estimate_lengths=False)
    assert result.track.observed.tolist() == [True, True, True, False, False, True, True, True]
    assert result.summary()["empty_frames"] == [3, 4]
    assert errors_mm(result, truth)[[0, 1, 2, 5, 6, 7]].mean() < 45


@pytest.mark.slow
def test_anthropometric_initialisation_scales_shoulders_and_arms(backend, tmp_path):
    frames, background, truth = clip(backend, tmp_path, [("rest", 9)], scale=1.1)
    result = track_upper_body(frames, RIG, SKELETON, upper_body_mesh(SKELETON), backend, initial_pose=truth.poses[0],
                              particles=SMALL, background=background, estimate_lengths=True)
    assert result.anthropometry["applied"]
    index = SKELETON.joint_index
    arm = [index[j] for j in ("lelbow", "lwrist", "lhand")]
    reach = [lengths[arm].sum() for lengths in (result.track.bone_lengths, truth.bone_lengths, SKELETON.default_lengths)]
    lateral = [abs(SKELETON.rest_directions[index["lshoulder"], 0]) * lengths[index["lshoulder"]]
               for lengths in (result.track.bone_lengths, truth.bone_lengths, SKELETON.default_lengths)]
    # measured: the shoulders come within 5 mm of the truth (18 mm off at the default size), the arms a
    # third of the way (the reach is taken from the default-size torso's shoulder, 5 cm low)
    for estimated, true, default in (lateral, reach):
        assert abs(estimated - true) < 0.75 * abs(default - true), (estimated, true, default)
    assert abs(lateral[0] - lateral[1]) < 0.01


def test_bad_input_is_named(backend, tmp_path):
    two = CameraRig([CAMERA, upper_body_camera(160, 120, name="other")])
    with pytest.raises(InputError, match="one depth camera.*2"):
        track_upper_body([np.zeros((120, 160))], two, SKELETON, upper_body_mesh(SKELETON), backend)
    with pytest.raises(InputError, match="frame 0.*160×120"):
        track_upper_body([np.zeros((60, 80))], RIG, SKELETON, upper_body_mesh(SKELETON), backend)
    frames, background, _ = clip(backend, tmp_path, [("rest", 2)])  # hands hang: never the fork
    with pytest.raises(InputError, match="initial pose"):
        track_upper_body(frames, RIG, SKELETON, upper_body_mesh(SKELETON), backend, particles=SMALL,
                         background=background)
