"""Detector-driven tracking end to end: DD-HPF+ against HPF on fast arms, fallbacks, resume, the commands."""

import json

import numpy as np
import pytest

from addon.body.cameras import default_ring
from addon.body.procedural import sequence
from addon.body.skeleton import default_skeleton
from addon.tracking.detection import Detections
from addon.tracking.ik import effector_chain, effector_positions
from addon.tracking.render import CapsuleRenderer
from addon.tracking.presets import preset
from addon.tracking.track import summary, track

SKELETON = default_skeleton()
PARTS = ("head", "lhand", "rhand")
FRAMES = 8


class TruthDetector:
    """Candidates at the true head and hands (1 cm noise), none on ``blind`` frames, plus ``extra`` points."""

    parts = PARTS

    def __init__(self, rig, parts, blind=(), extra=None, seed=0):
        self.rig, self.parts_xyz, self.blind, self.extra = rig, parts, set(blind), extra
        self.rng = np.random.default_rng(seed)
        self.settings = ("truth", seed, tuple(sorted(self.blind)))

    def detect(self, t, silhouettes, joints, skeleton, bone_lengths):
        if t in self.blind:
            return Detections(np.zeros((0, 3)))
        found = self.parts_xyz[t] + np.random.default_rng([t, 7]).normal(0, 0.01, self.parts_xyz[t].shape)
        return Detections(found if self.extra is None else np.concatenate([found, self.extra[t]]))


@pytest.fixture(scope="module")
def scene():
    rig = default_ring(4, width=160, height_px=120)
    truth = sequence(SKELETON, [("clap", FRAMES)], speed=2.0)[0]
    renderer = CapsuleRenderer(SKELETON, rig)
    silhouettes = renderer(truth, SKELETON.default_lengths)
    chains = [effector_chain(SKELETON, p) for p in PARTS]
    ends = effector_positions(SKELETON, SKELETON.joint_positions(truth), chains)
    return rig, renderer, silhouettes, truth, chains, ends


def errors_mm(result, truth, chains):
    joints = SKELETON.joint_positions(truth)
    ends = effector_positions(SKELETON, result.joint_positions, chains)
    return (1000 * np.linalg.norm(result.joint_positions - joints, axis=-1).mean(),
            1000 * np.linalg.norm(ends - effector_positions(SKELETON, joints, chains), axis=-1).mean())


@pytest.mark.slow
def test_detections_bring_the_fast_arms_back(scene):
    rig, renderer, silhouettes, truth, chains, ends = scene
    detector = TruthDetector(rig, ends, blind=(5,))
    hpf = track(silhouettes, SKELETON, rig, renderer, truth[0], preset("HPF", SKELETON, 700), seed=3)
    dd = track(silhouettes, SKELETON, rig, renderer, truth[0], preset("DD-HPF+", SKELETON, 700), seed=3,
               detector=detector)
    (hpf_joints, hpf_ends), (dd_joints, dd_ends) = errors_mm(hpf, truth, chains), errors_mm(dd, truth, chains)
    assert dd_ends < 0.6 * hpf_ends and dd_joints < hpf_joints, (hpf_joints, hpf_ends, dd_joints, dd_ends)
    assert hpf.notes is None and dd.complete
    assert "no detections" in dd.notes[5] and "refinement: no detections (κ = 0)" in dd.notes[5]
    arms = [l for l, layer in enumerate(preset("DD-HPF+", SKELETON).layers) if "arm" in layer.name]
    shares = dd.ik_share[:, arms]
    assert np.all((shares[np.isfinite(shares)] >= 0.25) & (shares[np.isfinite(shares)] <= 0.75))
    assert np.isnan(dd.candidates[5]).all() and np.isfinite(dd.candidates[0, :3]).all()
    info = summary(dd, SKELETON)["detection"]
    assert info["frames_without_candidates"] == [5] and info["mean_candidates"] == pytest.approx(3 * 7 / 8)


