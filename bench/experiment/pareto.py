"""Pareto fronts of a multi-objective run and their indicators: hypervolume, attainment surfaces, knee.

Conventions (they hold for every function here):

* Objective values are an ``(n, m)`` array, one row a candidate, one column a
  criterion, every criterion minimised.
* A row with a NaN or an infinite value (an unstable candidate, a failed
  evaluation) is never on a front and counts in no indicator.
* Dominance: ``a`` dominates ``b`` when ``a <= b`` in every criterion and
  ``a < b`` in one. A front is the set of rows no other row dominates, each
  distinct point once: of identical rows only the first is on it.
* Normalisation maps the ideal point to 0 and the nadir point to 1 in every
  criterion; hypervolumes of different runs are compared in that space against
  the reference point ``1 + 1/H`` in every criterion (Ishibuchi, Imada,
  Setoguchi & Nojima 2018, "How to specify a reference point in hypervolume
  calculation for fair performance comparison", Evolutionary Computation
  26(3)), ``H = 10`` by default: the usual 1.1.
* Attainment (Grunert da Fonseca, Fonseca & Hall 2001; López-Ibáñez, Paquete &
  Stützle 2010): a front attains a point ``z`` when one of its points weakly
  dominates ``z`` (``<=`` in every criterion). Of ``r`` fronts (one a seed),
  the ``level`` % attainment surface bounds the points attained by at least
  ``ceil(level r / 100)`` fronts (moocore's rounding, with a tolerance of
  sqrt(machine epsilon)): with two fronts, 50 % is the front of their union and
  100 % the points both attain.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

import moocore
import numpy as np

from bench.model.errors import UsageError
from bench.tuning import dominance
from bench.tuning.dominance import Normalisation

DEFAULT_DIVISIONS = 10
# moocore computes attainment functions in 2 and 3 criteria, their differences in 2
ATTAINMENT_CRITERIA = (2, 3)


def _objectives(F, name: str = "objective values") -> np.ndarray:
    """``F`` as a float array of shape ``(n, m)``, ``m >= 1``, or a UsageError."""
    try:
        values = np.asarray(F, dtype=float)
    except (TypeError, ValueError) as error:
        raise UsageError(f"{name} must be an (n, m) array of numbers: {error}") from None
    if values.ndim != 2 or values.shape[1] < 1:
        raise UsageError(f"{name} must be an (n, m) array with m >= 1 criteria, got shape {values.shape}")
    return values


def _point(point, m: int, name: str) -> np.ndarray:
    """A finite point of ``m`` criteria (a scalar stands for the same value in each), or a UsageError."""
    values = np.asarray(point, dtype=float)
    if values.ndim > 1 or values.size not in (1, m):
        raise UsageError(f"{name} must have {m} criteria, got shape {values.shape}")
    if not np.isfinite(values).all():
        raise UsageError(f"{name} must be finite, got {values.tolist()}")
    return np.broadcast_to(values, (m,)).copy()


def _fronts(fronts: Sequence, name: str) -> list[np.ndarray]:
    """``fronts`` as ``(n_i, m)`` float arrays of one ``m``, at least one, or a UsageError."""
    arrays = [_objectives(f, f"a front of {name}") for f in fronts]
    if not arrays or len({a.shape[1] for a in arrays}) > 1:
        raise UsageError(f"{name} must be one or more fronts of the same criteria, got {[a.shape for a in arrays]}")
    return arrays


def _finite_rows(F: np.ndarray) -> np.ndarray:
    return np.isfinite(F).all(axis=1)


def non_dominated(F) -> np.ndarray:
    """Which rows of ``F`` are on its Pareto front (minimisation).

    Parameters
    ----------
    F : array_like, shape (n, m)
        Objective values, one row a candidate.

    Returns
    -------
    ndarray of bool, shape (n,)
        True for a finite row no other finite row dominates; of identical such
        rows only the first.

    Examples
    --------
    >>> non_dominated([[1.0, 2.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0], [0.0, np.nan]]).tolist()
    [True, True, False, False, False]
    """
    F = _objectives(F)
    finite = _finite_rows(F)
    mask = np.zeros(len(F), dtype=bool)
    mask[finite] = dominance.non_dominated(F[finite])
    return mask


def reference_point(m: int, divisions: int = DEFAULT_DIVISIONS) -> np.ndarray:
    """The hypervolume reference point of the normalised space: ``1 + 1/divisions`` in each of ``m`` criteria.

    Ishibuchi et al. (2018) set ``r = 1 + 1/H``, ``H`` the divisions of the
    simplex lattice with about as many points as the compared fronts
    (``C(H + m - 1, m - 1)`` points); ``H = 10`` gives the usual 1.1.

    Examples
    --------
    >>> reference_point(2).tolist(), reference_point(3, divisions=4).tolist()
    ([1.1, 1.1], [1.25, 1.25, 1.25])
    """
    if m < 1 or divisions < 1:
        raise UsageError(f"a reference point needs m >= 1 criteria and divisions >= 1, got m={m}, divisions={divisions}")
    return np.full(m, 1.0 + 1.0 / divisions)


def normalise(F, ideal, nadir) -> np.ndarray:
    """``F`` with ``ideal`` mapped to 0 and ``nadir`` to 1 in every criterion.

    A criterion's scale is at least a millionth of ``max(|ideal|, |nadir|)``, 1
    where both are 0 (:attr:`~bench.tuning.dominance.Normalisation.span`).
    Non-finite values stay non-finite.

    Examples
    --------
    >>> normalise([[1.0, 10.0], [3.0, 30.0], [2.0, np.inf]], ideal=[1.0, 10.0], nadir=[3.0, 30.0]).tolist()
    [[0.0, 0.0], [1.0, 1.0], [0.5, inf]]
    """
    F = _objectives(F)
    m = F.shape[1]
    return Normalisation(_point(ideal, m, "ideal point"), _point(nadir, m, "nadir point"))(F)


def normalisation_of(fronts: Sequence) -> Normalisation:
    """The ideal and nadir points of the front of the union of ``fronts`` (e.g. every run on one problem).

    Examples
    --------
    >>> scale = normalisation_of([[[1.0, 4.0], [3.0, 2.0]], [[2.0, 1.0], [5.0, 5.0]]])
    >>> scale.ideal.tolist(), scale.nadir.tolist(), scale([[1.5, 2.5]]).tolist()
    ([1.0, 1.0], [2.0, 4.0], [[0.5, 0.5]])
    """
    union = np.vstack(_fronts(fronts, "the fronts to normalise by"))
    front = union[non_dominated(union)]
    if not len(front):
        raise UsageError("no finite objective values to normalise by")
    return Normalisation(front.min(axis=0), front.max(axis=0))


def _dominating(F: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """The finite rows of ``F`` strictly below ``ref`` in every criterion (the others add no volume)."""
    return F[_finite_rows(F) & (F < ref).all(axis=1)]


def hypervolume(F, ref) -> float:
    """The volume the rows of ``F`` dominate up to the reference point ``ref`` (exact, moocore).

    Rows that do not dominate ``ref`` (and non-finite rows) are ignored; no
    such row gives 0.

    Examples
    --------
    >>> hypervolume([[1.0, 2.0], [2.0, 1.0]], ref=[3.0, 3.0])
    3.0
    >>> hypervolume([[1.0, 2.0], [4.0, 0.0], [np.inf, 0.0]], ref=3.0)
    2.0
    """
    F = _objectives(F)
    ref = _point(ref, F.shape[1], "reference point")
    points = _dominating(F, ref)
    return float(moocore.hypervolume(points, ref=ref)) if len(points) else 0.0


def anytime_hypervolume(F_sequence, ref) -> np.ndarray:
    """The hypervolume of the front of the first ``k`` evaluations, for every ``k``: a run's best-so-far curve.

    Parameters
    ----------
    F_sequence : array_like, shape (n, m)
        Objective values in evaluation order.
    ref : array_like, shape (m,)
        The reference point (as in :func:`hypervolume`).

    Returns
    -------
    ndarray, shape (n,)
        Entry ``k - 1`` is ``hypervolume(F_sequence[:k], ref)``; non-decreasing.

    Notes
    -----
    The front is updated per evaluation and the volume recomputed only when it
    changes: in 2 criteria from the staircase in O(log n) amortised, else with
    moocore on the current front.

    Examples
    --------
    >>> anytime_hypervolume([[2.0, 2.0], [3.0, 3.0], [1.0, 2.0], [2.0, 1.0]], ref=[3.0, 3.0]).tolist()
    [1.0, 1.0, 2.0, 3.0]
    """
    F = _objectives(F_sequence)
    ref = _point(ref, F.shape[1], "reference point")
    adds_volume = _finite_rows(F) & (F < ref).all(axis=1)
    if F.shape[1] == 2:
        return _anytime_hypervolume_2d(F, ref, adds_volume)
    curve = np.zeros(len(F))
    front = np.empty((0, F.shape[1]))
    volume = 0.0
    for k, point in enumerate(F):
        if adds_volume[k] and not (front <= point).all(axis=1).any():
            front = np.vstack([front[~(point <= front).all(axis=1)], point])
            volume = float(moocore.hypervolume(front, ref=ref))
        curve[k] = volume
    return curve


def _anytime_hypervolume_2d(F: np.ndarray, ref: np.ndarray, adds_volume: np.ndarray) -> np.ndarray:
    """:func:`anytime_hypervolume` in 2 criteria: the front as a staircase, x increasing and y decreasing."""
    xs: list[float] = []
    ys: list[float] = []
    curve = np.zeros(len(F))
    volume = 0.0
    for k, (x, y) in enumerate(F.tolist()):
        before = bisect.bisect_right(xs, x)  # the front's points with x' <= x; the last one has their lowest y
        if adds_volume[k] and not (before and ys[before - 1] <= y):
            first = bisect.bisect_left(xs, x)
            last = first  # the point dominates the run of front points from first to last (excluded)
            while last < len(xs) and ys[last] >= y:
                last += 1
            right = xs[last] if last < len(xs) else ref[0]
            # the volume in the strip x..right, before (the steps of the points replaced) and after (one step)
            edges = [x, *xs[first:last], right]
            heights = [ys[first - 1] if first else ref[1], *ys[first:last]]
            covered = sum((b - a) * (ref[1] - h) for a, b, h in zip(edges[:-1], edges[1:], heights))
            volume += (right - x) * (ref[1] - y) - covered
            xs[first:last] = [x]
            ys[first:last] = [y]
        curve[k] = volume
    return curve


def _attainment_data(fronts: Sequence, name: str) -> tuple[np.ndarray, int]:
    """The finite rows of ``fronts`` with their front's number (from 1) as a last column, and the criteria.

    A front without a finite row stands as one point at infinity: it attains
    nothing, and still counts in the number of fronts.
    """
    arrays = _fronts(fronts, name)
    m = arrays[0].shape[1]
    if m not in ATTAINMENT_CRITERIA:
        raise UsageError(f"attainment functions take fronts of 2 or 3 criteria, {name} have {m}")
    rows = []
    for number, front in enumerate(arrays, start=1):
        points = front[_finite_rows(front)]
        points = points if len(points) else np.full((1, m), np.inf)
        rows.append(np.column_stack([points, np.full(len(points), number)]))
    return np.vstack(rows), m


def attainment_surface(fronts: Sequence, level: float) -> np.ndarray:
    """The ``level`` % attainment surface of ``fronts`` (one a seed): the points attained by at least that share.

    Parameters
    ----------
    fronts : sequence of array_like, shape (n_i, 2) or (n_i, 3)
        The fronts (or all evaluated points) of ``r`` runs.
    level : float
        In (0, 100]; a point is on the surface when it is minimal among the
        points attained by at least ``ceil(level r / 100)`` fronts.

    Returns
    -------
    ndarray, shape (k, m)
        The surface's points, mutually non-dominated, as moocore orders them
        (by the first criterion in 2 criteria).

    Examples
    --------
    >>> fronts = [[[1.0, 3.0], [3.0, 1.0]], [[2.0, 2.0]]]
    >>> attainment_surface(fronts, 50).tolist()
    [[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]]
    >>> attainment_surface(fronts, 100).tolist()
    [[2.0, 3.0], [3.0, 2.0]]
    """
    if not 0.0 < level <= 100.0:
        raise UsageError(f"an attainment level is a percentage in (0, 100], got {level}")
    data, m = _attainment_data(fronts, "the fronts")
    surface = moocore.eaf(data[:, :-1], data[:, -1], percentiles=[level])[:, :m]
    return surface[_finite_rows(surface)]


@dataclass(frozen=True, eq=False)
class AttainmentDifference:
    """The difference of two empirical attainment functions in 2 criteria, as rectangles of constant difference.

    Attributes
    ----------
    lower, upper : ndarray, shape (k, 2)
        The lower-left and upper-right corners of each rectangle (an upper
        corner may be infinite: the rectangle is unbounded there).
    difference : ndarray, shape (k,)
        In [-1, 1]: the share of the fronts of ``a`` that attain the
        rectangle's points minus that of ``b`` (positive in favour of ``a``).
        Outside every rectangle the difference is 0.
    """

    lower: np.ndarray
    upper: np.ndarray
    difference: np.ndarray


def eaf_difference(fronts_a: Sequence, fronts_b: Sequence) -> AttainmentDifference:
    """Where and by how much the attainment of fronts ``a`` and ``b`` differ (López-Ibáñez, Paquete & Stützle 2010).

    Parameters
    ----------
    fronts_a, fronts_b : sequence of array_like, shape (n_i, 2)
        The fronts of the runs (seeds) of two tuners, as many on each side.

    Returns
    -------
    AttainmentDifference
        The rectangles of moocore's ``eafdiff`` (what an EAF-difference plot
        fills) with the difference as a share of the runs.

    Examples
    --------
    >>> diff = eaf_difference([[[1.0, 2.0]]], [[[2.0, 1.0]]])
    >>> diff.lower.tolist(), diff.upper.tolist(), diff.difference.tolist()
    ([[1.0, 2.0], [2.0, 1.0]], [[2.0, inf], [inf, 2.0]], [1.0, -1.0])
    """
    a, m_a = _attainment_data(fronts_a, "the first fronts")
    b, m_b = _attainment_data(fronts_b, "the second fronts")
    if m_a != 2 or m_b != 2 or len(fronts_a) != len(fronts_b):
        raise UsageError(f"an EAF difference compares as many fronts of 2 criteria on each side, got {len(fronts_a)} "
                         f"of {m_a} and {len(fronts_b)} of {m_b}")  # fmt: skip
    try:
        rectangles = moocore.eafdiff(a, b, rectangles=True)
    except ValueError as error:
        # moocore 0.3.2 fails to shape an empty result: identical fronts on both sides leave no rectangle
        if "size 0" not in str(error):
            raise
        rectangles = np.empty((0, 5))
    # a rectangle cornered at infinity is empty (it comes from the stand-in of an empty front)
    rectangles = rectangles[_finite_rows(rectangles[:, :2])]
    # moocore counts fronts (its default intervals: one per front of a side)
    return AttainmentDifference(rectangles[:, 0:2], rectangles[:, 2:4], rectangles[:, 4] / len(fronts_a))


def knee_point(F, ideal, nadir) -> int:
    """The index of the front's point closest (Euclidean) to the ideal point in normalised space.

    Of points at the same distance the first. The definition holds in any
    number of criteria: it is the compromise solution of compromise
    programming (Zeleny 1973) with the Euclidean norm.

    Examples
    --------
    >>> knee_point([[0.0, 10.0], [4.0, 4.0], [10.0, 0.0], [5.0, 5.0]], ideal=[0.0, 0.0], nadir=[10.0, 10.0])
    1
    """
    F = _objectives(F)
    front = np.flatnonzero(non_dominated(F))
    if not len(front):
        raise UsageError("a knee point needs at least one finite point")
    distance = np.linalg.norm(normalise(F[front], ideal, nadir), axis=1)
    return int(front[np.argmin(distance)])
