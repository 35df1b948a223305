"""The layered particle filter engine on problems with known answers (thesis §3.4, Alg. 2–5)."""

import numpy as np
import pytest

from addon.body.errors import InputError
from addon.body.skeleton import default_skeleton
from addon.tracking.filter import (FilterConfig, Layer, LayeredParticleFilter, ParticleSet, layer_sigmas,
                                   normalise, scheduled_beta, survival_beta, survival_rate, systematic_resample)
from addon.tracking.presets import PRESETS, load_config, preset, preset_names, register, upper_body_config


class Quadratic:
    """Cost ||x − target||² / s²: a likelihood whose posterior mode is known."""

    available = True

    def __init__(self, target, scale=0.1):
        self.target, self.scale = np.asarray(target, float), scale

    def cost(self, states, region=None):
        return np.sum((np.atleast_2d(states) - self.target) ** 2, axis=1) / self.scale ** 2

    def log_weights(self, costs, beta=1.0):
        return -beta * np.asarray(costs)

    def region(self, joints, mean, descendants=True):
        return None

    def joint_positions(self, states):
        """The state itself as one 'joint' (D ≤ 3 here)."""
        return np.atleast_2d(states)[:, None, :]


def test_survival_rate_bounds():
    assert survival_rate(np.full(10, 0.1)) == pytest.approx(1.0)
    one = np.zeros(10)
    one[3] = 1.0
    assert survival_rate(one) == pytest.approx(0.1)


def test_systematic_resampling_reproduces_weights():
    rng = np.random.default_rng(0)
    weights = np.array([0.5, 0.25, 0.125, 0.125])
    index = systematic_resample(weights, 800, rng)
    counts = np.bincount(index, minlength=4)
    # systematic resampling: every count within one of N·w
    assert np.all(np.abs(counts - 800 * weights) <= 1)


def test_alg4_covariances_decay_and_zero_for_later_layers():
    config = FilterConfig((Layer("a", (0,), 10), Layer("b", (1,), 10), Layer("c", (2, 0), 10)),
                          np.array([1.0, 2.0, 4.0]), decay=0.5)
    s = layer_sigmas(config)
    np.testing.assert_allclose(s, [[1.0, 0.0, 0.0], [0.5, 2.0, 0.0], [1.0, 1.0, 4.0]])


def test_annealing_schedules_and_survival_target():
    config = FilterConfig((Layer("a", (0,), 10),) * 4, np.ones(1), annealing="geometric", beta=1.0, beta_rate=0.5)
    assert [scheduled_beta(config, l) for l in range(4)] == [0.125, 0.25, 0.5, 1.0]
    log_l = -np.random.default_rng(1).exponential(20.0, size=500)
    beta = survival_beta(log_l, 0.3, 1.0)
    assert 0 < beta < 1
    assert survival_rate(normalise(beta * log_l)) == pytest.approx(0.3, abs=0.01)


def test_layers_must_cover_the_state():
    with pytest.raises(InputError, match="missing \\[1\\]"):
        FilterConfig((Layer("a", (0,), 10),), np.ones(2))


@pytest.mark.parametrize("diffusion", ["gaussian", "adaptive"])
def test_annealed_filter_finds_a_quadratic_optimum_deterministically(diffusion):
    target = np.array([0.3, -0.2, 0.5, 0.1])
    layers = (Layer("all", (0, 1, 2, 3), 300),) + tuple(Layer(f"l{i}", (), 300) for i in range(1, 8))
    config = FilterConfig(layers, np.full(4, 0.2), decay=0.7, annealing="survival", survival_target=0.5,
                          diffusion=diffusion, adaptive_alpha=0.5)
    engine = LayeredParticleFilter(config, np.full(4, -1.0), np.full(4, 1.0))
    runs = []
    for _ in range(2):
        rng = np.random.default_rng(7)
        particles = engine.initial_set(np.zeros(4), rng)
        for _ in range(3):
            particles, estimate, diag = engine.step(particles, Quadratic(target), rng)
        runs.append(estimate)
        assert all(0 < s <= 1 for s in diag.survival)
        assert diag.evaluations == 8 * 300
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.linalg.norm(runs[0] - target) < 0.05


