"""Peak sensitivities Ms, Mt, Mks of a batch: against a dense python-control reference, margins.py and the engine."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.optimize
from tests.conftest import lti_instance

from bench.simulation import engine
from bench.loop.margins import max_sensitivity
from bench.model.registry import make_plant
from bench.loop.sensitivity import PEAKS, is_stable, peaks, peaks_each

PLANTS = ["ah-lag:n=4", "ah-osc:w0=2", "ah-nmp:a=1", "ah-alpha:a=0.5", "stepper", "ah-fotd:T=1", "ah-sotd:T=1", "ah-int:n=1",
          "ah-fotd:T=10", "ah-osc:w0=10"]  # fmt: skip


def dense_reference(inst, kp: float, ki: float) -> np.ndarray:
    """(Ms, Mt, Mks): python-control's transfer function on 4,000 points per decade, each maximum polished by scipy.

    The delay enters as the exact factor e^(-jw L); the polish maximises the
    exact magnitude between the neighbours of the grid maximum (bounded Brent).
    """
    tf = control.ss2tf(inst.ss)
    G = lambda w: tf(1j * np.atleast_1d(w)).ravel() * np.exp(-1j * np.atleast_1d(w) * inst.delay)  # noqa: E731
    C = lambda w: kp + ki / (1j * np.atleast_1d(w))  # noqa: E731
    magnitudes = (lambda w: np.abs(1 / (1 + C(w) * G(w))), lambda w: np.abs(C(w) * G(w) / (1 + C(w) * G(w))),
                  lambda w: np.abs(C(w) / (1 + C(w) * G(w))))  # fmt: skip
    w = np.logspace(-4, 6, 40_001)
    if inst.delay:
        w = w[w < 300 / inst.delay]
    peaks_ = []
    for f in magnitudes:
        values = f(w)
        k = int(np.clip(np.argmax(values), 1, len(w) - 2))
        polish = scipy.optimize.minimize_scalar(lambda x, f=f: -f(np.exp(x))[0], bounds=(np.log(w[k - 1]), np.log(w[k + 1])),
                                                method="bounded", options={"xatol": 1e-12})  # fmt: skip
        peaks_.append(max(values[k], -polish.fun))
    return np.array([max(peaks_[0], 1.0), peaks_[1], max(peaks_[2], kp)])


def stable_candidates(inst, n: int, seed: int) -> np.ndarray:
    X = np.random.default_rng(seed).uniform(*inst.bounds, size=(20 * n, 2))
    return X[is_stable(inst, X)][:n]


@pytest.mark.parametrize("spec", PLANTS)
def test_peaks_agree_with_a_dense_reference_within_0_1_percent(spec):
    inst = make_plant(spec).instance()
    X = stable_candidates(inst, 12, seed=len(spec))
    got = np.stack([peaks(inst, X)[name] for name in PEAKS], axis=1)
    want = np.array([dense_reference(inst, kp, ki) for kp, ki in X])
    np.testing.assert_allclose(got, want, rtol=1e-3)


# loops whose peaks a coarse grid zoomed at its maximum alone got wrong: a sharp peak between grid points below a
# broader one (the resonances), and a slow closed-loop pole that puts the peak of |T| below the grid (the small ki)
HARD_LOOPS = [("ah-osc:w0=10", 0.5067, 2.537), ("ah-osc:w0=10", 1.0671, 3.8647), ("ah-osc:w0=1", 0.2993, 0.0549),
              ("ah-fotd:T=1", 1.06, 0.05)]  # fmt: skip


@pytest.mark.parametrize(("spec", "kp", "ki"), HARD_LOOPS)
def test_peaks_of_loops_with_a_secondary_or_a_slow_peak_agree_with_the_dense_reference(spec, kp, ki):
    inst = make_plant(spec).instance()
    got = peaks(inst, [[kp, ki]])
    np.testing.assert_allclose([got[name][0] for name in PEAKS], dense_reference(inst, kp, ki), rtol=1e-3)


@pytest.mark.parametrize("spec", ["ah-lag:n=3", "ah-fotd:T=1", "ah-osc:w0=2", "stepper"])
def test_ms_agrees_with_the_margins_module(spec):
    inst = make_plant(spec).instance()
    X = stable_candidates(inst, 6, seed=3)
    np.testing.assert_allclose(peaks(inst, X)["Ms"], [max_sensitivity(inst, kp, ki) for kp, ki in X], rtol=2e-4)


def test_pi_on_an_integrator_against_a_scalar_optimiser():
    """1/s with PI: S = s^2/(s^2 + kp s + ki), T = (kp s + ki)/(...), C S = s (kp s + ki)/(...), maximised by scipy."""
    inst = lti_instance([1.0], [1.0, 0.0], horizon=20.0, dt=1e-3)
    kp, ki = 0.8, 1.0  # damping 0.4: a resonant peak
    S = lambda w: w**2 / abs(ki - w**2 + 1j * kp * w)  # noqa: E731
    T = lambda w: abs(kp * 1j * w + ki) / abs(ki - w**2 + 1j * kp * w)  # noqa: E731
    KS = lambda w: w * abs(kp * 1j * w + ki) / abs(ki - w**2 + 1j * kp * w)  # noqa: E731
    peak = lambda f: -scipy.optimize.minimize_scalar(lambda w: -f(w), bounds=(0.1, 10), method="bounded",  # noqa: E731
                                                     options={"xatol": 1e-10}).fun  # fmt: skip
    got = peaks(inst, [[kp, ki]])
    assert got["Ms"][0] == pytest.approx(peak(S), rel=1e-6)
    assert got["Mt"][0] == pytest.approx(peak(T), rel=1e-6)
    assert got["Mks"][0] == pytest.approx(peak(KS), rel=1e-6)
    assert got["Mks"][0] > kp  # the resonance lifts |C S| above its high-frequency limit kp


def test_the_limit_as_w_goes_to_zero_is_taken_exactly():
    # 2/(s+1)^2: a well-damped loop, so the suprema are the limits at w -> 0, which no frequency reaches
    inst = lti_instance([2.0], [1.0, 2.0, 1.0])
    pi = peaks(inst, [[0.05, 0.02]])  # integral action: T -> 1, C S -> 1/P(0) = 0.5
    assert pi["Mt"][0] == 1.0 and pi["Mks"][0] == pytest.approx(0.5, rel=1e-14)
    p = peaks(inst, [[0.05, 0.0]])  # a proportional loop: |T| -> kp P(0)/(1 + kp P(0)), its maximum here
    assert p["Mt"][0] == pytest.approx(0.1 / 1.1, rel=1e-12)
    # an integrating plant under a small proportional gain, well damped: |T| -> 1 at w -> 0 is its supremum
    assert peaks(lti_instance([1.0], [1.0, 1.0, 0.0]), [[0.05, 0.0]])["Mt"][0] == 1.0
    # a plant with a zero at the origin takes the probe below the grid, as before: finite peaks, |T| -> 0 at w -> 0
    high_pass = peaks(lti_instance([1.0, 0.0], [1.0, 2.0, 1.0]), [[0.5, 0.0]])
    assert all(np.isfinite(high_pass[name][0]) for name in PEAKS) and high_pass["Mt"][0] < 1.0


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-lag:n=4", "stepper"])
def test_unstable_and_non_finite_candidates_are_infinite_and_match_the_simulation(spec):
    inst = make_plant(spec).instance()
    lo, hi = inst.bounds
    X = np.random.default_rng(0).uniform(lo, 4 * hi, size=(200, 2))
    X[0] = [np.nan, 1.0]
    X[1] = [np.inf, 1.0]
    result = peaks(inst, X)
    with np.errstate(invalid="ignore"):
        sim = engine.simulate(inst, np.nan_to_num(X, nan=0.0, posinf=0.0))
    finite = np.isfinite(result["Ms"])
    assert not finite[:2].any()
    np.testing.assert_array_equal(finite[2:], sim.stable[2:])
    assert 0 < finite.sum() < len(X)  # both kinds present
    for name in PEAKS:
        assert np.array_equal(np.isfinite(result[name]), finite)


def test_a_given_stability_verdict_is_used_and_batches_do_not_interact():
    inst = make_plant("ah-fotd:T=1").instance()
    X = stable_candidates(inst, 8, seed=5)
    whole = peaks(inst, X)["Ms"]
    one_by_one = [peaks(inst, X[i : i + 1])["Ms"][0] for i in range(len(X))]
    np.testing.assert_allclose(whole, one_by_one, rtol=1e-12)
    given = peaks(inst, X, stable=np.array([True] * 4 + [False] * 4))["Ms"]
    np.testing.assert_array_equal(given[:4], whole[:4])
    assert np.isinf(given[4:]).all()


def test_peaks_on_several_plants_in_one_call_equal_separate_calls_bit_for_bit():
    """One kernel call packs plants of different orders, grids and delays; each plant's rows are its own."""
    specs = ["ah-fotd:T=1", "ah-lag:n=4", "stepper", "ah-fotd:T=1", "ah-osc:w0=2"]
    insts = [make_plant(spec).instance(np.random.default_rng(k)) for k, spec in enumerate(specs)]
    X = np.vstack([stable_candidates(inst, 3, seed=k) for k, inst in enumerate(insts)])  # each stable on its own plant
    X[0] = [np.nan, 1.0]
    pidf = np.column_stack([X, 0.2 * X[:, 0], np.full(len(X), 0.02)])
    for kind, rows in (("pi", X), ("pidf", pidf)):
        together = peaks_each(insts, rows, kind)
        for inst, got in zip(insts, together):
            want = peaks(inst, rows, kind)
            for name in PEAKS:
                np.testing.assert_array_equal(got[name], want[name], err_msg=f"{inst.spec} {kind} {name}")
            assert 0 < np.isfinite(got["Ms"]).sum() < len(rows)  # stable and unstable rows on every plant
    verdicts = [np.arange(len(X)) % 2 == k % 2 for k in range(len(insts))]  # a given verdict is each plant's own
    for inst, verdict, got in zip(insts, verdicts, peaks_each(insts, X, stable=verdicts, names="Ms")):
        np.testing.assert_array_equal(got["Ms"], peaks(inst, X, stable=verdict, names="Ms")["Ms"])
        assert np.isinf(got["Ms"][~verdict]).all()
    with pytest.raises(ValueError, match="2 stability verdicts for 5 plants"):
        peaks_each(insts, X, stable=verdicts[:2])
    with pytest.raises(ValueError, match=r"one entry per row: 2 rows, verdict of shape \(\)"):  # one verdict, not one per plant
        peaks_each(insts[:2], X[:2], stable=np.array([True, False]))


@pytest.mark.parametrize("spec, kind", [("ah-fotd:T=1", "pi"), ("ah-lag:n=4", "pi"), ("ah-fotd:T=1", "pidf")])
def test_a_peak_asked_for_alone_has_the_value_it_has_among_all_three(spec, kind):
    inst = make_plant(spec).instance()
    X = stable_candidates(inst, 16, seed=3)
    if kind == "pidf":  # a derivative's zooms start at the other peaks' grid maxima too
        X = np.column_stack([X, 0.5 * X[:, 0], np.full(len(X), 0.05)])
    every = peaks(inst, X, kind)
    for name in PEAKS:
        alone = peaks(inst, X, kind, names=(name,))
        assert list(alone) == [name] and np.array_equal(alone[name], every[name]), name
        assert np.isfinite(every[name]).sum() > len(X) // 2  # mostly stable rows, so the comparison bites
    assert list(peaks(inst, X, kind, names=("Mks", "Ms"))) == ["Ms", "Mks"] and list(peaks(inst, X, kind, names="Mt")) == ["Mt"]
    with pytest.raises(ValueError, match="unknown peak 'MS'; valid: Ms, Mt, Mks"):
        peaks(inst, X, kind, names=("MS",))
