"""The first pose from the silhouettes alone (visual hull, standing hypotheses, filter refinement), and
``track`` without any first pose given."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from addon.body.calibration_io import read_calibration
from addon.body.skeleton import default_skeleton
from addon.tracking.first_pose import estimate_first_pose, standing_height, standing_poses
from addon.tracking.observations import silhouette_views
from addon.tracking.presets import preset
from addon.tracking.render import CapsuleRenderer
from addon.tracking.synth import read_ground_truth
from headless_runner.cli import main

SKELETON = default_skeleton()


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A 6-frame walk of a subject 5 % taller than the default body, 4 cameras at 320×240."""
    folder = tmp_path_factory.mktemp("first_pose") / "take"
    assert main(["synth", "--out", str(folder), "--actions", "walk:6", "--cameras", "4", "--width", "320",
                 "--height", "240", "--seed", "5", "--scale", "1.05"]) == 0
    return folder, read_calibration(next(folder.glob("calibration.*"))), read_ground_truth(folder)


def test_standing_hypotheses_stand_where_asked_and_turn():
    lengths = SKELETON.default_lengths * 1.1
    poses = standing_poses(SKELETON, lengths, (0.5, -0.3), 0.1)
    joints = SKELETON.joint_positions(poses, lengths)
    np.testing.assert_allclose(joints[:, 0, :2], np.tile([0.5, -0.3], (len(poses), 1)), atol=1e-9)
    feet = [SKELETON.joint_index[n] for n in ("lankle", "ltoe", "rankle", "rtoe")]
    np.testing.assert_allclose(joints[:, feet, 2].min(axis=1), 0.14, atol=1e-9)  # floor + foot clearance
    assert standing_height(SKELETON, lengths) == pytest.approx(1.1 * standing_height(SKELETON, SKELETON.default_lengths))


@pytest.mark.slow
def test_the_first_pose_is_found_from_the_silhouettes(take):
    folder, rig, truth = take
    found = estimate_first_pose(silhouette_views(folder, rig)[0], rig, SKELETON, CapsuleRenderer(SKELETON, rig),
                                preset("HPF", SKELETON, evaluations=2500))
    joints = SKELETON.joint_positions(found.pose[None], found.bone_lengths)[0]
    errors = np.linalg.norm(joints - truth.joint_positions[0], axis=-1)
    assert errors[0] < 0.05  # the pelvis
    assert errors.mean() < 0.08  # measured 41 mm; the true pose's own track starts at 32 mm
    facing = Rotation.from_rotvec(found.pose[3:6]).apply([0, -1, 0])
    true_facing = Rotation.from_rotvec(truth.poses[0, 3:6]).apply([0, -1, 0])
    assert facing @ true_facing > np.cos(np.deg2rad(40))  # not turned round: front and back told apart
    assert found.summary["people_found"] == 1 and 1.7 < found.summary["height_m"] < 2.0


@pytest.mark.slow
@pytest.mark.bpy
def test_track_without_a_first_pose_estimates_it_and_says_how(take, tmp_path, capsys):
    folder, rig, truth = take
    out = tmp_path / "auto"
    assert main(["track", "--silhouettes", str(folder), "--calibration", str(next(folder.glob("calibration.*"))),
                 "--preset", "HPF", "--evaluations", "600", "--frames", "3", "--no-blend", "--out", str(out)]) == 0
    assert "no first pose given: estimating it from the visual hull" in capsys.readouterr().out
    summary = json.loads((out / "first_pose.json").read_text())
    assert summary["people_found"] == 1 and len(summary["pose"]) == SKELETON.n_dofs
    stated = json.loads((out / "summary.json").read_text())["first_pose"]  # the run's summary says how too
    assert stated["people_found"] == 1 and stated["heading_deg"] == summary["heading_deg"] and "pose" not in stated
    with np.load(out / "track.npz") as result:
        np.testing.assert_allclose(result["bone_lengths"], summary["bone_lengths"])
        assert np.linalg.norm(result["joint_positions"] - truth.joint_positions[:3], axis=-1).mean() < 0.12
    with pytest.raises(SystemExit):
        main(["track", "--silhouettes", str(folder), "--person", "north", "--out", str(tmp_path / "bad")])
    assert "expected X,Y in metres" in capsys.readouterr().err
