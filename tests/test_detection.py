"""Detector-driven filtering pieces: IK particles, skin colour model, 3D part detection, assignment, filter hooks."""

import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh
from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.body.procedural import sequence
from addon.body.skeleton import default_skeleton
from addon.tracking.detection import (
    DetectionCostLikelihood,
    DetectionGuidance,
    Detections,
    FootageFrames,
    MultiViewPartDetector,
    assign,
    cluster_candidates,
    frame_guidance,
    inside_silhouettes,
    surface_points,
    visibility,
    visual_hull,
)
from addon.tracking.filter import FilterConfig, Layer, LayeredParticleFilter
from addon.tracking.ik import ChainIK, effector_chain, effector_positions
from addon.tracking.presets import load_config, preset
from addon.tracking.render import FastRenderer
from addon.tracking.skin_colour import (
    SkinColourModel,
    train_from_marked,
    train_from_synth,
)
from addon.tracking.synth import Noise, read_ground_truth, synthesise

SKELETON = default_skeleton()


def test_chain_structure_of_the_default_body():
    hand, head, foot = (effector_chain(SKELETON, n) for n in ("lhand", "head", "rfoot"))
    names = SKELETON.joint_names
    assert (names[hand.root], names[hand.hinge]) == ("lshoulder", "lelbow")
    assert (names[head.root], head.hinge) == ("neck", -1)
    assert (names[foot.root], names[foot.hinge]) == ("rhip", "rknee")
    with pytest.raises(InputError):
        effector_chain(SKELETON, "tail")


@pytest.mark.parametrize("name", ["lhand", "rhand", "lfoot"])
def test_ik_particles_reach_the_target_inside_the_limits(name):
    rng = np.random.default_rng(0)
    chain = effector_chain(SKELETON, name)
    ik = ChainIK(SKELETON, chain, SKELETON.default_lengths)
    truth = sequence(SKELETON, [("punch", 12), ("wave", 12)] if "hand" in name else [("kick", 24)], rng=rng)[0]
    targets = effector_positions(SKELETON, SKELETON.joint_positions(truth), [chain])[:, 0]
    start = np.repeat(truth, 20, axis=0)
    start[:, 6:] += rng.normal(0.0, 0.3, start[:, 6:].shape)  # the limbs far from the answer
    start = SKELETON.clip_to_limits(start)
    reached, errors = [], []
    for k in range(len(truth)):
        solved, ok = ik.solve(start[20 * k:20 * k + 20], targets[k], rng)
        reached.append(ok.mean())
        ends = effector_positions(SKELETON, SKELETON.joint_positions(solved[ok]), [chain])[:, 0]
        errors += list(np.linalg.norm(ends - targets[k], axis=1))
        assert SKELETON.within_limits(solved).all()
        untouched = np.setdiff1d(np.arange(SKELETON.n_dofs), np.r_[ik.root_dofs, ik.hinge_dof])
        np.testing.assert_array_equal(solved[:, untouched], start[20 * k:20 * k + 20][:, untouched])
    assert np.mean(reached) > 0.8
    assert np.median(errors) < 1e-6 and np.max(errors) <= ik.tolerance


def test_swivel_samples_spread_the_elbow_and_keep_the_hand():
    rng = np.random.default_rng(1)
    chain = effector_chain(SKELETON, "rhand")
    ik = ChainIK(SKELETON, chain, SKELETON.default_lengths)
    pose = sequence(SKELETON, [("punch", 10)])[0][5]
    target = effector_positions(SKELETON, SKELETON.joint_positions(pose), [chain])[0, 0] + [0.05, -0.05, 0.05]
    solved, ok = ik.solve(np.repeat(pose[None], 200, axis=0), target, rng)
    joints = SKELETON.joint_positions(solved[ok])
    elbow = joints[:, SKELETON.joint_index["relbow"]]
    assert ok.mean() > 0.5
    assert elbow.std(axis=0).max() > 0.02  # rotations about the swivel axis move the elbow …
    np.testing.assert_allclose(effector_positions(SKELETON, joints, [chain])[:, 0], np.broadcast_to(target, (ok.sum(), 3)),
                               atol=1e-6)  # … not the hand
    shoulder = SKELETON.joint_positions(pose)[0, SKELETON.joint_index["rshoulder"]]
    far = shoulder + np.array([-1.0, 0.0, 0.0])  # a metre from the shoulder: out of the arm's reach
    assert not ik.solve(np.repeat(pose[None], 20, axis=0), far, rng)[1].any()


