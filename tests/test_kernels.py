"""The engine's kernel building blocks: Routh-Hurwitz, the small expm, and batch independence.

Every batched kernel runs samples outer and candidates inner, in blocks, with
several loop orders; a candidate's results must not depend on the batch it is in.
"""

import numpy as np
import pytest
import scipy.linalg

from bench.simulation import engine
from bench.loop.fuzzy import default_scaling
from bench.model.registry import make_plant


@pytest.mark.parametrize(
    ("poly", "stable"),
    [([1, 3, 3, 1], True), ([-1, -1], True), ([0, 0, 1, 2], True), ([1, 0, 1], False), ([1, 1, 1, 1], False),
     ([1, -1, 1], False), ([1, 2, 0], False), ([1.0], True), ([0.0], False), ([1, 1, 4, 6], False)],
)  # fmt: skip
def test_hurwitz_on_polynomials_with_known_roots(poly, stable):
    assert engine.hurwitz(np.array(poly, dtype=float)) is stable


@pytest.mark.parametrize("plant", ["stepper", "ah-lag:n=4", "ah-lag:n=8", "ah-osc:w0=10", "ah-nmp:a=2"])
def test_closed_loop_stability_agrees_with_eigenvalues(plant):
    inst = make_plant(plant).instance()
    hi = inst.bounds[1]
    X = np.random.default_rng(7).uniform(-0.2 * hi, 3.0 * hi, size=(2000, 2))
    X[:50, 1] = 0.0  # a P controller: only the proportional loop is judged
    Acl = engine.closed_loop_matrices(inst.A, inst.B, inst.C, X[:, 0], X[:, 1])
    Acl[X[:, 1] == 0, -1, -1] = -1.0
    expected = np.max(np.linalg.eigvals(Acl).real, axis=1) < 0
    assert 0.01 < expected.mean() < 0.99  # both verdicts occur
    np.testing.assert_array_equal(engine.closed_loop_stable(inst.A, inst.B, inst.C, X[:, 0], X[:, 1]), expected)


