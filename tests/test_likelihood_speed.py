"""The faster likelihood path (issue 18 item 6) against its references: skinning as one matrix
product, the batched local optimisation, and the silhouette cost through the fast backend."""

from dataclasses import replace

import numpy as np
import pytest

from addon.body.body_mesh import tracking_body_mesh
from addon.body.cameras import default_ring
from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton
from addon.body.skinning import rest_fit, skin
from addon.tracking.filter import LayeredParticleFilter
from addon.tracking.likelihood import SilhouetteLikelihood
from addon.tracking.presets import preset
from addon.tracking.render import (
    COVERED,
    CapsuleRenderer,
    silhouette_xor_counts,
    tile_mismatches,
)

SKELETON = default_skeleton()
MESH = tracking_body_mesh(SKELETON)
RIG = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=160, height_px=120)


def poses(n, seed):
    states = SKELETON.sample_poses(n, np.random.default_rng(seed))
    states[:, 2] = 0.95
    return states


def per_bone_blend(lengths, states):
    """The reference LBS, v' = Σ_b w_vb T_b v, one bone at a time in float64."""
    transforms = SKELETON.forward_kinematics(states, lengths).bone_transforms @ rest_fit(MESH, SKELETON, lengths)
    weights = MESH.bind_to(SKELETON)
    homogeneous = np.concatenate([MESH.rest_vertices, np.ones((MESH.n_vertices, 1))], axis=1)
    out = np.zeros((len(states), MESH.n_vertices, 3))
    for b in range(weights.shape[1]):
        out += weights[None, :, b, None] * np.einsum("pij,vj->pvi", transforms[:, b, :3, :], homogeneous)
    return out, transforms


def test_skinning_as_one_product_equals_the_per_bone_blend():
    lengths = SKELETON.default_lengths * 1.07
    expected, transforms = per_bone_blend(lengths, poses(300, seed=1))  # more than one chunk of 256
    assert np.abs(skin(MESH, SKELETON, transforms) - expected).max() < 1e-9
    assert np.abs(skin(MESH, SKELETON, transforms, dtype=np.float32) - expected).max() < 1e-5  # metres
    with pytest.raises(InputError, match="bone transforms"):
        skin(MESH, SKELETON, transforms[:, :-1])


def test_tile_mismatches_count_exactly_in_bytes_over_tall_tiles():
    """Byte sums of 255 rows at a time (255 ≡ −1 mod 256): exact for tiles taller than 255 rows,
    whole columns of mismatches included."""
    rng = np.random.default_rng(5)
    rows, h, columns, w = 3, 600, 4, 7
    mosaic = np.where(rng.random((rows, h, columns, w)) < 0.5, COVERED, 0).astype(np.uint8)
    crop = np.where(rng.random((h, w)) < 0.3, COVERED, 0).astype(np.uint8)
    mosaic[1, :, 2] = COVERED - crop  # every pixel of one tile mismatches
    expected = (mosaic != crop[None, :, None, :]).sum(axis=(1, 3)).reshape(-1)
    counts = tile_mismatches(mosaic, crop)
    assert np.array_equal(counts, expected) and counts[1 * columns + 2] == h * w


class CountingLikelihood:
    """A likelihood that counts its cost calls and the poses they carry."""

    def __init__(self, likelihood):
        self.likelihood, self.calls, self.poses = likelihood, 0, 0

    def cost(self, states, region=None):
        self.calls += 1
        self.poses += len(states)
        return self.likelihood.cost(states, region)

    def region(self, joints, mean, descendants=True):
        return self.likelihood.region(joints, mean, descendants)


def test_batched_local_optimisation_lowers_the_cost_in_a_few_batches():
    truth = poses(1, seed=2)[0]
    renderer = CapsuleRenderer(SKELETON, RIG)
    likelihood = SilhouetteLikelihood(renderer(truth[None], SKELETON.default_lengths)[0], SKELETON,
                                      SKELETON.default_lengths, renderer, RIG)
    config = preset("HPF+LocalOpt", SKELETON)
    engine = LayeredParticleFilter(config, SKELETON.lower, SKELETON.upper)
    start = np.clip(truth + np.random.default_rng(3).normal(0.0, 0.5, truth.shape) * config.sigma,
                    SKELETON.lower, SKELETON.upper)
    counting = CountingLikelihood(likelihood)
    pose, used = engine.local_optimisation(start, counting)
    assert used == counting.poses <= config.local_opt_evaluations
    assert counting.calls <= 1 + 2 * used // (2 * SKELETON.n_dofs)  # two batches a round, not one pose a call
    before, after = likelihood.cost(np.stack([start, pose]))
    assert after < 0.7 * before
    joints = SKELETON.joint_positions(np.stack([truth, start, pose]), SKELETON.default_lengths)
    error = np.linalg.norm(joints[1:] - joints[0], axis=-1).mean(axis=1)
    assert error[1] < error[0]


