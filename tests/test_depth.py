"""Range data: depth files and units, foreground, the depth-SSD likelihood, geodesic extrema, depth synthesis."""

import json

import cv2
import numpy as np
import pytest

from addon.body.body_mesh import default_body_mesh
from addon.body.cameras import CameraRig
from addon.body.errors import InputError
from addon.body.procedural import sequence
from addon.body.skeleton import default_skeleton
from addon.tracking.depth import depth_foreground, read_depth
from addon.tracking.filter import FilterConfig, Layer, LayeredParticleFilter
from addon.tracking.geodesic import assign, fork_labels, geodesic_extrema
from addon.tracking.ik import effector_chain, effector_positions
from addon.tracking.likelihood import DepthLikelihood, Region
from addon.tracking.render import MeshDepthRenderer
from addon.tracking.synth import (
    DepthNoise,
    read_ground_truth,
    room_depth,
    synthesise_depth,
    upper_body_camera,
)
from addon.tracking.upper_body import upper_body_mesh

SKELETON = default_skeleton()
MESH = default_body_mesh(SKELETON)
CAMERA = upper_body_camera(160, 120)
RIG = CameraRig([CAMERA])


@pytest.fixture(scope="module")
def backend():
    from addon.tracking.render import FastRenderer

    try:
        renderer = FastRenderer()
    except InputError as exc:
        pytest.skip(str(exc))
    yield renderer
    renderer.release()


def standing(arms_out=True):
    """A pose standing at the origin facing the camera; arms out sideways (T-pose) or hanging."""
    poses, _ = sequence(SKELETON, [("arm_circles" if arms_out else "wave", 1)])
    return poses[0]


def render_depth(backend, pose, lengths=None):
    return backend.render(pose[None], lengths, MESH, SKELETON, RIG, depth=True).depth[0, 0].astype(np.float64)


# ------------------------------------------------------------------------------------------ files and units
def test_png_millimetres_and_missing_readings(tmp_path):
    image = np.full((120, 160), 2000, np.uint16)
    image[:10] = 0
    cv2.imwrite(str(tmp_path / "d.png"), image)
    depth = read_depth(tmp_path / "d.png", CAMERA)
    assert depth.dtype == np.float32 and depth.shape == (120, 160)
    assert np.isnan(depth[:10]).all() and np.allclose(depth[10:], 2.0)


def test_npy_units_are_detected_and_can_be_forced(tmp_path):
    metres = np.full((120, 160), 2.5)
    np.save(tmp_path / "m.npy", metres)
    np.save(tmp_path / "mm.npy", metres * 1000)
    assert np.allclose(read_depth(tmp_path / "m.npy"), 2.5)
    assert np.allclose(read_depth(tmp_path / "mm.npy"), 2.5)
    assert np.allclose(read_depth(tmp_path / "mm.npy", units="m"), 2500.0)
    np.save(tmp_path / "cm.npy", metres * 100)  # 250: neither metres nor millimetres
    with pytest.raises(InputError, match="cm.npy.*units"):
        read_depth(tmp_path / "cm.npy")


def test_bad_depth_files_name_the_file_and_the_problem(tmp_path):
    cv2.imwrite(str(tmp_path / "eight.png"), np.full((120, 160), 200, np.uint8))
    with pytest.raises(InputError, match="eight.png.*16-bit"):
        read_depth(tmp_path / "eight.png")
    cv2.imwrite(str(tmp_path / "metres.png"), np.full((120, 160), 3, np.uint16))
    with pytest.raises(InputError, match="metres.png.*look like metres"):
        read_depth(tmp_path / "metres.png")
    cv2.imwrite(str(tmp_path / "square.png"), np.full((100, 100), 2000, np.uint16))
    with pytest.raises(InputError, match="square.png.*100×100.*160×120"):
        read_depth(tmp_path / "square.png", CAMERA)
    cv2.imwrite(str(tmp_path / "big.png"), np.full((240, 320), 2000, np.uint16))
    assert read_depth(tmp_path / "big.png", CAMERA).shape == (120, 160)  # same aspect ratio: resized


def test_foreground_from_a_background_plate_and_a_range():
    plate = room_depth(CAMERA)
    depth = plate.copy()
    depth[40:80, 70:90] = 1.9
    depth[0, :] = np.nan
    mask = depth_foreground(depth, plate)
    assert mask.sum() == 40 * 20 and mask[40:80, 70:90].all()
    ranged = depth_foreground(depth, max_depth=2.5)
    assert ranged[40:80, 70:90].all()
    assert ranged.sum() < 40 * 20 + 0.05 * depth.size  # the room lies mostly beyond 2.5 m
    with pytest.raises(InputError, match="background"):
        depth_foreground(depth, plate[:60])