def test_hierarchical_layers_and_local_optimisation():
    target = np.array([0.4, -0.3, 0.2])
    config = FilterConfig((Layer("x", (0,), 100), Layer("y", (1,), 100), Layer("z", (2,), 100)),
                          np.full(3, 0.3), decay=0.5, annealing="survival", survival_target=0.3,
                          local_opt=True, local_opt_evaluations=200)
    engine = LayeredParticleFilter(config, np.full(3, -1.0), np.full(3, 1.0))
    rng = np.random.default_rng(3)
    particles = engine.initial_set(np.zeros(3), rng)
    particles, estimate, diag = engine.step(particles, Quadratic(target), rng)
    assert np.linalg.norm(estimate - target) < 0.01  # the local search polishes the posterior mean
    assert 300 < diag.evaluations <= 500


def test_unobserved_frame_keeps_the_prediction():
    class Empty(Quadratic):
        available = False

    config = FilterConfig((Layer("all", (0, 1), 50),), np.full(2, 0.1))
    engine = LayeredParticleFilter(config, np.full(2, -1.0), np.full(2, 1.0))
    rng = np.random.default_rng(0)
    particles = engine.initial_set(np.array([0.2, 0.2]), rng, spread=0.0)
    _, estimate, diag = engine.step(particles, Empty(np.zeros(2)), rng)
    assert not diag.observed and diag.evaluations == 0
    assert np.linalg.norm(estimate - 0.2) < 0.05


def test_mirror_hypotheses_swap_limbs():
    skeleton = default_skeleton()
    lshoulder = tuple(int(d) for d in skeleton.joint_dofs("lshoulder"))
    layers = (Layer("all", tuple(range(skeleton.n_dofs)), 40), Layer("larm", lshoulder, 40, mirror_share=1.0))
    engine = LayeredParticleFilter(FilterConfig(layers, np.zeros(skeleton.n_dofs)), skeleton.lower,
                                   skeleton.upper, skeleton.mirror_permutation, skeleton.mirror_sign)
    pose = skeleton.rest_pose()
    pose[list(skeleton.joint_dofs("rshoulder"))] = [0.3, -0.2, 0.4]
    states = engine._mirror_hypotheses(np.tile(pose, (40, 1)), layers[1], np.random.default_rng(0))
    mirrored = skeleton.mirror_poses(pose)
    np.testing.assert_allclose(states[:, list(lshoulder)], np.tile(mirrored[list(lshoulder)], (40, 1)))


def test_presets_spend_the_thesis_budget():
    skeleton = default_skeleton()
    for name in preset_names():
        config = preset(name, skeleton)
        base = sum(layer.particles for layer in config.layers)
        assert abs(base - (2800 if config.local_opt else 3500)) <= 4, name
        assert config.evaluations - base == (1000 if config.local_opt else 0), name
    assert [len(preset(n, skeleton).layers) for n in ("SIR", "APF", "HPF", "APO-HPF")] == [1, 14, 7, 8]
    # +LocalOpt: the budget and 300 on top, 2/7 of the budget to the local search (at least 300)
    assert preset("HPF+LocalOpt", skeleton).evaluations == 3500 + 300
    quick = preset("HPF+LocalOpt", skeleton, 800)
    assert quick.local_opt_evaluations == 300 and abs(sum(layer.particles for layer in quick.layers) - 800) <= 4
    large = preset("HPF+LocalOpt", skeleton, 7000)
    assert large.local_opt_evaluations == 2000 and abs(sum(layer.particles for layer in large.layers) - 5300) <= 4
    apo = preset("APO-HPF", skeleton)
    assert apo.layers[0].region_joints is None and apo.layers[3].region_joints == (skeleton.joint_index["rshoulder"],)
    assert not apo.layers[-1].propagate
    assert preset("APF-AD+LocalOpt", skeleton).diffusion == "adaptive"
    legs = preset("HPF", skeleton, mirror_share=0.1).layers[1]
    assert legs.mirror_share == 0.1 and set(skeleton.joint_dofs("rknee")) <= set(legs.mirror_dofs)
    with pytest.raises(InputError, match="unknown preset"):
        preset("XYZ", skeleton)


