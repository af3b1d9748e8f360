"""Pareto fronts and their indicators against direct computations: rectangles, slabs, grid counts, brute-force dominance."""

import numpy as np
import pytest

from bench.model.errors import UsageError
from bench.experiment.pareto import (Normalisation, anytime_hypervolume, attainment_surface, eaf_difference, hypervolume, knee_point,
                                    non_dominated, normalisation_of, normalise, reference_point)  # fmt: skip


def brute_non_dominated(F):
    """O(n^2): finite, dominated by no finite row, and no earlier finite row equal to it."""
    F = np.asarray(F, dtype=float)
    finite = np.isfinite(F).all(axis=1)
    mask = np.zeros(len(F), dtype=bool)
    for i in np.flatnonzero(finite):
        others = F[finite & (np.arange(len(F)) != i)]
        dominated = ((others <= F[i]).all(axis=1) & (others < F[i]).any(axis=1)).any()
        duplicate = (F[:i][finite[:i]] == F[i]).all(axis=1).any()
        mask[i] = not dominated and not duplicate
    return mask


def area_by_rectangles(F, ref):
    """2-D hypervolume: the points sorted by the first criterion, one rectangle per step of the staircase."""
    P = np.array([p for p in np.asarray(F, dtype=float) if np.isfinite(p).all() and (p < ref).all()]).reshape(-1, 2)
    P = P[np.argsort(P[:, 0], kind="stable")]
    area, lowest = 0.0, ref[1]
    for (x, y), x_next in zip(P, [*P[1:, 0], ref[0]]):
        lowest = min(lowest, y)
        area += (x_next - x) * (ref[1] - lowest)
    return area


def volume_by_slabs(F, ref):
    """3-D hypervolume: sorted by the third criterion, each slab's area (2-D) of the points below it times its height."""
    P = np.array([p for p in np.asarray(F, dtype=float) if np.isfinite(p).all() and (p < ref).all()]).reshape(-1, 3)
    P = P[np.argsort(P[:, 2], kind="stable")]
    levels = [*P[:, 2], ref[2]]
    return sum(area_by_rectangles(P[: i + 1, :2], ref[:2]) * (levels[i + 1] - levels[i]) for i in range(len(P)))


def volume_by_grid(F, ref, cells=64):
    """Any m: the share of a midpoint grid over [min(F), ref] that a point weakly dominates, times the box's volume."""
    F = np.asarray(F, dtype=float)
    low = F.min(axis=0)
    axes = [lo + (np.arange(cells) + 0.5) * (r - lo) / cells for lo, r in zip(low, ref)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(ref))
    covered = np.zeros(len(grid), dtype=bool)
    for p in F:
        covered |= (p <= grid).all(axis=1)
    return covered.mean() * np.prod(np.asarray(ref) - low)


def random_points(rng, n, m, decimals=None):
    """Points on and behind a concave front in [0, 1.2]^m, some beyond the reference 1, some not finite."""
    direction = np.abs(rng.normal(size=(n, m)))
    F = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(0.9, 1.2, size=(n, 1))
    F[rng.random(n) < 0.05] = np.nan
    F[rng.random(n) < 0.05, 0] = np.inf
    return F if decimals is None else np.round(F, decimals)


def attained_share(fronts, z):
    """The share of fronts with a point weakly dominating z (brute force)."""
    return np.mean([(np.asarray(f) <= z).all(axis=1).any() for f in fronts])


# ------------------------------------------------------------------ non_dominated


@pytest.mark.parametrize("m", [2, 3])
def test_non_dominated_is_the_brute_force_front_on_data_with_ties(m):
    rng = np.random.default_rng(m)
    for _ in range(20):
        F = rng.integers(0, 4, size=(40, m)).astype(float)
        F[rng.random(40) < 0.1] = np.nan
        F[rng.random(40) < 0.1, -1] = -np.inf
        np.testing.assert_array_equal(non_dominated(F), brute_non_dominated(F))


def test_non_dominated_keeps_the_first_of_identical_rows_and_never_a_non_finite_one():
    F = [[2.0, 2.0], [1.0, 3.0], [2.0, 2.0], [-np.inf, 0.0], [0.0, np.nan], [3.0, 1.0], [3.0, 1.0]]
    assert non_dominated(F).tolist() == [True, True, False, False, False, True, False]
    assert non_dominated(np.empty((0, 2))).tolist() == []
    assert non_dominated([[np.nan, 1.0]]).tolist() == [False]