def test_skin_colour_model_learns_saves_and_rejects_bad_files(tmp_path):
    rng = np.random.default_rng(2)
    skin = np.clip(rng.normal((217, 158, 128), 8, (60, 60, 3)), 0, 255).astype(np.uint8)
    other = np.clip(rng.normal((90, 120, 200), 30, (60, 60, 3)), 0, 255).astype(np.uint8)
    image = np.concatenate([skin, other], axis=1)
    mask = np.zeros((60, 120), np.uint8)
    mask[:, :60] = 255
    mask[:10] = 128  # unlabelled rows count for nothing
    model = train_from_marked([image], [mask])
    assert model.skin.sum() == 50 * 60 and model.nonskin.sum() == 50 * 60
    p = model.probability(image)
    assert p[:, :60].mean() > 0.9 and p[:, 60:].mean() < 0.1
    path = model.save(tmp_path / "skin.npz")
    again = SkinColourModel.load(path)
    np.testing.assert_array_equal(again.probability(image), p)
    (tmp_path / "bad.npz").write_bytes(b"not a model")
    with pytest.raises(InputError, match="bad.npz"):
        SkinColourModel.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", weights=np.zeros(3))
    with pytest.raises(InputError, match="not a skin colour model"):
        SkinColourModel.load(tmp_path / "other.npz")
    with pytest.raises(InputError, match="no skin"):
        SkinColourModel().probability(image)
    with pytest.raises(InputError, match="one mask per image"):
        train_from_marked([image], [])


def test_assignment_takes_least_distance_pairs_inside_gates():
    effectors = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    candidates = np.array([[0.9, 0, 0], [0.1, 0, 0], [0.05, 0.02, 0], [5.0, 5, 5]])
    assignment, D = assign(candidates, effectors, [0.3, 0.3, 0.3])
    assert assignment.tolist() == [2, 0, -1]  # the nearer of two candidates; the third effector has none
    admissible = np.ones_like(D, dtype=bool)
    admissible[0, 2] = False
    assert assign(candidates, effectors, [0.3] * 3, admissible)[0].tolist() == [1, 0, -1]
    assert assign(np.zeros((0, 3)), effectors, [0.3] * 3)[0].tolist() == [-1, -1, -1]


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """A training take and a test take (4 cameras at 320×240) with shaded, noisy RGB footage."""
    root = tmp_path_factory.mktemp("takes")
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=320, height_px=240)
    renderer = FastRenderer()
    noise = Noise(shading=0.5, colour=5.0)
    try:
        for name, actions, seed in (("train", [("clap", 2), ("arm_circles", 2)], 1), ("test", [("wave", 3)], 2)):
            poses, labels = sequence(SKELETON, actions, rng=np.random.default_rng(seed))
            synthesise(root / name, poses, SKELETON, default_body_mesh(SKELETON), rig, renderer, labels=labels,
                       noise=noise, seed=seed)
    finally:
        renderer.release()
    return root, rig


@pytest.mark.slow
def test_skin_model_trained_on_synthetic_renders_finds_head_and_hands_in_3d(takes):
    root, rig = takes
    model = train_from_synth(root / "train", every=1)
    truth = read_ground_truth(root / "test")
    footage = FootageFrames([root / "test" / name / "composite" for name in rig.names], rig)
    from addon.tracking.observations import load_views

    silhouettes = load_views({name: root / "test" / name / "silhouette" for name in rig.names}, rig)
    images = [[image.copy() for image in footage[t]] for t in range(len(footage))]
    for frame in images:  # a skin-coloured poster behind the subject in one view
        frame[0][10:60, 10:60] = (217, 158, 128)
    detector = MultiViewPartDetector(rig, model, images)
    chains = [effector_chain(SKELETON, p) for p in ("head", "lhand", "rhand")]
    errors = []
    for t in range(len(images)):
        found = detector.detect(t, silhouettes[t], truth.joint_positions[t], SKELETON, truth.bone_lengths)
        parts = effector_positions(SKELETON, truth.joint_positions[t][None], chains)[0]
        D = np.linalg.norm(found.candidates[:, None] - parts[None], axis=-1)
        assert len(found.candidates) <= 4 and found.surface_points > 1000
        errors.append(D.min(axis=0))  # nearest candidate per true part
        assert np.all(D.min(axis=1) < 0.15), D  # every candidate is a real part (the poster is not)
    errors = np.array(errors)
    assert np.median(errors) < 0.03 and np.mean(errors < 0.1) >= 0.8, errors


