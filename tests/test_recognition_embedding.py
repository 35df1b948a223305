"""Time-delay embedding: the MI estimator against analytic values, Alg. 7 delays against the closed-form
MI curve of a Gaussian process, Cao's E1 (Alg. 8) on the Lorenz attractor from several faithful
integrations, the 0.9 / 0.1 rule, delay vectors (eq. 4.4 / 4.12), and bad input.

Nothing here asserts one trajectory's numbers: the Lorenz system is chaotic, so any change of
integrator or floating-point path gives another trajectory; the assertions hold for every one."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import lfilter

from addon.body.errors import InputError
from addon.recognition.embedding import (
    Embedder,
    cao_e1,
    delay_vectors,
    dimension_from_e1,
    embedding_delay,
    minimum_common_dimension,
    multivariate_embedding,
    mutual_information,
    mutual_information_curve,
)


def _lorenz_x(start, n=2500, dt=0.02):
    """x of the Lorenz system (σ 10, ρ 28, β 8/3) on the attractor: 10 s of transient dropped."""
    def f(_, s):
        return [10 * (s[1] - s[0]), s[0] * (28 - s[2]) - s[1], s[0] * s[1] - 8 / 3 * s[2]]

    t = np.arange(n + 500) * dt
    sol = solve_ivp(f, (0, t[-1]), start, t_eval=t, method="DOP853", rtol=1e-10, atol=1e-10)
    return sol.y[0][500:]


def _ar2(radius, period, n, seed):
    """A Gaussian AR(2) process with poles radius·e^{±2πi/period}, and its exact MI curve.

    The autocorrelation follows the Yule–Walker recursion ρ(k) = a1 ρ(k−1) + a2 ρ(k−2); for a
    Gaussian pair I(τ) = −½ log(1 − ρ(τ)²), so the first MI minimum is known in closed form.
    """
    a1, a2 = 2 * radius * np.cos(2 * np.pi / period), -radius ** 2
    noise = np.random.default_rng(seed).standard_normal(n + 1000)
    z = lfilter([1.0], [1.0, -a1, -a2], noise)[1000:]
    rho = [1.0, a1 / (1 - a2)]
    while len(rho) < 4 * period:
        rho.append(a1 * rho[-1] + a2 * rho[-2])
    exact = -0.5 * np.log1p(-np.square(rho[1:]))  # I(τ) for τ = 1, 2, …
    first_minimum = int(np.flatnonzero(exact[1:] >= exact[:-1])[0] + 1)
    return z, first_minimum


LORENZ_STARTS = [(1.0, 1.0, 1.0), (1.0, 2.0, 3.0), (-5.0, 0.0, 20.0)]
LORENZ_DELAY = 9  # 0.18 s at dt 0.02: the first MI minimum of Lorenz x found in the literature


@pytest.mark.parametrize("rho", [0.5, 0.8, 0.95])
def test_histogram_mi_matches_the_gaussian_closed_form(rho):
    rng = np.random.default_rng(0)
    x = rng.standard_normal(200_000)
    y = rho * x + np.sqrt(1 - rho ** 2) * rng.standard_normal(len(x))
    exact = -0.5 * np.log(1 - rho ** 2)
    assert mutual_information(x, y, bins=64) == pytest.approx(exact, rel=0.04)
    assert mutual_information(x, y, bins=64) == pytest.approx(mutual_information(y, x, bins=64))


def test_mi_of_independent_series_is_small_and_of_a_copy_is_the_entropy():
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal(100_000), rng.standard_normal(100_000)
    assert mutual_information(x, y, bins=16) < 0.005
    u = rng.random(100_000)  # uniform: 16 equal-width bins carry log 16 nats
    assert mutual_information(u, u, bins=16) == pytest.approx(np.log(16), rel=0.01)


def test_delay_is_the_first_mi_minimum():
    rng = np.random.default_rng(2)
    t = np.arange(600)
    z = np.sin(2 * np.pi * t / 40) + 0.1 * rng.standard_normal(len(t))  # quarter period: 10 frames
    curve = mutual_information_curve(z, 20)
    tau = embedding_delay(z, 20)
    assert 6 <= tau <= 12
    assert curve[tau - 1] < curve[tau - 2] and curve[tau - 1] <= curve[tau]


@pytest.mark.parametrize("radius, period", [(0.9, 30), (0.95, 24), (0.97, 40), (0.98, 60)])
@pytest.mark.parametrize("seed", [0, 1])
def test_delay_matches_the_closed_form_first_minimum_of_a_gaussian_process(radius, period, seed):
    z, first_minimum = _ar2(radius, period, 20_000, seed)
    assert abs(embedding_delay(z, 4 * period - 2) - first_minimum) <= 1


@pytest.mark.slow
@pytest.mark.parametrize("start", LORENZ_STARTS, ids=lambda s: "start" + "_".join(f"{v:g}" for v in s))
def test_cao_e1_unfolds_lorenz_and_the_rule_picks_the_settled_dimension(start):
    """The attractor (dimension ≈ 2.06) is still folded at m = 2 and unfolded from m = 3 on."""
    e1 = cao_e1(_lorenz_x(start), LORENZ_DELAY, max_dim=7)
    assert e1[1] < 0.6 and e1[2] > 0.85  # E1(2) still rising; E1(3) near its plateau
    assert np.all(e1[3:] > 0.9)
    assert dimension_from_e1(e1) in (3, 4)


def test_the_settling_rule():
    assert dimension_from_e1([0.2, 0.5, 0.8, 0.93, 0.97, 0.98]) == 5  # E1(5) > 0.9 and E1(5) − E1(4) < 0.1
    assert dimension_from_e1([0.2, 0.4, 0.6]) == 3  # never settles: the largest known


def test_delay_vectors_and_the_multivariate_stack():
    z = np.arange(10.0)
    np.testing.assert_array_equal(delay_vectors(z, 2, 3)[:2], [[0, 2, 4], [1, 3, 5]])
    assert delay_vectors(z, 2, 3).shape == (6, 3)
    Z = np.column_stack([np.arange(10.0), 100 + np.arange(10.0)])
    X = multivariate_embedding(Z, [1, 3], 3)
    assert X.shape == (4, 2, 3)  # T' = 10 − (3 − 1)·3
    np.testing.assert_array_equal(X[1, 0], [1, 2, 3])
    np.testing.assert_array_equal(X[1, 1], [101, 104, 107])
    with pytest.raises(InputError, match="needs at least 7"):
        delay_vectors(np.arange(6.0), 3, 3)


def test_minimum_common_dimension_over_a_training_set():
    rng = np.random.default_rng(3)
    t = np.arange(300)
    sequences = [np.column_stack([np.sin(2 * np.pi * t / p + rng.uniform(0, 6)) + 0.02 * rng.standard_normal(300),
                                  np.cos(2 * np.pi * t / (p / 2)) + 0.02 * rng.standard_normal(300)])
                 for p in (30, 36, 40)]
    delays = [[embedding_delay(Z[:, k], 15) for k in range(2)] for Z in sequences]
    m, e1 = minimum_common_dimension(sequences, delays, max_dim=6)
    assert 3 <= m <= 5
    assert e1[m - 1] > 0.9 and e1[m - 1] - e1[m - 2] < 0.1  # the rule holds where it stops …
    assert not any(e1[k] > 0.9 and e1[k] - e1[k - 1] < 0.1 for k in range(1, m - 1))  # … and not before


def test_bad_series_give_messages():
    with pytest.raises(InputError, match="constant"):
        embedding_delay(np.ones(50))
    with pytest.raises(InputError, match="NaN"):
        embedding_delay(np.r_[np.arange(20.0), np.nan])
    with pytest.raises(InputError, match="at least 3"):
        embedding_delay(np.arange(2.0))
    good = np.column_stack([np.sin(np.arange(80) / 3), np.ones(80)])
    with pytest.raises(InputError, match="constant over all training data.*speed"):
        Embedder(m=3).fit([good], names=["angle", "speed"])
    embedder = Embedder(m=3).fit([good[:, :1]])
    with pytest.raises(InputError, match=f"needs at least {embedder.min_length}"):
        embedder.embed(good[:embedder.min_length - 1, :1])