# ------------------------------------------------------------------------------------------ likelihood
class FlatRenderer:
    """A toy depth renderer: every pose is a 20×20 square at depth pose[0] whose left edge is pose[1]."""

    def depth_and_joints(self, poses, lengths, boxes=None):
        return self(poses, lengths, boxes), NoCollisions().joint_positions(poses, lengths)

    def __call__(self, poses, lengths, boxes=None):
        out = np.full((len(poses), 1, 120, 160), np.inf, np.float32)
        for p, pose in enumerate(np.atleast_2d(poses)):
            x = int(pose[1])
            out[p, 0, 50:70, x:x + 20] = pose[0]
        (x0, y0, x1, y1), = boxes
        cropped = np.full_like(out, np.inf)
        cropped[:, :, :y1 - y0, :x1 - x0] = out[:, :, y0:y1, x0:x1]
        return cropped


class NoCollisions:
    """Enough of a skeleton for the toy renderer."""

    def joint_positions(self, poses, lengths):
        return np.zeros((len(np.atleast_2d(poses)), 1, 3))

    def collision_depth(self, joints, lengths):
        return np.zeros(len(joints))


def toy_likelihood(depth, **options):
    return DepthLikelihood(depth, NoCollisions(), np.ones(1), FlatRenderer(), RIG, collision_weight=0.0, **options)


def test_depth_cost_is_a_truncated_ssd_over_the_foreground():
    depth = np.full((120, 160), np.nan, np.float32)
    depth[50:70, 60:80] = 2.0  # the observed square, 400 px; everything else: no reading
    likelihood = toy_likelihood(depth, foreground=np.isfinite(depth), truncation=0.1)
    full = Region(np.array([[0, 0, 160, 120]]))
    costs = likelihood.cost(np.array([[2.0, 60], [2.05, 60], [2.5, 60], [2.0, 70], [2.0, 0]]), full)
    assert costs[0] == pytest.approx(0.0, abs=1e-6)
    assert costs[1] == pytest.approx(0.25, rel=1e-3)  # (0.05 / 0.1)² per pixel
    assert costs[2] == pytest.approx(1.0, rel=1e-3)  # truncated: every pixel costs τ²
    # shifted by 10 px: 200 px overlap, 200 observed px unexplained; the 200 model px fall on missing readings
    assert costs[3] == pytest.approx(0.5, rel=1e-3)
    assert costs[4] == pytest.approx(1.0, rel=1e-3)


def test_background_readings_must_stay_empty_and_boxes_restrict_the_cost():
    depth = np.full((120, 160), 4.0, np.float32)  # a wall everywhere …
    depth[50:70, 60:80] = 2.0  # … and the subject
    likelihood = toy_likelihood(depth, foreground=depth < 3.0)
    full = Region(np.array([[0, 0, 160, 120]]))
    costs = likelihood.cost(np.array([[2.0, 60], [2.0, 100]]), full)
    assert costs[0] == pytest.approx(0.0, abs=1e-6)
    assert costs[1] == pytest.approx(2.0, rel=1e-3)  # 400 px missed + 400 px over the wall, per 400 foreground px
    left = Region(np.array([[0, 0, 90, 120]]))  # the box sees the subject but not the model at x = 100
    assert likelihood.cost(np.array([[2.0, 100]]), left)[0] == pytest.approx(1.0, rel=1e-3)


def test_empty_frames_are_unavailable():
    assert not toy_likelihood(np.zeros((120, 160), np.float32)).available
    assert not toy_likelihood(np.full((120, 160), np.nan, np.float32)).available
    with pytest.raises(InputError, match="160×120"):
        toy_likelihood(np.zeros((100, 100), np.float32))


@pytest.mark.slow
def test_depth_cost_is_lowest_at_the_true_pose_and_the_engine_runs_on_it(backend):
    truth = standing()
    depth = render_depth(backend, truth)
    renderer = MeshDepthRenderer(upper_body_mesh(SKELETON), SKELETON, RIG, backend)  # the coarse tracking body
    likelihood = DepthLikelihood(depth, SKELETON, SKELETON.default_lengths, renderer, RIG)
    rshoulder = SKELETON.joint_dofs("rshoulder")
    arm = (SKELETON.joint_index["rshoulder"],)
    poses = np.repeat(truth[None], 5, axis=0)
    poses[1:, rshoulder[1]] += [0.1, 0.2, 0.4, 0.8]
    costs = likelihood.cost(poses, likelihood.region(arm, truth))
    assert costs[0] < 0.03 and np.all(np.diff(costs) > 0)  # the coarse body against the fine one
    # the engine, given a pose with the right arm 0.4 rad off, brings it back within the box
    start = truth.copy()
    start[rshoulder[1]] += 0.4
    sigma = np.zeros(SKELETON.n_dofs)
    sigma[rshoulder] = 0.15
    others = tuple(d for d in range(SKELETON.n_dofs) if d not in rshoulder)
    config = FilterConfig((Layer("right arm", tuple(int(d) for d in rshoulder), 100, arm), Layer("rest", others, 100),)
                          + tuple(Layer(f"anneal {k}", (), 100, arm) for k in range(2)), sigma,
                          annealing="survival", survival_target=0.3)
    engine = LayeredParticleFilter(config, SKELETON.lower, SKELETON.upper)
    rng = np.random.default_rng(0)
    particles = engine.initial_set(start, rng)
    for _ in range(2):
        particles, estimate, diagnostics = engine.step(particles, likelihood, rng)
    hand = SKELETON.joint_index["rhand"]
    error = np.linalg.norm(SKELETON.joint_positions(estimate)[0, hand] - SKELETON.joint_positions(truth)[0, hand])
    moved = np.linalg.norm(SKELETON.joint_positions(start)[0, hand] - SKELETON.joint_positions(truth)[0, hand])
    assert diagnostics.observed and moved > 0.2 and error < 0.06