def test_visual_hull_surface_and_visibility_of_a_sphere():
    rig = default_ring(4, radius=3.0, height=1.0, target=(0, 0, 1.0), width=200, height_px=150)
    centre, radius = np.array([0.0, 0.0, 1.0]), 0.2
    silhouettes = []
    for camera in rig:
        v, u = np.mgrid[0:camera.height, 0:camera.width]
        ray = camera.unproject(np.stack([u, v], -1).astype(float), np.ones((camera.height, camera.width))) - camera.center
        ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
        to_centre = centre - camera.center
        closest = np.linalg.norm(np.cross(ray, to_centre), axis=-1)
        silhouettes.append(closest <= radius)
    occupied, origin = visual_hull(silhouettes, rig, centre - 0.4, centre + 0.4, 0.02)
    points, normals = surface_points(occupied, origin, 0.02)
    distance = np.linalg.norm(points - centre, axis=1)
    assert 0.15 < np.median(distance) < 0.26  # the hull of 4 views is a rounded box about the sphere
    outward = np.einsum("ij,ij->i", normals, (points - centre) / distance[:, None])
    assert np.median(outward) > 0.8
    eta = visibility(points, normals, rig, 0.02)
    seen = eta.sum(axis=0) > 0
    np.testing.assert_allclose(eta.sum(axis=0)[seen], 1.0)
    facing = (points - centre) @ (rig[0].center - centre) / np.linalg.norm(rig[0].center - centre)
    assert np.all(eta[0][facing < -0.1] == 0) and eta[0][facing > 0.15].mean() > 0.4  # z-buffer: the far side is hidden
    assert inside_silhouettes([centre, centre + [1.0, 0, 0]], silhouettes, rig).tolist() == [True, False]


class _Likelihood:
    """A quadratic cost around a known pose (an addon.tracking.likelihood.Likelihood)."""

    available = True

    def __init__(self, target):
        self.target = target

    def cost(self, states, region=None):
        return np.sum((np.atleast_2d(states) - self.target) ** 2, axis=1)

    def log_weights(self, costs, beta=1.0):
        return -beta * 50.0 * costs

    def region(self, joints, mean, descendants=True):
        return None

    def joint_positions(self, states):
        return SKELETON.joint_positions(states)


def test_ik_particles_in_the_filter_and_the_share_they_earn():
    truth = sequence(SKELETON, [("punch", 8)])[0][4]
    start = truth.copy()
    start[SKELETON.joint_dofs("rshoulder")] += 0.6  # the tracker lost the right arm
    hand = effector_chain(SKELETON, "rhand")
    target = effector_positions(SKELETON, SKELETON.joint_positions(truth), [hand])[0, 0]
    layer = Layer("right arm", tuple(int(d) for d in np.r_[SKELETON.joint_dofs("rshoulder"),
                                                            SKELETON.joint_dofs("relbow")]), 200,
                  effectors=("rhand",))
    rest = tuple(d for d in range(SKELETON.n_dofs) if d not in layer.dofs)
    sigma = np.full(SKELETON.n_dofs, 0.05)
    config = FilterConfig((Layer("rest", rest, 200), layer), sigma, annealing="survival", survival_target=0.3)
    engine = LayeredParticleFilter(config, SKELETON.lower, SKELETON.upper)
    likelihood = _Likelihood(truth)
    guidance = DetectionGuidance(SKELETON, SKELETON.default_lengths, target[None], {"rhand": target},
                                 ("head", "lhand", "rhand"), {"lhand": "no detection inside its gate"})
    rng = np.random.default_rng(3)
    particles = engine.initial_set(start, rng, spread=0.1)
    _, guided, diagnostics = engine.step(particles, likelihood, rng, guidance)
    _, blind, plain = engine.step(particles, likelihood, np.random.default_rng(3))
    error = {name: np.linalg.norm(effector_positions(SKELETON, SKELETON.joint_positions(pose), [hand])[0, 0] - target)
             for name, pose in (("guided", guided), ("blind", blind))}
    assert error["guided"] < 0.4 * error["blind"] and error["blind"] > 0.1, error
    assert diagnostics.ik_survival[1] > 0.5 and diagnostics.ik_share[1] == pytest.approx(0.55)
    assert plain.ik_share == {} and plain.notes == ["right arm: no detector (plain HPF)"]
    lost = DetectionGuidance(SKELETON, SKELETON.default_lengths, np.zeros((0, 3)), {}, ("rhand",),
                             {"rhand": "no detections"}, {1: 0.3})
    _, _, fallback = engine.step(particles, likelihood, rng, lost)
    assert fallback.notes == ["right arm: rhand: no detections (plain HPF)"] and fallback.ik_share == {}