def test_presets_register_in_one_place():
    skeleton = default_skeleton()
    assert "UB-Depth" in preset_names("depth") and "UB-Depth" not in preset_names()
    depth = preset("UB-Depth", skeleton)
    assert depth.layers == upper_body_config(skeleton).layers and depth.evaluations == 240
    try:
        @register("ONE-LAYER", evaluations=100)
        def one_layer(skeleton, mirror_share):
            return FilterConfig((Layer("all", tuple(range(skeleton.n_dofs)), 100),), np.full(skeleton.n_dofs, 0.1))

        assert preset_names()[-2:] == ["ONE-LAYER", "ONE-LAYER+LocalOpt"]
        assert preset("ONE-LAYER+LocalOpt", skeleton, 50).local_opt and preset("ONE-LAYER", skeleton, 50).evaluations == 50
        with pytest.raises(ValueError, match="taken"):
            register("ONE-LAYER")(one_layer)
    finally:
        PRESETS.pop("ONE-LAYER", None)


def test_partial_body_layers_frozen_dofs_and_layer_estimates():
    config = FilterConfig((Layer("a", (0,), 10), Layer("b", (1,), 10, frozen=(0,)), Layer("c", (2,), 10)),
                          np.ones(3), decay=0.5)
    np.testing.assert_allclose(layer_sigmas(config), [[1, 0, 0], [0, 1, 0], [0.25, 0.5, 1]])
    # each layer's DOFs from its own posterior: a later layer's weights leave them as they were
    target = np.array([0.3, -0.2, 0.1])
    layers = (Layer("a", (0,), 300), Layer("b", (1, 2), 300, frozen=(0,)))
    for estimates in (False, True):
        engine = LayeredParticleFilter(FilterConfig(layers, np.full(3, 0.2), layer_estimates=estimates),
                                       np.full(3, -1.0), np.full(3, 1.0))
        rng = np.random.default_rng(0)
        particles, estimate, _ = engine.step(engine.initial_set(np.zeros(3), rng), Quadratic(target), rng)
        assert np.linalg.norm(estimate - target) < 0.1
        if estimates:
            np.testing.assert_allclose(estimate[1:], particles.mean()[1:])
            assert estimate[0] != particles.mean()[0]
        else:
            np.testing.assert_allclose(estimate, particles.mean())


def test_observation_models_and_renderers_meet_the_protocols():
    from addon.body.cameras import default_ring
    from addon.tracking.detection import DetectionCostLikelihood, DetectionGuidance
    from addon.tracking.filter import Guidance
    from addon.tracking.likelihood import DepthLikelihood, Likelihood, SilhouetteLikelihood
    from addon.tracking.render import (CapsuleRenderer, DepthRenderer, FastRenderer, MeshDepthRenderer, MeshRenderer,
                                       RenderBackend, Renderer)
    from addon.tracking.shape import _AnthropometricLikelihood
    from addon.tracking.upper_body import GeodesicGuidance

    skeleton = default_skeleton()
    rig = default_ring(2, width=40, height_px=30)
    capsules = CapsuleRenderer(skeleton, rig)
    silhouettes = SilhouetteLikelihood(np.zeros((2, 30, 40), bool), skeleton, skeleton.default_lengths, capsules, rig)
    depth = DepthLikelihood(np.full((2, 30, 40), np.nan), skeleton, skeleton.default_lengths,
                            MeshDepthRenderer(None, skeleton, rig, None), rig)
    for likelihood in (silhouettes, depth, _AnthropometricLikelihood([silhouettes], np.zeros(skeleton.n_dofs), skeleton),
                       DetectionCostLikelihood(silhouettes, skeleton, skeleton.default_lengths, np.zeros((1, 3)), [],
                                               2.0)):
        assert isinstance(likelihood, Likelihood)
    assert isinstance(capsules, Renderer) and isinstance(MeshRenderer(None, skeleton, rig, None), Renderer)
    assert isinstance(MeshDepthRenderer(None, skeleton, rig, None), DepthRenderer)
    assert issubclass(FastRenderer, RenderBackend)
    assert isinstance(GeodesicGuidance({}, {}, {}), Guidance)
    assert isinstance(DetectionGuidance(skeleton, skeleton.default_lengths, np.zeros((0, 3)), {}, ()), Guidance)