# ------------------------------------------------------------------ normalisation


def test_normalise_maps_ideal_to_zero_and_nadir_to_one_and_scales_a_degenerate_criterion_by_its_magnitude():
    F = [[1.0, 5.0, 7.0], [3.0, 25.0, 7.0], [2.0, 15.0, 9.0]]
    np.testing.assert_allclose(normalise(F, [1.0, 5.0, 7.0], [3.0, 25.0, 7.0]), [[0, 0, 0], [1, 1, 0], [0.5, 0.5, 2 / 7e-6]])
    # a criterion at 0 everywhere has no magnitude to scale by: it is only shifted
    np.testing.assert_allclose(normalise([[1.0, 0.5]], [0.0, 0.0], [2.0, 0.0]), [[0.5, 0.5]])


def test_a_spread_at_rounding_level_is_not_amplified_and_the_scale_does_not_depend_on_a_criterion_unit():
    # a criterion whose front spreads by rounding only (Mks at 1.04, 4e-11 apart), and one without any spread
    ideal, nadir = np.array([0.002, 1.04 - 4e-11, 3.0]), np.array([0.2, 1.04, 3.0])
    F = np.array([[0.1, 1.04 - 2e-11, 3.0], [0.1, 1.2, 3.0 * (1 + 5e-7)]])
    scale = Normalisation(ideal, nadir)
    Z = scale(F)
    assert abs(Z[0, 1]) < 1e-4 and Z[1, 1] == pytest.approx(0.16 / 1.04e-6) and Z[1, 2] == pytest.approx(0.5)
    # a small spread that is real (1e-5 of the value) is the span as it is
    assert Normalisation(np.array([1.0]), np.array([1.0 + 1e-5])).span.tolist() == [pytest.approx(1e-5, rel=1e-9)]
    for unit in (1e-9, 1e6):  # the same criteria in another unit, the one without spread too: the same values
        scaled = np.array([1.0, unit, unit])
        np.testing.assert_allclose(Normalisation(ideal * scaled, nadir * scaled)(F * scaled), Z, rtol=1e-6, atol=1e-8)


def test_normalisation_of_fronts_takes_the_ideal_and_nadir_of_their_union_front():
    # the union front is (0, 4), (1, 1), (4, 0); (3, 3) and (5, 5) are dominated, the inf row is not finite
    scale = normalisation_of([[[0.0, 4.0], [3.0, 3.0]], [[1.0, 1.0], [4.0, 0.0], [5.0, 5.0], [-np.inf, -1.0]]])
    assert scale.ideal.tolist() == [0.0, 0.0] and scale.nadir.tolist() == [4.0, 4.0]
    np.testing.assert_allclose(scale([[1.0, 1.0], [4.4, 4.4]]), [[0.25, 0.25], [1.1, 1.1]])


def test_reference_point_is_one_plus_one_over_the_divisions():
    np.testing.assert_allclose(reference_point(3), [1.1, 1.1, 1.1])
    np.testing.assert_allclose(reference_point(2, divisions=99), [1 + 1 / 99] * 2)


@pytest.mark.parametrize("ideal, nadir", [([0.0, 1.0], [1.0, 0.0]), ([0.0, np.nan], [1.0, 1.0]), ([0.0, 0.0, 0.0], [1.0, 1.0])])
def test_a_malformed_normalisation_is_a_usage_error(ideal, nadir):
    with pytest.raises(UsageError):
        normalise([[0.5, 0.5]], ideal, nadir)
    with pytest.raises(UsageError):
        Normalisation(np.asarray(ideal), np.asarray(nadir))


def test_normalising_by_no_finite_point_is_a_usage_error():
    with pytest.raises(UsageError, match="no finite"):
        normalisation_of([[[np.nan, 1.0]]])
    with pytest.raises(UsageError):
        normalisation_of([])
    with pytest.raises(UsageError):
        normalisation_of([[[1.0, 2.0]], [[1.0, 2.0, 3.0]]])