def test_refinement_cost_and_bad_detections():
    pose = sequence(SKELETON, [("wave", 6)])[0][3]
    chains = [effector_chain(SKELETON, p) for p in ("head", "lhand", "rhand")]
    ends = effector_positions(SKELETON, SKELETON.joint_positions(pose), chains)[0]
    base = _Likelihood(pose)
    refined = DetectionCostLikelihood(base, SKELETON, SKELETON.default_lengths, ends + 0.01, chains, kappa=2.0)
    shifted = pose.copy()
    shifted[0] += 0.1
    cost = refined.cost(np.stack([pose, shifted]))
    assert cost[0] == pytest.approx(2.0 * np.sqrt(3) * 0.01) and cost[1] > cost[0] + 0.01 + 0.1
    guidance = DetectionGuidance(SKELETON, SKELETON.default_lengths, np.zeros((0, 3)), {}, ("rhand",))
    assert guidance.refinement(base, 2.0) == (base, "no detections (κ = 0)")


class _StubDetector:
    """Returns fixed candidates (the real 3D detector is tested above)."""

    parts = ("head", "lhand", "rhand")

    def __init__(self, rig, candidates):
        self.rig, self.candidates = rig, np.asarray(candidates, float).reshape(-1, 3)

    def detect(self, t, silhouettes, joints, skeleton, bone_lengths):
        return Detections(self.candidates)


def test_frame_guidance_handles_bad_detections():
    from addon.tracking.render import CapsuleRenderer

    rig = default_ring(4, width=160, height_px=120)
    pose = sequence(SKELETON, [("wave", 6)])[0][3]
    joints = SKELETON.joint_positions(pose)[0]
    silhouettes = CapsuleRenderer(SKELETON, rig)(pose[None], SKELETON.default_lengths)[0]
    chains = [effector_chain(SKELETON, p) for p in ("head", "lhand", "rhand")]
    head, left, right = effector_positions(SKELETON, joints[None], chains)[0]
    outside = head + [0.0, 0.0, 0.6]  # above the head: in no silhouette
    # two candidates equally near the left hand: which one is it?
    guidance, _ = frame_guidance(_StubDetector(rig, [head, left + [0.03, 0, 0], left - [0.03, 0, 0], right, outside]),
                                 0, silhouettes, joints,
                                 SKELETON, SKELETON.default_lengths)
    assert "1 detections outside the silhouettes ignored" in guidance.notes
    assert "1 candidates left unassigned" in guidance.notes
    assert set(guidance.targets) == {"head", "rhand"} and "ambiguous" in guidance.blocked["lhand"]
    none, _ = frame_guidance(_StubDetector(rig, []), 0, silhouettes, joints, SKELETON, SKELETON.default_lengths)
    assert none.targets == {} and none.blocked == {p: "no detections" for p in ("head", "lhand", "rhand")}


