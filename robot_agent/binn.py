"""Bio-inspired neural network (BINN) activity landscape of Yang & Luo (2004).

Every coverage cell i is a neuron whose activity x_i follows the shunting equation

    dx_i/dt = -A x_i + (B - x_i) ([I_i]+ + sum_j w_ij [x_j]+) - (D + x_i) [I_i]-

with external input I_i = +E for an uncovered cell, -E for an obstacle or a peer
robot and 0 for a covered cell, [a]+ = max(a, 0), [a]- = max(-a, 0), and lateral
weights w_ij = mu / |q_i - q_j| over the 8 lattice neighbours (|q_i - q_j| is 1 or
sqrt 2 cells).  Uncovered cells attract globally through the lateral spread;
obstacles repel only locally.

Holding the neighbours' activity fixed over a step dt, the equation is linear in x_i:
with excitation S_e = [I_i]+ + sum_j w_ij [x_j]+ and inhibition S_i = [I_i]-,

    dx_i/dt = (B S_e - D S_i) - (A + S_e + S_i) x_i,

so the step is integrated exactly:

    x* = (B S_e - D S_i) / (A + S_e + S_i),   x <- x* + (x - x*) exp(-(A + S_e + S_i) dt).

Activity stays inside [-D, B] for any dt.  Far from uncovered cells the landscape
decays like (mu / A)^distance, so it carries no usable gradient after a few dozen
cells: the planner escapes such "deadlocks" by a shortest path instead (see
``robot_agent.planner``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class BinnParams:
    """Parameters of the shunting network and of the next-cell choice.

    Defaults are the literature values (Yang & Luo 2004; Lin 2019).

    Attributes:
        A: passive decay rate of activity [1/s].
        B: upper bound of activity.
        D: magnitude of the lower bound of activity (x >= -D).
        E: magnitude of the external input of uncovered cells (+E) and obstacles (-E).
        mu: lateral connection strength; w_ij = mu / |q_i - q_j| [1/cell].
        c: weight of the turn term y_j = 1 - |dpsi_j| / pi in the next-cell choice.
        dt: integration step of one activity update [s].
        window: half size [cells] of the local update around the robot.
    """

    A: float = 50.0
    B: float = 1.0
    D: float = 1.0
    E: float = 100.0
    mu: float = 0.7
    c: float = 0.5
    dt: float = 0.1
    window: int = 3

    def __post_init__(self) -> None:
        for name in ("A", "B", "D", "E", "mu", "dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"BINN parameter {name} must be > 0, got {getattr(self, name)}")
        if self.c < 0:
            raise ValueError(f"BINN parameter c must be >= 0, got {self.c}")
        if self.window < 1:
            raise ValueError(f"BINN local window must be >= 1 cell, got {self.window}")


def external_input(blocked: np.ndarray, covered: np.ndarray, E: float) -> np.ndarray:
    """I over the lattice: +E uncovered, 0 covered, -E where ``blocked`` (obstacle or peer)."""
    inputs = np.where(covered, 0.0, E)
    inputs[blocked] = -E
    return inputs


@numba.njit(cache=True, fastmath=True)
def _step_rows(x, inputs, out, A, B, D, mu, dt, i, c0, c1):
    """The exact step of row i, columns c0:c1 (neighbours outside the lattice count 0)."""
    h, w = x.shape
    w_diag = mu / np.sqrt(2.0)
    up = i - 1 >= 0
    down = i + 1 < h
    for j in range(c0, c1):
        left = j - 1 >= 0
        right = j + 1 < w
        edge = 0.0
        diag = 0.0
        if left:
            edge += max(x[i, j - 1], 0.0)
        if right:
            edge += max(x[i, j + 1], 0.0)
        if up:
            edge += max(x[i - 1, j], 0.0)
            if left:
                diag += max(x[i - 1, j - 1], 0.0)
            if right:
                diag += max(x[i - 1, j + 1], 0.0)
        if down:
            edge += max(x[i + 1, j], 0.0)
            if left:
                diag += max(x[i + 1, j - 1], 0.0)
            if right:
                diag += max(x[i + 1, j + 1], 0.0)
        external = inputs[i, j]
        s_e = mu * edge + w_diag * diag + max(external, 0.0)
        s_i = max(-external, 0.0)
        rate = A + s_e + s_i
        x_star = (B * s_e - D * s_i) / rate
        out[i, j] = x_star + (x[i, j] - x_star) * np.exp(-rate * dt)


@numba.njit(cache=True, fastmath=True)
def shunting_step_window(x, inputs, out, A, B, D, mu, dt, r0, r1, c0, c1):
    """Exact step of rows r0:r1, columns c0:c1 of ``x`` into ``out`` (Jacobi)."""
    for i in range(r0, r1):
        _step_rows(x, inputs, out, A, B, D, mu, dt, i, c0, c1)


@numba.njit(cache=True, fastmath=True, parallel=True)
def _shunting_step_parallel(x, inputs, out, A, B, D, mu, dt):
    for i in numba.prange(x.shape[0]):
        _step_rows(x, inputs, out, A, B, D, mu, dt, i, 0, x.shape[1])


def activity_step(x: np.ndarray, inputs: np.ndarray, params: BinnParams,
                  dt: float | None = None) -> np.ndarray:
    """One exact shunting step of the whole lattice (Jacobi: neighbours from the old x)."""
    out = np.empty_like(x)
    _shunting_step_parallel(x, inputs, out, params.A, params.B, params.D, params.mu,
                            params.dt if dt is None else dt)
    return out


@numba.njit(cache=True)
def local_step_inplace(x, inputs, r, c, half, A, B, D, mu, dt):
    """Exact shunting step of the window of half size ``half`` around (r, c), in place.

    The window is stepped as a Jacobi update that sees its true neighbours (a one-cell
    border is read, not written); cells outside the window keep their activity.
    """
    h, w = x.shape
    r0, r1 = max(r - half, 0), min(r + half + 1, h)
    c0, c1 = max(c - half, 0), min(c + half + 1, w)
    pr0, pr1 = max(r0 - 1, 0), min(r1 + 1, h)
    pc0, pc1 = max(c0 - 1, 0), min(c1 + 1, w)
    sub = x[pr0:pr1, pc0:pc1].copy()
    out = sub.copy()
    shunting_step_window(sub, inputs[pr0:pr1, pc0:pc1], out, A, B, D, mu, dt,
                         r0 - pr0, r1 - pr0, c0 - pc0, c1 - pc0)
    x[r0:r1, c0:c1] = out[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0]


def local_activity_step(x: np.ndarray, inputs: np.ndarray, params: BinnParams,
                        centre: tuple[int, int], half: int | None = None) -> None:
    """Exact shunting step of the window around ``centre``, in place.

    This is what the robot needs to choose its next cell, at a cost independent of
    the map size.
    """
    half = params.window if half is None else half
    local_step_inplace(x, inputs, int(centre[0]), int(centre[1]), half, params.A, params.B,
                       params.D, params.mu, params.dt)


def equilibrium_activity(inputs_value: float, lateral: float, params: BinnParams) -> float:
    """x* of a cell with input I and lateral excitation sum_j w_ij [x_j]+ (for tests/docs)."""
    s_e = lateral + max(inputs_value, 0.0)
    s_i = max(-inputs_value, 0.0)
    return (params.B * s_e - params.D * s_i) / (params.A + s_e + s_i)
