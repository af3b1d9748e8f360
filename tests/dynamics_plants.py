"""A linear lag written as a nonlinear plant's dynamics (map and rate), for tests/test_dynamics.py.

The engine's digital LTI path (``simulate_sampled(..., digital=True)``) runs
the same loop on the same plant, so the two must agree.
"""

from bench.simulation.dynamics import jit

# x' = A x + B (u + d), y = C x with A = [[0, 1], [-2, -3]], B = [0, 2], C = [1, 0]: 2/((s+1)(s+2))


@jit
def lag_output(x, i, k, data):
    return x[0, i], x[0, i]


@jit
def lag_map(x, i, u, d, k, data, x_next):
    Phi, Gamma = data
    w = u + d
    for a in range(2):
        x_next[a, i] = Phi[a, 0] * x[0, i] + Phi[a, 1] * x[1, i] + Gamma[a] * w


@jit
def lag_rate(x, i, u, d, k, data, dxdt):
    dxdt[0, i] = x[1, i]
    dxdt[1, i] = -2.0 * x[0, i] - 3.0 * x[1, i] + 2.0 * (u + d)
