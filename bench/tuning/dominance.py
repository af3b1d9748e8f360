"""Pareto dominance between criteria vectors, all minimised: the non-dominated filter, the normalisation of fronts.

``a`` dominates ``b`` when ``a <= b`` in every criterion and ``a < b`` in at
least one. A front is the set of rows no other row dominates, each distinct
point once: of identical rows only the first is on it (the convention of
:mod:`bench.experiment.pareto` too). A :class:`Normalisation` maps an ideal
point to 0 and a nadir point to 1 in every criterion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.model.errors import UsageError

# a spread of a criterion below this share of its magnitude is rounding, not a trade-off (the frequency peaks agree
# with independent code to about 3e-9, the integrals closer)
SPAN_FLOOR = 1e-6


def dominates(a, b) -> bool:
    """Whether the vector ``a`` dominates ``b``.

    Examples
    --------
    >>> dominates([1, 2], [1, 3]), dominates([1, 2], [1, 2]), dominates([1, 3], [2, 2])
    (True, False, False)
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all(a <= b) and np.any(a < b))


def non_dominated(F) -> np.ndarray:
    """Mask of the rows of ``F`` (shape (n, m), finite) that no other row dominates; of identical rows the first.

    moocore's filter (``is_nondominated`` without weakly dominated rows), in C.

    Examples
    --------
    >>> non_dominated([[1, 4], [2, 2], [3, 3], [4, 1], [2, 2]]).tolist()
    [True, True, False, True, False]
    """
    import moocore

    F = np.asarray(F, dtype=float)
    if F.ndim != 2:
        raise ValueError(f"criteria vectors must have shape (n, m), got {F.shape}")
    if not np.all(np.isfinite(F)):
        raise ValueError("the non-dominated filter takes finite vectors only")
    if not len(F):
        return np.zeros(0, dtype=bool)
    return np.asarray(moocore.is_nondominated(F, keep_weakly=False), dtype=bool)


@dataclass(frozen=True, eq=False)
class Normalisation:
    """The ideal and nadir points that map each criterion onto ``[0, 1]``: ideal to 0, nadir to 1.

    Attributes
    ----------
    ideal, nadir : ndarray, shape (m,)
        Finite, ``nadir >= ideal`` in every criterion (else a UsageError).

    Examples
    --------
    >>> scale = Normalisation(np.array([1.0, 1.0]), np.array([3.0, 1.0]))
    >>> scale.span.tolist()  # the second criterion has no spread: a millionth of its magnitude
    [2.0, 1e-06]
    >>> scale([[2.0, 1.0], [3.0, np.inf]]).tolist()
    [[0.5, 0.0], [1.0, inf]]
    """

    ideal: np.ndarray
    nadir: np.ndarray

    def __post_init__(self) -> None:
        ideal, nadir = np.asarray(self.ideal, dtype=float), np.asarray(self.nadir, dtype=float)  # no copy of a float array
        if ideal.ndim != 1 or nadir.shape != ideal.shape or not ideal.size:
            raise UsageError(
                f"ideal and nadir points must be two vectors of the same criteria, got {ideal.shape} and {nadir.shape}"
            )
        if not (np.isfinite(ideal).all() and np.isfinite(nadir).all()):
            raise UsageError(f"ideal and nadir points must be finite, got {ideal.tolist()} and {nadir.tolist()}")
        if (nadir < ideal).any():
            raise UsageError(f"nadir point {nadir.tolist()} is below the ideal point {ideal.tolist()} in a criterion")
        object.__setattr__(self, "ideal", ideal)
        object.__setattr__(self, "nadir", nadir)

    @property
    def span(self) -> np.ndarray:
        """``nadir - ideal``, at least :data:`SPAN_FLOOR` times ``max(|ideal|, |nadir|)``, and 1 where both are 0.

        A spread at rounding level is not amplified into the whole unit: where
        the front has no spread in a criterion, a point more than about a
        millionth of its magnitude above the ideal in it lies beyond a reference
        point of 1.1. The floor is relative, so the scale does not depend on the
        criterion's unit (but where ideal and nadir are both 0).
        """
        span = self.nadir - self.ideal
        floor = SPAN_FLOOR * np.maximum(np.abs(self.ideal), np.abs(self.nadir))
        return np.where(floor > 0, np.maximum(span, floor), 1.0)

    def __call__(self, F) -> np.ndarray:
        """``(F - ideal)/span``; non-finite values stay non-finite."""
        return (np.asarray(F, dtype=float) - self.ideal) / self.span