def test_detector_driven_presets_and_config(tmp_path):
    hpf, dd, plus, five = (preset(n, SKELETON) for n in ("HPF", "DD-HPF", "DD-HPF+", "DD-HPF+5+1"))
    assert [l.dofs for l in dd.layers] == [l.dofs for l in hpf.layers] and not hpf.detector_driven
    assert [l.particles for l in dd.layers] == [500] * 7 and dd.evaluations == 3500
    assert len(plus.layers) == 8 and plus.layers[-1].refine and not plus.layers[-1].propagate
    assert len(five.layers) == 6 and [l.name for l in five.layers][3:5] == ["right arm", "left arm"]
    assert five.layers[3].effectors == ("rhand",) and len(five.layers[3].dofs) == 4
    assert preset("DD-HPF+", SKELETON, 4000).layers[0].particles == 500  # the thesis' 7+1 × 500
    assert repr(hpf) == repr(preset("HPF", SKELETON))  # existing configs keep their repr (checkpoint fingerprints)
    path = tmp_path / "dd.toml"
    path.write_text('preset = "DD-HPF+"\nkappa = 4.0\nik_min_share = 0.3\nik_share = 0.4\n'
                    '[[layers]]\nname = "all"\njoints = ["pelvis", "spine", "neck", "lshoulder", "lelbow", "rshoulder",'
                    ' "relbow", "lhip", "rhip", "lknee", "rknee", "lankle", "rankle"]\nparticles = 300\n'
                    'effectors = ["lhand", "rhand"]\n[[layers]]\nname = "refine"\nparticles = 300\npropagate = false\n'
                    'refine = true\n')
    config = load_config(path, SKELETON)
    assert config.kappa == 4.0 and config.layers[0].effectors == ("lhand", "rhand") and config.layers[1].refine
    path.write_text('preset = "DD-HPF"\n[[layers]]\nname = "x"\njoints = ["pelvis"]\nparticles = 5\neffectors = ["tail"]\n')
    with pytest.raises(InputError, match="unknown effectors"):
        load_config(path, SKELETON)
    path.write_text('preset = "DD-HPF"\nik_min_share = 0.6\n')
    with pytest.raises(InputError, match="IK shares"):
        load_config(path, SKELETON)


@pytest.mark.slow
def test_track_takes_rgb_images_and_an_image_detector(takes):
    from addon.tracking.render import CapsuleRenderer
    from addon.tracking.observations import load_views
    from addon.tracking.track import track

    root, rig = takes
    truth = read_ground_truth(root / "test")
    silhouettes = load_views({name: root / "test" / name / "silhouette" for name in rig.names}, rig)
    footage = FootageFrames([root / "test" / name / "composite" for name in rig.names], rig)
    model = train_from_synth(root / "train", every=1)
    config = preset("DD-HPF+", SKELETON, 320)
    result = track(silhouettes, SKELETON, rig, CapsuleRenderer(SKELETON, rig), truth.poses[0], config,
                   detector=model, images=footage)
    found = np.isfinite(result.candidates[:, :, 0]).sum(axis=1)
    assert np.all(found >= 2) and result.complete
    with pytest.raises(InputError, match="image part detector"):
        track(silhouettes, SKELETON, rig, CapsuleRenderer(SKELETON, rig), truth.poses[0], config, images=footage)
    with pytest.raises(InputError, match="2 image frames for 3"):
        track(silhouettes, SKELETON, rig, CapsuleRenderer(SKELETON, rig), truth.poses[0], config, detector=model,
              images=[footage[0], footage[1]])


def test_clusters_need_two_views_unless_no_candidate_explains_them():
    rig = default_ring(4, radius=3.0, height=1.0, target=(0, 0, 1.0), width=200, height_px=150)
    rng = np.random.default_rng(4)

    def blob(centre, n=60):
        return np.asarray(centre) + rng.normal(0, 0.015, (n, 3))

    real = blob([0.3, 0.0, 1.2])  # seen as skin by cameras 0 and 1
    front = rig[0].center + 0.6 * (real.mean(axis=0) - rig[0].center)  # on camera 0's ray, in front of it
    ghost = blob(front)
    alone = blob([-0.4, 0.2, 0.8])  # seen by camera 2 only, in front of nothing
    points = np.concatenate([real, ghost, alone])
    terms = np.zeros((4, len(points)))
    terms[0, :60], terms[1, :60] = 0.5, 0.5
    terms[0, 60:120] = 1.0
    terms[2, 120:] = 1.0
    limits = (0.05, 10, 500, 0.0)
    found = cluster_candidates(points, terms, 0.5, *limits, rig=rig)
    assert len(found.candidates) == 2 and found.rejected["seen by too few views"] == 1
    assert np.linalg.norm(found.candidates - real.mean(axis=0), axis=1).min() < 0.01
    assert np.linalg.norm(found.candidates - alone.mean(axis=0), axis=1).min() < 0.01
    strict = cluster_candidates(points, terms, 0.5, *limits)  # without the rig: two views or nothing
    assert len(strict.candidates) == 1 and strict.rejected["seen by too few views"] == 2