# ------------------------------------------------------------------ hypervolume


@pytest.mark.parametrize("F, ref, volume", [
    ([[1.0, 2.0], [2.0, 1.0]], [3.0, 3.0], 3.0),
    ([[1.0, 2.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]], [3.0, 3.0], 3.0),   # dominated and repeated points add nothing
    ([[0.0, 0.0, 0.0]], [1.0, 2.0, 3.0], 6.0),
    # three unit-offset boxes of 4 in [0, 2]^3: 3 x 4 - 3 x 2 (pairwise) + 1 (triple)
    ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [2.0, 2.0, 2.0], 7.0),
    ([[1.0, 3.0], [3.0, 1.0], [0.0, np.inf], [np.nan, 0.0]], [3.0, 3.0], 0.0),  # on or beyond the reference, not finite
    (np.empty((0, 3)), [1.0, 1.0, 1.0], 0.0),
])  # fmt: skip
def test_hypervolume_of_hand_made_fronts(F, ref, volume):
    assert hypervolume(F, ref) == pytest.approx(volume, abs=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_hypervolume_2d_is_the_sum_of_the_staircase_rectangles(seed):
    rng = np.random.default_rng(seed)
    F = random_points(rng, 60, 2)
    ref = np.array([1.0, 1.1])
    assert hypervolume(F, ref) == pytest.approx(area_by_rectangles(F, ref), rel=1e-12)
    assert hypervolume(F, ref) == pytest.approx(volume_by_grid(F[np.isfinite(F).all(axis=1)], ref, cells=400), rel=0.01)


@pytest.mark.parametrize("seed", range(5))
def test_hypervolume_3d_is_the_sum_of_its_slabs_and_the_grid_count(seed):
    rng = np.random.default_rng(seed)
    F = random_points(rng, 40, 3)
    ref = np.array([1.0, 1.1, 1.05])
    volume = hypervolume(F, ref)
    assert volume > 0.1
    assert volume == pytest.approx(volume_by_slabs(F, ref), rel=1e-12)
    assert volume == pytest.approx(volume_by_grid(F[np.isfinite(F).all(axis=1)], ref), rel=0.03)
    assert volume == pytest.approx(hypervolume(F[non_dominated(F)], ref), rel=1e-12)


def test_hypervolume_of_malformed_values_or_reference_point_is_a_usage_error():
    with pytest.raises(UsageError):
        hypervolume([[1.0, 2.0]], [3.0, 3.0, 3.0])
    with pytest.raises(UsageError):
        hypervolume([[1.0, 2.0]], [3.0, np.inf])
    with pytest.raises(UsageError):
        hypervolume([1.0, 2.0], [3.0, 3.0])
    with pytest.raises(UsageError):
        hypervolume([[1.0, 2.0], [1.0]], [3.0, 3.0])


# ------------------------------------------------------------------ anytime hypervolume


@pytest.mark.parametrize("m, decimals", [(2, None), (2, 1), (3, None), (3, 1), (4, 1)])
def test_anytime_hypervolume_is_the_hypervolume_of_the_front_of_every_prefix(m, decimals):
    rng = np.random.default_rng(10 + m)
    F = random_points(rng, 150, m, decimals)  # rounded values: repeated points and ties in a criterion
    ref = np.full(m, 1.05)
    curve = anytime_hypervolume(F, ref)
    expected = [hypervolume(F[:k][non_dominated(F[:k])], ref) for k in range(1, len(F) + 1)]
    np.testing.assert_allclose(curve, expected, rtol=1e-12, atol=1e-15)
    assert (np.diff(curve) >= 0).all() and curve[-1] > curve[0]


def test_anytime_hypervolume_by_hand():
    sequence = [[np.nan, 0.0], [2.0, 2.0], [4.0, 0.0], [2.0, 1.0], [1.0, 3.0], [1.0, 2.0], [0.0, 2.5], [0.5, 0.5]]
    # (2, 2): 1; (4, 0) beyond; (2, 1) replaces (2, 2): 2; (1, 3) on the reference; (1, 2) adds 1; (0, 2.5) adds 0.5;
    # (0.5, 0.5) replaces (1, 2) and (2, 1): 2.5 x 2.5 and the strip of (0, 2.5) left of it, 0.25
    assert anytime_hypervolume(sequence, [3.0, 3.0]).tolist() == [0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.5, 6.5]
    assert anytime_hypervolume(np.empty((0, 2)), [1.0, 1.0]).shape == (0,)


# ------------------------------------------------------------------ attainment surfaces


@pytest.mark.parametrize("m", [2, 3])
def test_the_full_attainment_surface_of_identical_fronts_is_that_front(m):
    F = random_points(np.random.default_rng(m), 30, m)
    front = F[non_dominated(F)]
    surface = attainment_surface([F, F.copy(), F[::-1]], 100)
    np.testing.assert_array_equal(surface[np.lexsort(surface.T)], front[np.lexsort(front.T)])


def test_attainment_surfaces_of_two_fronts_are_their_union_front_and_what_both_attain():
    A, B = [[1.0, 4.0], [3.0, 2.0], [4.0, 4.0]], [[2.0, 3.0], [5.0, 1.0]]
    # at 50 % a point is attained by one front of two: the front of the union (the best of both)
    assert attainment_surface([A, B], 50).tolist() == [[1.0, 4.0], [2.0, 3.0], [3.0, 2.0], [5.0, 1.0]]
    union = np.vstack([A, B])
    assert attainment_surface([A, B], 50).tolist() == sorted(union[non_dominated(union)].tolist())
    assert attainment_surface([A, B], 1).tolist() == attainment_surface([A, B], 50).tolist()
    # at 100 % by both: the minimal componentwise maxima of a point of each
    assert attainment_surface([A, B], 100).tolist() == [[2.0, 4.0], [3.0, 3.0], [5.0, 2.0]]
    assert attainment_surface([A, B], 51).tolist() == attainment_surface([A, B], 100).tolist()


@pytest.mark.parametrize("m, level", [(2, 100 / 3), (2, 50), (2, 90), (3, 20), (3, 60), (3, 100)])
def test_an_attainment_surface_bounds_the_points_attained_by_its_share_of_fronts(m, level):
    rng = np.random.default_rng(int(level) + m)
    fronts = [random_points(rng, int(rng.integers(3, 12)), m) for _ in range(5)]
    surface = attainment_surface(fronts, level)
    share = np.ceil(level * 5 / 100 - 1e-9) / 5
    for z in rng.uniform(0.0, 1.3, size=(400, m)):
        assert (surface <= z).all(axis=1).any() == (attained_share(fronts, z) >= share)
    assert non_dominated(surface).all()


def test_a_front_without_finite_points_attains_nothing_and_still_counts():
    A = [[1.0, 2.0], [2.0, 1.0]]
    unstable = [[np.nan, 1.0], [np.inf, 0.0]]
    assert attainment_surface([A, unstable], 50).tolist() == A
    assert attainment_surface([A, unstable], 100).shape == (0, 2)


@pytest.mark.parametrize("fronts, level", [([[[1.0, 2.0]]], 0), ([[[1.0, 2.0]]], 101), ([[[1.0, 2.0]]], np.nan), ([], 50),
                                            ([[[1.0, 2.0, 3.0, 4.0]]], 50), ([[[1.0, 2.0]], [[1.0, 2.0, 3.0]]], 50)])  # fmt: skip
def test_a_malformed_attainment_request_is_a_usage_error(fronts, level):
    with pytest.raises(UsageError):
        attainment_surface(fronts, level)


# ------------------------------------------------------------------ EAF differences


def difference_at(diff, z):
    """The difference of the rectangle holding z in its interior (0 outside all), and how many hold it."""
    inside = (diff.lower < z).all(axis=1) & (z < diff.upper).all(axis=1)
    return (float(diff.difference[inside][0]) if inside.any() else 0.0), int(inside.sum())


def test_eaf_difference_of_fronts_against_themselves_is_zero_everywhere():
    fronts = [[[1.0, 3.0], [3.0, 1.0]], [[2.0, 2.0]], [[0.5, 4.0], [2.5, 2.5]]]
    diff = eaf_difference(fronts, fronts)
    assert len(diff.difference) > 0 and (diff.difference == 0).all()  # the regions attained by some fronts only
    assert len(eaf_difference([[[1.0, 2.0]]], [[[1.0, 2.0]]]).difference) == 0


def test_eaf_difference_of_two_single_points():
    diff = eaf_difference([[[1.0, 2.0]]], [[[2.0, 1.0]]])
    assert difference_at(diff, [1.5, 3.0]) == (1.0, 1)  # only a attains it
    assert difference_at(diff, [3.0, 1.5]) == (-1.0, 1)  # only b
    assert difference_at(diff, [3.0, 3.0])[0] == 0.0  # both
    assert difference_at(diff, [1.5, 1.5])[0] == 0.0  # neither


@pytest.mark.parametrize("seed", range(4))
def test_eaf_difference_is_the_difference_of_the_attained_shares_at_every_point(seed):
    rng = np.random.default_rng(seed)
    runs = int(rng.integers(1, 5))
    fronts_a = [random_points(rng, int(rng.integers(1, 8)), 2) for _ in range(runs)]
    fronts_b = [random_points(rng, int(rng.integers(1, 8)), 2) * 0.95 for _ in range(runs)]
    fronts_a[0] = np.array([[np.nan, np.nan]])  # an unstable run: it attains nothing
    diff = eaf_difference(fronts_a, fronts_b)
    assert np.isfinite(diff.lower).all() and (diff.upper > diff.lower).all() and (np.abs(diff.difference) <= 1).all()
    for z in rng.uniform(0.0, 1.3, size=(500, 2)):
        value, holders = difference_at(diff, z)
        assert holders <= 1
        assert value == pytest.approx(attained_share(fronts_a, z) - attained_share(fronts_b, z), abs=1e-12)


def test_eaf_difference_needs_as_many_fronts_of_two_criteria_on_each_side():
    with pytest.raises(UsageError):
        eaf_difference([[[1.0, 2.0]]], [[[1.0, 2.0]], [[2.0, 1.0]]])
    with pytest.raises(UsageError):
        eaf_difference([[[1.0, 2.0, 3.0]]], [[[1.0, 2.0, 3.0]]])


# ------------------------------------------------------------------ knee point


def test_knee_point_is_the_front_point_nearest_the_ideal_in_normalised_space():
    # normalised: (0, 1), (0.5, 0.5), (1, 0); raw, (2, 0) would be nearest the ideal (0, 0)
    F = [[0.0, 100.0], [1.0, 50.0], [2.0, 0.0], [np.nan, 0.0], [1.0, 60.0]]
    assert knee_point(F, ideal=[0.0, 0.0], nadir=[2.0, 100.0]) == 1
    assert knee_point(F, ideal=[0.0, 0.0], nadir=[1.0, 1.0]) == 2
    # ties: the first of the front (the repeated (1, 50) is not on it)
    assert knee_point([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]], ideal=[0.0, 0.0], nadir=[1.0, 1.0]) == 0
    with pytest.raises(UsageError):
        knee_point([[np.inf, 0.0]], ideal=[0.0, 0.0], nadir=[1.0, 1.0])


def test_the_best_tuners_and_the_knee_are_chosen_by_the_cost_the_statistics_rank():
    import pandas as pd
    from tests.synthetic import case_row

    from bench.reporting import tradeoffs

    # a's front has the lowest cost but breaks a constraint: ranked inf, so b and c are the two best, b's the knee
    rows = [case_row(t, "p", 0, "itse,Ms", "servo", c, 10) | {"constraints": "Ms<=1.2", "feasible": t != "a"}
            for t, c in (("a", 0.2), ("b", 0.5), ("c", 0.6))]  # fmt: skip
    runs = pd.DataFrame(rows)
    assert tradeoffs.best_tuners(runs, "itse,Ms") == ["b", "c"]
    fronts = pd.DataFrame([{"objective": "itse,Ms", "plant": "p", "tuner": t, "seed": 0, "controller": "pi", "kp": k,
                            "ki": 2.0, "itse": k, "Ms": 1.1, "knee": True} for t, k in (("a", 1.0), ("b", 3.0))])  # fmt: skip
    knees = tradeoffs.knee_table(runs.assign(hypervolume=0.5), fronts, "itse,Ms")
    assert knees[["tuner", "kp"]].values.tolist() == [["b", 3.0]]