# ------------------------------------------------------------------------------------------ geodesic extrema
def test_geodesic_extrema_find_head_and_hands_and_the_fork(backend):
    pose = standing()
    depth = render_depth(backend, pose)
    extrema = geodesic_extrema(depth, CAMERA, np.isfinite(depth))
    names = ("head", "lhand", "rhand")
    truth = effector_positions(SKELETON, SKELETON.joint_positions(pose), [effector_chain(SKELETON, n) for n in names])[0]
    found = assign(extrema.candidates, truth, [0.2, 0.2, 0.2])
    assert (found >= 0).all()
    hands = np.linalg.norm(extrema.candidates[found[1:]] - truth[1:], axis=1)
    assert hands.max() < 0.05  # hand candidates within 5 cm of the hands' centres
    labels = fork_labels(extrema)
    assert labels == {"head": found[0], "lhand": found[1], "rhand": found[2]}
    hanging = render_depth(backend, standing(arms_out=False))  # the right hand up, the left one down: no fork
    assert fork_labels(geodesic_extrema(hanging, CAMERA, np.isfinite(hanging))) is None


def test_assignment_takes_the_closest_pairs_within_the_gates():
    effectors = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    candidates = np.array([[0.9, 0, 0], [0.05, 0, 0], [0.5, 0, 0]])
    assert assign(candidates, effectors, [0.2, 0.2]).tolist() == [1, 0]
    assert assign(candidates[2:], effectors, [0.2, 0.2]).tolist() == [-1, -1]  # outside both gates
    assert assign(np.array([[0.1, 0, 0]]), effectors, [0.5, 1.0]).tolist() == [0, -1]  # one candidate, one effector
    assert assign(np.zeros((0, 3)), effectors, [0.2, 0.2]).tolist() == [-1, -1]


# ------------------------------------------------------------------------------------------ synthesis
def test_synthesised_depth_has_the_room_noise_and_missing_pixels(backend, tmp_path):
    poses, labels = sequence(SKELETON, [("arm_circles", 3), ("wave", 3)], rng=np.random.default_rng(0))
    noise = DepthNoise(sigma_mm=2.0, dropout=0.05, empty_frames=0.0)
    summary = synthesise_depth(tmp_path, poses, SKELETON, MESH, CAMERA, backend, labels=labels, noise=noise, seed=3)
    truth = read_ground_truth(tmp_path)
    assert summary["frames"] == 6 and truth.camera_names == ["depth"] and np.allclose(truth.poses, poses)
    assert json.loads((tmp_path / "ground_truth.json").read_text())["depth_units"] == "mm"
    depth = read_depth(tmp_path / "depth" / "000001.png", CAMERA)
    mask = cv2.imread(str(tmp_path / "mask" / "000001.png"), cv2.IMREAD_UNCHANGED) > 0
    clean = render_depth(backend, poses[0])
    missing = np.isnan(depth).mean()
    assert 0.05 <= missing < 0.15  # random dropout plus the shadows at depth steps
    body = mask & np.isfinite(depth)
    residual = depth[body] - clean[body]
    assert 0.5e-3 < residual.std() < 3 * 2.0e-3 * 2.0 ** 2 and abs(residual.mean()) < 1e-3  # σ = 2 mm·z²
    plate = read_depth(tmp_path / "background_depth.png", CAMERA)
    assert np.isfinite(plate).all() and np.nanmedian(depth[~mask]) == pytest.approx(np.median(plate[~mask]), abs=0.05)
    again = tmp_path / "again"
    synthesise_depth(again, poses, SKELETON, MESH, CAMERA, backend, labels=labels, noise=noise, seed=3)
    assert (again / "depth" / "000004.png").read_bytes() == (tmp_path / "depth" / "000004.png").read_bytes()


def test_synthesised_empty_frames_and_bad_noise(backend, tmp_path):
    poses, _ = sequence(SKELETON, [("clap", 4)])
    summary = synthesise_depth(tmp_path, poses, SKELETON, MESH, CAMERA, backend, noise=DepthNoise(empty_frames=1.0))
    assert summary["empty_frames"] == [0, 1, 2, 3]
    assert np.isnan(read_depth(tmp_path / "depth" / "000002.png")).all()
    with pytest.raises(InputError, match="dropout"):
        DepthNoise(dropout=1.5)
    with pytest.raises(InputError, match="one Camera"):
        synthesise_depth(tmp_path, poses, SKELETON, MESH, RIG, backend)