def test_silhouette_cost_through_the_fast_backend_equals_the_reference_render():
    """The likelihood's counts (skinned as one product, counted against the crops as the mosaics are
    read) equal the XOR of whole rendered silhouettes of the per-bone-blend vertices: exactly, but
    for pixels whose centre lies within float32 rounding of an edge (at most 2 per view here)."""
    pytest.importorskip("moderngl")
    from addon.tracking.render import FastRenderer, mesh_renderer

    try:
        backend = FastRenderer()
    except InputError as exc:
        pytest.skip(str(exc))
    try:
        states = poses(40, seed=4)
        lengths = SKELETON.default_lengths * 0.95
        renderer = mesh_renderer(MESH, SKELETON, RIG, backend)
        observed = renderer(states[:1] + 0.05, lengths)[0]
        likelihood = SilhouetteLikelihood(observed, SKELETON, lengths, renderer, RIG, collision_weight=0.0)
        region = likelihood.region(None, states[0])
        crops = [np.ascontiguousarray(observed[v, y0:y1, x0:x1], np.uint8)
                 for v, (x0, y0, x1, y1) in enumerate(region.boxes)]
        counts = renderer.xor_counts(states, lengths, region.boxes, crops)
        vertices, _ = per_bone_blend(lengths, states)
        drawn = backend.render_vertices(vertices, MESH.triangles, RIG, boxes=region.boxes).silhouettes
        expected = silhouette_xor_counts(drawn, crops)
        assert np.abs(counts - expected).max() <= 2 and np.mean(counts == expected) >= 0.9
        normalisers = [max(int(c.sum()), int(0.01 * c.size), 1) for c in crops]
        cost = likelihood.cost(states, region)
        assert np.allclose(cost, (counts / normalisers).sum(axis=1))  # eq. 3.27 of these counts
        assert np.abs(cost - (expected / normalisers).sum(axis=1)).max() <= 2 * len(crops) / min(normalisers)
    finally:
        backend.release()


def _fast_backend():
    pytest.importorskip("moderngl")
    from addon.tracking.render import FastRenderer

    try:
        return FastRenderer()
    except InputError as exc:
        pytest.skip(str(exc))


def test_strided_counts_are_the_full_render_on_every_sth_pixel():
    """The coarse layers' counts (stride s) are s² × the XOR of the full render's pixels (x0 + s·i,
    y0 + s·j): exactly but for pixels within float32 rounding of an edge; against the whole count
    they keep each particle's cost within a few per cent and the particles' order."""
    rig = default_ring(4, radius=3.5, height=1.4, target=(0, 0, 0.9), width=320, height_px=240)
    states = poses(30, seed=7)
    backend = _fast_backend()
    try:
        observed = backend.render(states[:1] + 0.04, None, MESH, SKELETON, rig).silhouettes[0]
        boxes = np.array([[61, 3, 262, 240], [57, 11, 270, 229], [0, 0, 320, 240], [95, 1, 226, 239]])  # odd origins
        crops = [np.ascontiguousarray(observed[v, y0:y1, x0:x1], np.uint8) for v, (x0, y0, x1, y1) in enumerate(boxes)]
        drawn = backend.render(states, None, MESH, SKELETON, rig, boxes=boxes).silhouettes
        full = backend.xor_counts(states, None, MESH, SKELETON, rig, boxes, crops)
        assert np.array_equal(full, silhouette_xor_counts(drawn, crops))
        for stride in (2, 3):
            counts = backend.xor_counts(states, None, MESH, SKELETON, rig, boxes, crops, stride=stride)
            sampled = silhouette_xor_counts(drawn[:, :, ::stride, ::stride], [c[::stride, ::stride] for c in crops])
            assert np.abs(counts - stride ** 2 * sampled).max() <= 2 * stride ** 2
            assert np.abs(counts - stride ** 2 * sampled).mean() <= 0.5 * stride ** 2
            error = np.abs(counts.sum(axis=1) - full.sum(axis=1)) / full.sum(axis=1)
            ranks = np.argsort(np.argsort(counts.sum(axis=1))), np.argsort(np.argsort(full.sum(axis=1)))
            assert np.median(error) < 0.03 and np.corrcoef(*ranks)[0, 1] > 0.95
        with pytest.raises(InputError, match="stride"):
            backend.xor_counts(states, None, MESH, SKELETON, rig, boxes, crops, stride=0)
    finally:
        backend.release()


class StrideRecorder(CountingLikelihood):
    """A likelihood that records the stride of every cost call's region."""

    def __init__(self, likelihood):
        super().__init__(likelihood)
        self.available, self.strides = likelihood.available, []

    def cost(self, states, region=None):
        self.strides.append((len(states), region.stride))
        return super().cost(states, region)

    def log_weights(self, costs, beta=1.0):
        return self.likelihood.log_weights(costs, beta)


def test_the_layers_count_coarse_and_the_local_optimisation_and_fit_every_pixel():
    truth = poses(1, seed=8)[0]
    renderer = CapsuleRenderer(SKELETON, RIG)  # no strides: every pixel whatever the region says
    likelihood = SilhouetteLikelihood(renderer(truth[None], SKELETON.default_lengths)[0], SKELETON,
                                      SKELETON.default_lengths, renderer, RIG)
    region = likelihood.region(None, truth)
    assert region.stride == 1
    coarse = type(region)(region.boxes, stride=2)
    assert np.array_equal(likelihood.cost(poses(5, seed=9), region), likelihood.cost(poses(5, seed=9), coarse))
    config = preset("HPF+LocalOpt", SKELETON).with_budget(140)
    assert config.layer_stride == 2
    engine = LayeredParticleFilter(config, SKELETON.lower, SKELETON.upper)
    recorder = StrideRecorder(likelihood)
    engine.step(engine.initial_set(truth, np.random.default_rng(0)), recorder, np.random.default_rng(1))
    layers = recorder.strides[:len(config.layers)]
    assert [n for n, _ in layers] == [layer.particles for layer in config.layers]
    assert {s for _, s in layers} == {2} and {s for _, s in recorder.strides[len(config.layers):]} == {1}
    with pytest.raises(InputError, match="layer_stride"):
        replace(config, layer_stride=0)
