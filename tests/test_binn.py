"""The shunting-equation activity step (Yang & Luo 2004)."""

from __future__ import annotations

import numpy as np
import pytest

from robot_agent.binn import (
    BinnParams,
    activity_step,
    equilibrium_activity,
    external_input,
    local_activity_step,
)


def lateral(x: np.ndarray, mu: float) -> np.ndarray:
    """sum_j w_ij [x_j]+ over the 8 neighbours, written independently with padding."""
    p = np.pad(np.maximum(x, 0), 1)
    h, w = x.shape
    total = np.zeros_like(x)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            weight = mu / np.hypot(di, dj)
            total += weight * p[1 + di:1 + di + h, 1 + dj:1 + dj + w]
    return total


def rk4_frozen(x0, inputs, params, t_end, steps=20000):
    """Fine RK4 of dx/dt with the neighbours frozen at x0 (what the exact step solves)."""
    s_e = lateral(x0, params.mu) + np.maximum(inputs, 0)
    s_i = np.maximum(-inputs, 0)

    def f(x):
        return -params.A * x + (params.B - x) * s_e - (params.D + x) * s_i

    x = x0.copy()
    h = t_end / steps
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("dt", [0.001, 0.01, 0.1])
def test_exact_step_matches_fine_integration(dt):
    rng = np.random.default_rng(7)
    params = BinnParams()
    state = rng.integers(0, 3, (12, 9))
    inputs = np.choose(state, [params.E, 0.0, -params.E])
    x0 = rng.uniform(-0.5, 0.9, (12, 9))
    exact = activity_step(x0, inputs, params, dt)
    reference = rk4_frozen(x0, inputs, params, dt)
    assert np.max(np.abs(exact - reference)) < 1e-9


def test_activity_stays_bounded_and_settles_to_equilibrium():
    params = BinnParams()
    blocked = np.zeros((6, 6), dtype=bool)
    blocked[0, :] = True
    covered = np.zeros((6, 6), dtype=bool)
    covered[3:, :] = True
    inputs = external_input(blocked, covered, params.E)
    x = np.zeros((6, 6))
    for _ in range(200):
        x = activity_step(x, inputs, params, dt=1.0)
        assert x.min() >= -params.D and x.max() <= params.B
    # At the fixed point every cell satisfies x = x*(I, lateral(x)).
    lat = lateral(x, params.mu)
    expected = np.vectorize(lambda i, s: equilibrium_activity(i, s, params))(inputs, lat)
    assert np.allclose(x, expected, atol=1e-12)
    # Uncovered cells attract (x > 0), obstacles repel (x < 0), covered cells are near zero.
    assert (x[1:3] > 0.6).all() and (x[0] < -0.6).all() and (np.abs(x[4:]) < 0.05).all()


def test_covered_activity_decays_like_mu_over_a_per_cell():
    params = BinnParams()
    covered = np.ones((1, 40), dtype=bool)
    covered[0, 0] = False
    inputs = external_input(np.zeros_like(covered), covered, params.E)
    x = np.zeros((1, 40))
    for _ in range(100):
        x = activity_step(x, inputs, params, dt=1.0)
    ratio = x[0, 5:15] / x[0, 4:14]
    assert np.allclose(ratio, params.mu / params.A, rtol=0.05)
    assert x[0, 39] < 1e-60  # far away the landscape carries (almost) nothing: escape by paths


def test_local_step_equals_full_step_inside_its_window():
    rng = np.random.default_rng(11)
    params = BinnParams(window=2)
    inputs = np.choose(rng.integers(0, 3, (15, 15)), [params.E, 0.0, -params.E])
    x = rng.uniform(-0.5, 0.9, (15, 15))
    full = activity_step(x, inputs, params)
    local = x.copy()
    local_activity_step(local, inputs, params, (7, 3))
    assert np.allclose(local[5:10, 1:6], full[5:10, 1:6])
    outside = np.ones_like(x, dtype=bool)
    outside[5:10, 1:6] = False
    assert np.array_equal(local[outside], x[outside])


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="A must be > 0"):
        BinnParams(A=0)
    with pytest.raises(ValueError, match="c must be >= 0"):
        BinnParams(c=-1)