@pytest.mark.slow
def test_bad_detections_fall_back_to_plain_hpf(scene):
    rig, renderer, silhouettes, truth, _, ends = scene
    far = ends[:, :1] + np.array([0.0, 0.0, 1.5])  # above the head: outside every silhouette
    detector = TruthDetector(rig, ends[:, :1] + [0.0, -3.0, 0.0], extra=far)  # the "head" 3 m away: no gate holds it
    result = track(silhouettes[:3], SKELETON, rig, renderer, truth[0], preset("DD-HPF", SKELETON, 350), seed=1,
                   detector=detector)
    for note in result.notes:
        assert "1 detections outside the silhouettes ignored" in note
        assert "upper right arm: rhand: no detection inside its gate (plain HPF)" in note
    assert np.isnan(result.ik_share).all()
    # a right-hand detection at the left knee: inside the silhouettes, taken through a wide gate, out of reach
    knee = SKELETON.joint_positions(truth)[:, SKELETON.joint_index["lknee"]][:, None]
    detector = TruthDetector(rig, np.concatenate([ends[:, :2], knee], axis=1))
    result = track(silhouettes[:2], SKELETON, rig, renderer, truth[0], preset("DD-HPF", SKELETON, 350), seed=1,
                   detector=detector, gates={"rhand": 2.0})
    assert all("upper right arm: rhand: target out of reach (plain HPF)" in note for note in result.notes)
    assert np.isfinite(result.ik_share[:, 4]).all()  # the left arm still gets its IK particles


@pytest.mark.slow
def test_resume_with_detections_matches_an_uninterrupted_run(scene, tmp_path):
    rig, renderer, silhouettes, truth, _, ends = scene
    config = preset("DD-HPF+5+1", SKELETON, 400)
    args = (silhouettes[:5], SKELETON, rig, renderer, truth[0], config)
    whole = track(*args, seed=2, detector=TruthDetector(rig, ends))
    checkpoint = tmp_path / "run.npz"
    seen = []
    first = track(*args, seed=2, detector=TruthDetector(rig, ends), checkpoint=checkpoint, checkpoint_every=2,
                  progress=lambda done, total, r: seen.append(done), should_stop=lambda: len(seen) == 3)
    assert first.frames == 3
    rest = track(*args, seed=2, detector=TruthDetector(rig, ends), checkpoint=checkpoint)
    np.testing.assert_array_equal(rest.poses, whole.poses)
    np.testing.assert_array_equal(rest.ik_share, whole.ik_share)
    assert rest.notes == whole.notes
    from addon.body.errors import InputError

    with pytest.raises(InputError, match="another run"):
        track(*args, seed=2, detector=TruthDetector(rig, ends, blind=(1,)), checkpoint=checkpoint)


@pytest.mark.slow
@pytest.mark.bpy
def test_headless_train_skin_and_dd_hpf_track(tmp_path, capsys):
    pytest.importorskip("bpy")
    from headless_runner.cli import main

    synth = tmp_path / "synth"
    assert main(["synth", "--out", str(synth), "--actions", "wave:3", "--cameras", "3", "--width", "320",
                 "--height", "240"]) == 0
    model = tmp_path / "skin.npz"
    assert main(["train-skin", "--out", str(model), "--synth", str(synth), "--every", "1"]) == 0
    out = tmp_path / "track"
    args = ["track", "--synth", str(synth), "--out", str(out), "--preset", "DD-HPF+", "--evaluations", "240",
            "--no-blend"]
    assert main(args) == 2
    assert "need a skin colour model" in capsys.readouterr().err
    assert main(args + ["--skin-model", str(model)]) == 0
    log = capsys.readouterr().out
    assert "part candidates" in log
    info = json.loads((out / "summary.json").read_text())["detection"]
    assert info["mean_candidates"] >= 2 and info["frames_without_candidates"] == []
    with np.load(out / "track.npz") as arrays:
        assert arrays["candidates"].shape == (3, 8, 3) and arrays["notes"].shape == (3,)
