"""LTI helpers shared by plant families: realisations of transfer functions."""

from __future__ import annotations

import numpy as np
import scipy.linalg


def controllable_form(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical realisation (A, B, C) of a strictly proper SISO ``num/den``.

    Examples
    --------
    >>> A, B, C = controllable_form(np.array([1.0]), np.array([1.0, 3.0, 2.0]))
    >>> A.tolist(), B.ravel().tolist(), C.ravel().tolist()
    ([[0.0, 1.0], [-2.0, -3.0]], [0.0, 1.0], [1.0, 0.0])
    """
    num = np.trim_zeros(np.asarray(num, dtype=float), "f")
    den = np.asarray(den, dtype=float)
    n = len(den) - 1
    if len(num) > n:
        raise ValueError("the plant must be strictly proper")
    num, den = num / den[0], den / den[0]
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -den[::-1][:-1]
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    C = np.zeros((1, n))
    C[0, : len(num)] = num[::-1]
    return A, B, C


def balanced(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same SISO system under the diagonal state scaling that balances ``[[A, B], [C, 0]]``.

    ``(T^-1 A T, T^-1 B, C T)`` with ``T`` diagonal powers of two (LAPACK's
    balancing, so the scaling itself is exact): the transfer function is
    unchanged, and the entries of a stiff companion form (``1e10`` next to
    ``1``) come within a few orders of magnitude of each other, so norms
    measure the dynamics rather than the choice of states.

    Examples
    --------
    >>> A, B, C = balanced(np.array([[0.0, 1.0], [-1e8, -1e4]]), np.array([[0.0], [1.0]]), np.array([[1e8, 0.0]]))
    >>> float(abs(A).max()) < 1e5
    True
    """
    m = A.shape[0]
    S = np.zeros((m + 1, m + 1))
    S[:m, :m], S[:m, m], S[m, :m] = A, B[:, 0], C[0]
    _, (scale, _) = scipy.linalg.matrix_balance(S, permute=False, separate=True)
    t = scale[:m] / scale[m]
    return A * (1.0 / t)[:, None] * t[None, :], B / t[:, None], C * t[None, :]
