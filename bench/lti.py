"""LTI helpers shared by plant families: realisations of transfer functions."""

from __future__ import annotations

import numpy as np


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