def test_small_expm_matches_scipy():
    rng = np.random.default_rng(11)
    for size in (2, 4, 9):
        for scale in (1e-4, 1e-1, 1.0, 20.0):
            M = scale * rng.standard_normal((size, size))
            ref = scipy.linalg.expm(M)
            np.testing.assert_allclose(engine.expm_small(M), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def one_at_a_time(inst, X, **kw):
    sims = [engine.simulate(inst, x[None], **kw) for x in X]
    return np.vstack([s.integrals for s in sims]), np.concatenate([s.stable for s in sims])


def maxima(sims):
    """The running maxima of one simulation, or of a list of one-candidate simulations, as (n, 3)."""
    sims = sims if isinstance(sims, list) else [sims]
    return np.vstack([np.column_stack([s.peak_u, s.y_max, s.y_min]) for s in sims])


@pytest.mark.parametrize(
    ("plant", "controller", "n"),
    [("stepper", "pi", engine.EXACT_BLOCK + engine.SIMD_WIDTH - 1),  # a wide block, then a narrow one
     ("ah-lag:n=4", "pi", 9), ("ah-fotd:T=1", "pi", engine.BLOCK + 3), ("stepper", "fuzzy-pi", engine.BLOCK + 3),
     ("ah-fotd:T=1", "fuzzy-pi", 5), ("grinding", "pi", 5)],
)  # fmt: skip
def test_results_do_not_depend_on_the_batch(plant, controller, n):
    inst = make_plant(plant).instance()
    lo, hi = inst.bounds
    X = np.random.default_rng(5).uniform(lo, 2.0 * hi, size=(n, 2))
    X[1:3] *= -1.0  # unstable, except where the current limit and the contact bound the loop
    X[3, 0] = np.nan
    if controller == "fuzzy-pi":
        X = np.hstack([X, np.tile(default_scaling(inst), (n, 1))])
    kw = {"controller": controller, "horizon": inst.horizon / 4}
    batch = engine.simulate(inst, X, **kw)
    integrals, stable = one_at_a_time(inst, X, **kw)
    assert 0 < stable.sum() < n
    np.testing.assert_array_equal(batch.stable, stable)
    np.testing.assert_array_equal(batch.integrals, integrals)
    stored = engine.simulate(inst, X, store=True, **kw)  # another loop order for the same arithmetic
    np.testing.assert_array_equal(stored.integrals, integrals)
    alone = maxima([engine.simulate(inst, x[None], **kw) for x in X])  # narrow blocks keep the maxima in scalars
    np.testing.assert_array_equal(maxima(batch), alone)
    np.testing.assert_array_equal(maxima(stored), alone)


def test_batched_schur_cohn_gives_the_scalar_verdicts():
    # real polynomials from roots scattered around the unit circle, some with leading zeros (lower degree)
    rng = np.random.default_rng(3)
    rows = []
    for _ in range(2 * engine.BLOCK + 7):
        roots = rng.uniform(0.6, 1.08, 6) * np.exp(1j * rng.uniform(0.0, np.pi, 6))
        p = np.real(np.poly(np.concatenate([roots, roots.conj()])))[: 13 - rng.integers(0, 3)]
        rows.append(np.concatenate([np.zeros(13 - len(p)), p]))
    coeffs = np.array(rows)
    scalar = np.zeros(len(coeffs), dtype=np.bool_)
    engine._schur_kernel(coeffs, scalar)
    assert 0.1 < scalar.mean() < 0.9 and (coeffs[:, 0] == 0).any()
    np.testing.assert_array_equal(engine.schur_stable(coeffs), scalar)
    roots_inside = np.array([np.all(np.abs(np.roots(np.trim_zeros(p, "f"))) < 1.0) for p in coeffs])
    np.testing.assert_array_equal(scalar, roots_inside)


def test_batched_schur_cohn_with_a_reflection_coefficient_of_one_in_the_block():
    # z^2 + 1 (|k| = 1 exactly, roots on the circle) and z^3 - 1 next to stable polynomials in one block:
    # the batch keeps updating decided polynomials, which must not stop it with a division by zero
    coeffs = np.array([[0.0, 1.0, 0.0, 1.0], [1.0, 0.0, 0.0, -1.0], [1.0, -0.5, 0.06, 0.0], [1.0, 0.1, 0.0, 0.0]])
    scalar = np.zeros(len(coeffs), dtype=np.bool_)
    engine._schur_kernel(coeffs, scalar)
    assert scalar.tolist() == [False, False, True, True]
    np.testing.assert_array_equal(engine.schur_stable(coeffs), scalar)
    np.testing.assert_array_equal(engine.schur_stable(coeffs[1:]), scalar[1:])  # all of full degree: the batch alone
    inst = make_plant("ah-fotd").instance()
    assert engine.simulate(inst, [[0.0, 1.0], [0.0, -1e19]]).stable.tolist() == [True, False]


def test_a_kernels_inputs_have_one_numba_type_whatever_the_callers_arrays():
    """numba compiles a kernel once per argument type (tens of seconds on the exact path): a read-only, a strided
    or a writable array must reach it as the same type, a fixed PI's table as a schedule's, and any schedule's
    geometry as floats."""
    from numba import typeof

    from bench.loop.fuzzy import paper_schedule
    from bench.model.contracts import GainSchedule

    inst = make_plant("ah-lag:n=2").instance()
    writable = np.array([[1.0, 0.5], [2.0, 1.0]])
    frozen = writable.copy()
    frozen.flags.writeable = False
    types = {typeof(engine.exact_inputs(inst, X, inst.dt)[4]) for X in (writable, frozen, np.asfortranarray(writable))}
    assert len(types) == 1
    paper = paper_schedule()
    own = GainSchedule(paper.e_range, paper.ec_range, paper.kp_table.copy(), paper.ki_table.copy())
    assert own.kp_table.flags.writeable and not paper.kp_table.flags.writeable
    whole = GainSchedule((-1, 1), (-1, 1), own.kp_table, own.ki_table)  # ranges of ints
    arrays = [engine.schedule_arrays(s) for s in (None, paper, own, whole)]
    assert len({typeof(a[1]) for a in arrays}) == 1 and len({typeof(t) for a in arrays for t in a[2:]}) == 1
    column = np.ones((3, 2))[:, 0]
    assert not column.flags.c_contiguous
    engine.closed_loop_stable(inst.A, inst.B, inst.C, column, frozen[:, 1])
    assert {(sig[1].layout, sig[1].mutable, sig[2].mutable) for sig in engine._pi_hurwitz_kernel.signatures} == {
        ("C", False, False)
    }
    assert column.flags.writeable and not frozen.flags.writeable  # the callers' arrays keep their flags