def test_every_mode_is_a_frame_model_of_the_one_sequence_loop():
    from addon.tracking.track import FrameModel, SilhouetteFrames, TrackResult, run_sequence
    from addon.tracking.upper_body import DepthFrames

    assert issubclass(SilhouetteFrames, FrameModel) and issubclass(DepthFrames, FrameModel)

    skeleton = default_skeleton()
    target = np.full(skeleton.n_dofs, 0.05)

    class Toy:
        """A mode that waits for frame 1 to start (as an online initialisation) and counts its frames."""

        def __init__(self, start):
            self.start, self.updates, self.done_frames = start, [], []

        def frame(self, t, rng, particles):
            if particles is None and t > 0:
                particles = self.start
            return Quadratic(target), None, particles

        def constrain(self, t, estimate):
            return estimate

        def update(self, t, particles, estimate, diagnostics, guidance):
            self.updates.append(t)

        def done(self, t, particles):
            self.done_frames.append(t)

    config = FilterConfig((Layer("all", tuple(range(skeleton.n_dofs)), 50),), np.full(skeleton.n_dofs, 0.02))
    engine = LayeredParticleFilter(config, skeleton.lower, skeleton.upper)
    runs = []
    for _ in range(2):
        result = TrackResult.allocate(4, skeleton, 1, skeleton.default_lengths, observed=False)
        toy = Toy(engine.initial_set(np.zeros(skeleton.n_dofs), np.random.default_rng(0)))
        last = run_sequence(engine, toy, result, skeleton, None, seed=5,
                            should_stop=lambda toy=toy: len(toy.done_frames) == 3)
        assert toy.updates == [1, 2] and toy.done_frames == [0, 1, 2] and last is not None
        assert result.frames == 3 and result.observed.tolist() == [False, True, True, False]
        runs.append(result.poses)
    np.testing.assert_array_equal(runs[0], runs[1])  # frame t draws from (seed, t): deterministic


def test_toml_config_overrides(tmp_path):
    skeleton = default_skeleton()
    path = tmp_path / "filter.toml"
    path.write_text('preset = "APF"\nevaluations = 700\ndecay = 0.6\n[sigma]\nlknee_rx = 0.3\n'
                    '[[layers]]\nname = "root"\ndofs = ["root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz"]\n'
                    'particles = 100\n[[layers]]\nname = "rest"\njoints = ["spine", "neck", "lshoulder", "rshoulder",'
                    ' "lelbow", "relbow", "lhip", "rhip", "lknee", "rknee", "lankle", "rankle"]\nparticles = 100\n'
                    'region = ["lhip"]\n')
    config = load_config(path, skeleton)
    assert config.decay == 0.6 and len(config.layers) == 2 and config.annealing == "survival"
    assert config.sigma[skeleton.dof_index("lknee_rx")] == 0.3
    assert config.layers[1].region_joints == (skeleton.joint_index["lhip"],)
    path.write_text('preset = "HPF"\nbogus = 1\n')
    with pytest.raises(InputError, match="unknown keys \\['bogus'\\]"):
        load_config(path, skeleton)
    path.write_text('preset = "HPF"\nannealing = "cool"\n')
    with pytest.raises(InputError, match="filter.toml, annealing"):
        load_config(path, skeleton)


def test_bimodal_posterior_is_flagged():
    from addon.tracking.track import posterior_joint_statistics

    skeleton = default_skeleton()
    pose = skeleton.rest_pose()
    pose[skeleton.dof_index("lhip_rx")] = -0.5
    pose[skeleton.dof_index("rhip_rx")] = 0.4
    swapped = pose.copy()
    swapped[[skeleton.dof_index("lhip_rx"), skeleton.dof_index("rhip_rx")]] = [0.4, -0.5]
    states = np.array([pose] * 6 + [swapped] * 4)
    spread, mass = posterior_joint_statistics(skeleton, ParticleSet(states, np.full(10, 0.1)),
                                              skeleton.default_lengths)
    assert mass == pytest.approx(0.4)
    assert spread[skeleton.joint_index["pelvis"]] == pytest.approx(0.0, abs=1e-9)
    assert spread[skeleton.joint_index["lknee"]] > 100
