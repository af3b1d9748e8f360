"""Frequency metrics of the PID families: C(s) = kp + ki/s + kd s/(tf s + 1) against a dense grid and python-control."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from bench.cli import main
from bench.loop.margins import margin_record, margins
from bench.loop.sensitivity import PEAKS, feedback_rows, is_stable, peaks
from bench.model.contracts import Controller
from bench.model.controllers import pid_box
from bench.model.registry import make_plant
from bench.simulation import engine
from bench.tuning.constraints import linear_pi, linear_rows
from bench.tuning.problem import Problem

METRICS = (*PEAKS, "gain_margin", "phase_margin_deg")
# stable PIDF rows (kp, ki, kd, tf): on 1/(s+1)^4 and on e^-s/(s+1)
LAG = [(1.0, 0.4, 1.0, 0.1), (0.6, 0.3, 0.8, 0.05), (1.5, 0.5, 2.0, 0.3), (2.0, 0.6, 3.0, 0.05)]
FOTD = [(0.6, 0.5, 0.2, 0.05), (0.8, 0.6, 0.3, 0.1), (1.0, 0.7, 0.4, 0.2), (0.3, 0.4, 0.05, 0.02)]
CASES = [("ah-lag:n=4", row) for row in LAG] + [("ah-fotd:T=1", row) for row in FOTD]


def dense_reference(inst, row) -> dict[str, float]:
    """Ms, Mt, Mks, gain and phase margin from C(jw) G(jw) e^(-jw L) on a dense grid (python-control's G).

    A logarithmic grid of 100 000 points per decade; with a delay also a linear one
    to w = 1000 in steps of 1e-3 (a milliradian of the delay's phase per step, where
    the derivative keeps |L| up and S, T, C S ripple). Crossovers are interpolated
    linearly between the grid points; the conventions are python-control's.
    """
    kp, ki, kd, tf = row
    w = np.logspace(-4, 3, 700_001)
    if inst.delay:
        w = np.union1d(w, np.linspace(1.0, 1000.0, 999_001))
    s = 1j * w
    C = kp + ki / s + kd * s / (tf * s + 1.0)
    L = C * control.ss2tf(inst.ss)(s).ravel() * np.exp(-s * inst.delay)
    S = 1.0 / (1.0 + L)
    mag = np.abs(L)
    k = np.flatnonzero((np.sign(L.imag[:-1]) != np.sign(L.imag[1:])) & (L.real[:-1] < 0))
    t = L.imag[k] / (L.imag[k] - L.imag[k + 1])
    gains = 1.0 / (mag[k] + t * (mag[k + 1] - mag[k]))
    k = np.flatnonzero(np.sign(mag[:-1] - 1.0) != np.sign(mag[1:] - 1.0))
    phase = np.unwrap(np.angle(L))
    t = (mag[k] - 1.0) / (mag[k] - mag[k + 1])
    phases = np.remainder(np.degrees(phase[k] + t * (phase[k + 1] - phase[k])), 360.0) - 180.0
    return {"Ms": max(np.abs(S).max(), 1.0), "Mt": np.abs(L * S).max(), "Mks": max(np.abs(C * S).max(), abs(kp + kd / tf)),
            "gain_margin": gains[np.argmin(np.abs(np.log(gains)))], "phase_margin_deg": phases[np.argmin(np.abs(phases))]}  # fmt: skip


@pytest.mark.parametrize(("spec", "row"), CASES)
def test_pidf_metrics_agree_with_a_dense_grid_within_0_1_percent(spec, row):
    inst = make_plant(spec).instance()
    record = margin_record(inst, Controller("pidf", row))
    want = dense_reference(inst, row)
    assert [record[n] for n in METRICS] == pytest.approx([want[n] for n in METRICS], rel=1e-3)


@pytest.mark.parametrize("row", LAG)
def test_pidf_margins_on_a_delay_free_plant_match_python_control(row):
    kp, ki, kd, tf = row
    inst = make_plant("ah-lag:n=4").instance()
    # kp + ki/s + kd s/(tf s + 1) over the common denominator s (tf s + 1)
    pidf = control.tf([kp * tf + kd, kp + ki * tf, ki], [tf, 1.0, 0.0])
    gm, pm, *_ = control.stability_margins(pidf * control.ss2tf(inst.ss))
    m = margins(inst, *row)
    assert m["gain_margin"] == pytest.approx(gm, rel=1e-7)
    assert m["phase_margin_deg"] == pytest.approx(pm, rel=1e-7)


def test_on_a_delay_the_ripple_lifts_mks_above_the_high_frequency_gain():
    """|C S| -> kp + kd/tf, but where L(jw) passes the negative real axis |C S| = |C|/(1 - |L|) exceeds it."""
    inst = make_plant("ah-fotd:T=1").instance()
    P = np.array(FOTD)
    found = peaks(inst, P, "pidf")["Mks"]
    limit = np.abs(P[:, 0] + P[:, 2] / P[:, 3])  # |C(j inf)|
    assert np.all(found > 1.001 * limit)
    assert found[0] > 1.02 * limit[0]
    # on the delay-free plant the supremum is the limit itself
    lag = np.array(LAG)
    np.testing.assert_allclose(peaks(make_plant("ah-lag:n=4").instance(), lag, "pidf")["Mks"], lag[:, 0] + lag[:, 2] / lag[:, 3])


@pytest.mark.parametrize("spec", ["ah-lag:n=4", "ah-fotd:T=1"])
def test_pid2_has_the_frequency_metrics_of_its_feedback_part_whatever_its_setpoint_weights(spec):
    inst = make_plant(spec).instance()
    row = (LAG if spec == "ah-lag:n=4" else FOTD)[0]
    pidf = margin_record(inst, Controller("pidf", row))
    for b, c in [(0.0, 0.0), (0.5, 1.0), (1.0, 0.3)]:
        assert margin_record(inst, Controller("pid2", (*row, b, c))) == pidf
    assert all(np.isfinite(v) for v in pidf.values())


def test_pid2_constraints_in_a_problem_equal_the_pidf_ones():
    inst = make_plant("ah-fotd:T=1").instance()
    constraints = ["Ms<=1.5", "Mks<=4.5", "gain_margin>=2", "phase_margin_deg>=60"]
    X = np.array(FOTD)
    weights = np.random.default_rng(2).uniform(0.0, 1.0, size=(len(X), 2))
    pidf = Problem(inst, budget=len(X), controller="pidf", constraints=constraints).evaluate_full(X)
    pid2 = Problem(inst, budget=len(X), controller="pid2", constraints=constraints).evaluate_full(np.hstack([X, weights]))
    np.testing.assert_array_equal(pid2.values, pidf.values)
    assert pidf.values.tolist()[0] == pytest.approx([1.38941, 4.72777, 3.63605, 69.15768], rel=1e-5)


def fotd_peaks(row, w):
    """|S|, |T| and |C S| (rows) of the PIDF ``row`` on e^-s/(s+1) (``ah-fotd:T=1``) at the frequencies ``w``, written out."""
    s = 1j * np.asarray(w, dtype=float)
    C = row[0] + row[1] / s + row[2] * s / (row[3] * s + 1.0)
    L = C * np.exp(-s) / (s + 1.0)
    return np.abs(np.stack([np.ones_like(L), L, C]) / (1.0 + L))


def fotd_mks(row, w):
    """|C S| of the PIDF ``row`` on e^-s/(s+1) at the frequencies ``w``."""
    return fotd_peaks(row, w)[2]


# PIDF rows on e^-s/(s+1) near the filter floor (Ms 4.8 to 10.5) whose |C S| peaks on a ripple lobe near w = 50, where
# |L| is about 0.75: the ripple scan's highest sample lay on a lower lobe, and the zoom found Mks 0.12-0.79 % low
RIPPLE_LOBE_ROWS = [(0.8957577517412816, 0.013471705692351399, 0.8415407969675008, 0.011745011166872248),
                    (0.3152, 0.1976, 0.8738, 0.01150), (1.29724, 0.391661, 0.876379, 0.012496),
                    (0.08616, 0.2808, 0.8890, 0.01414), (0.98091, 0.10225, 0.76612, 0.012723)]  # fmt: skip


def test_the_highest_ripple_lobe_of_mks_is_found_when_the_scan_samples_a_lower_one_higher():
    found = peaks(make_plant("ah-fotd:T=1").instance(), RIPPLE_LOBE_ROWS, "pidf")["Mks"]
    w = np.linspace(30.0, 70.0, 400_001)  # steps of 1e-4 rad of the delay's phase around the lobes
    want = [fotd_mks(row, w).max() for row in RIPPLE_LOBE_ROWS]
    np.testing.assert_allclose(found, want, rtol=1e-6)  # a peak is a value the response takes: never above


# PIDF rows on e^-s/(s+1) near the stability limit (Ms 94 to 1,150), L passing close to -1 on many turns of the delay's
# phase: only the scan's highest sample was zoomed, and the peaks came out 30-92 % low
NEAR_LIMIT_ROWS = [(1.6756405530390819, 3.1317664711879436, 1.005822403214309, 0.012832795483236006),
                   (1.5888038418653418, 2.095180472301726, 0.9912607369671164, 0.01222748573762068),
                   (1.7130225869879319, 3.463282019223737, 1.007249969058694, 0.011579327634334585),
                   (1.3384464284854136, 2.3407691450213797, 1.0108426168666829, 0.014124324425726717)]  # fmt: skip


def test_the_peaks_of_loops_near_the_stability_limit_reach_a_dense_grid():
    found = peaks(make_plant("ah-fotd:T=1").instance(), NEAR_LIMIT_ROWS, "pidf")
    w = np.linspace(1.0, 400.0, 2_000_001)
    for row, ms, mt, mks in zip(NEAR_LIMIT_ROWS, found["Ms"], found["Mt"], found["Mks"]):
        # the grid can miss the top of a lobe this sharp, the kernel cannot exceed it: at least the grid's maximum
        dense = fotd_peaks(row, w).max(axis=1)
        assert np.all(np.array([ms, mt, mks]) >= (1.0 - 1e-9) * dense), (row, [ms, mt, mks], dense)


def test_a_lobe_on_which_the_loop_gain_crosses_one_is_zoomed():
    # Ms 433,000: L passes 2e-6 from -1 near 9.3755 rad/s with |L| crossing 1 between the scan's samples, so the
    # samples' |1 - |L|| bounded nothing; Mks came out 181,963
    row = (0.13025236419496178, 1.8456820355780554, 1.0343759154532666, 0.014919953094170834)
    w = np.arange(9.3, 9.45, 1e-6)
    # about the grid's top, whose width is about 2e-6 rad/s, in steps that leave less than 1e-9 of it
    want = fotd_mks(row, w[np.argmax(fotd_mks(row, w))] + np.arange(-2e-6, 2e-6, 1e-10)).max()
    found = peaks(make_plant("ah-fotd:T=1").instance(), [row], "pidf")["Mks"][0]
    assert want * (1.0 - 1e-3) <= found <= want * (1.0 + 1e-9), (found, want)


def test_the_ripple_of_mks_is_followed_past_the_even_steps_of_the_scan():
    # the filter corner near the tf floor puts Mks's top at 611 rad/s, past the scan's even steps (to 400 rad/s):
    # it came out 8.15495 for 8.16174, on a loop of Ms 1.403
    row = (0.07779887365361826, 0.3061287000179016, 0.11389316364977536, 0.014183727664467415)
    want = fotd_mks(row, np.arange(400.0, 1000.0, 1e-3)).max()  # steps of 1e-3 rad of the delay's phase
    found = peaks(make_plant("ah-fotd:T=1").instance(), [row], "pidf")["Mks"][0]
    assert found == pytest.approx(want, rel=1e-5)


def test_the_highest_lobe_of_mks_is_kept_among_many_lower_ones():
    # a filter corner below the box's tf floor, |L| near 0.88 over 40 lobes: with bounds from the sample times a
    # phase step, lower lobes filled the kept ones and Mks came out 3559.2 for 3563.7 (its top near 536.8 rad/s)
    row = (1.8060088951320044, 1.6653820927515408, 0.9307654810594216, 0.0007219399107925326)
    want = fotd_mks(row, np.arange(530.0, 545.0, 1e-4)).max()  # steps of 1e-4 rad of the delay's phase
    found = peaks(make_plant("ah-fotd:T=1").instance(), [row], "pidf")["Mks"][0]
    assert found == pytest.approx(want, rel=1e-6)


def box_candidates(inst, n: int, seed: int) -> np.ndarray:
    """``n`` PIDF rows drawn from the default box with kp and ki to 1.5 times its top."""
    lo, hi = pid_box(inst)
    return np.random.default_rng(seed).uniform(lo, np.array([1.5, 1.5, 1.0, 1.0]) * hi, size=(n, 4))


@pytest.mark.parametrize("spec", ["ah-lag:n=4", "ah-fotd:T=1"])
def test_pid_peaks_are_infinite_exactly_where_the_simulation_is_unstable(spec):
    inst = make_plant(spec).instance()
    X = box_candidates(inst, 60, seed=4)
    sim = engine.simulate(inst, X, controller="pidf")
    found = peaks(inst, X, "pidf")
    assert 0 < sim.stable.sum() < len(X)  # both kinds present
    for name in PEAKS:
        np.testing.assert_array_equal(np.isfinite(found[name]), sim.stable)


@pytest.mark.parametrize("spec", ["ah-lag:n=4", "ah-fotd:T=1", "ah-sotd:T=1", "ah-osc:w0=2"])
def test_peaks_of_stable_box_candidates_agree_with_a_dense_grid_within_0_1_percent(spec):
    """Large and small derivatives; on ah-sotd:T=1 a sharp crossover peak of |C S| just tops its plateau near kp + kd/tf."""
    inst = make_plant(spec).instance()
    X = box_candidates(inst, 80, seed=7)
    found = peaks(inst, X, "pidf")
    stable = np.flatnonzero(np.isfinite(found["Ms"]))[:5]
    assert len(stable) == 5
    got = np.array([[found[n][i] for n in PEAKS] for i in stable])
    want = np.array([[dense_reference(inst, X[i])[n] for n in PEAKS] for i in stable])
    np.testing.assert_allclose(got, want, rtol=1e-3)


# the old PI path's numbers (kp, ki): Ms, Mt, Mks of the peaks, then gain margin, phase margin and Ms of margins()
PI_BEFORE = [
    ("ah-lag:n=4", 0.5, 0.2, 1.4242596367541014, 0.999999999999995, 0.9999999999999813, 4.698211451190102, 70.57370256956364,
     1.424259636745976),
    ("ah-lag:n=4", 1.2, 0.4, 2.264475521614512, 1.5501385363329678, 3.0385407255069747, 2.178568576446106, 44.717974734558624,
     2.2644755214903225),
    ("ah-fotd:T=1", 0.5, 0.5, 1.5904902331894037, 1.0, 1.1391953716719767, 3.141592653592761, 61.35211024345884,
     1.590490233179863),
    ("ah-fotd:T=1", 0.9, 0.7, 2.194484144751159, 1.3527107531630596, 2.2510359974651823, 1.9652218216107236, 52.32823424811858,
     2.1944841447198296),
]  # fmt: skip


@pytest.mark.parametrize(("spec", "kp", "ki", "ms", "mt", "mks", "gm", "pm", "margins_ms"), PI_BEFORE)
def test_a_pi_row_gives_its_former_numbers_through_the_pid_path(spec, kp, ki, ms, mt, mks, gm, pm, margins_ms):
    inst = make_plant(spec).instance()
    for P in ([[kp, ki]], [[kp, ki, 0.0, 0.0]], [[kp, ki, 0.0, 0.25]]):  # tf is nothing without a derivative
        assert [peaks(inst, P)[n][0] for n in PEAKS] == pytest.approx([ms, mt, mks], rel=1e-13)
    m = margins(inst, kp, ki, 0.0, 0.25)
    assert [m["gain_margin"], m["phase_margin_deg"], m["Ms"]] == pytest.approx([gm, pm, margins_ms], rel=1e-13)
    record = margin_record(inst, Controller("pi", (kp, ki)))
    assert [record[n] for n in METRICS] == pytest.approx([ms, mt, mks, gm, pm], rel=1e-13)


def test_feedback_rows_of_each_family():
    X = np.array([[1.0, 0.5, 0.2, 0.1, 0.7, 0.3]])
    np.testing.assert_array_equal(feedback_rows(X[:, :2]), [[1.0, 0.5, 0.0, 0.0]])
    np.testing.assert_array_equal(feedback_rows(X[:, :4], "pidf"), [[1.0, 0.5, 0.2, 0.1]])
    np.testing.assert_array_equal(feedback_rows(X, "pid2"), [[1.0, 0.5, 0.2, 0.1]])
    np.testing.assert_array_equal(linear_rows(X, "pid2", None), [[1.0, 0.5, 0.2, 0.1]])
    fuzzy = X[:, :4]  # kp, ki, ke, kec: a scheduled PI, judged by its linearisation at rest
    np.testing.assert_array_equal(
        linear_rows(fuzzy, "fuzzy-pi", None), np.hstack([linear_pi(fuzzy, "fuzzy-pi", None), [[0.0, 0.0]]])
    )
    with pytest.raises(ValueError, match="not a fixed linear controller"):
        feedback_rows(fuzzy, "fuzzy-pi")
    with pytest.raises(ValueError, match="no derivative term"):
        is_stable(make_plant("ah-lag:n=4").instance(), X[:, :4], "pi")


def test_evaluate_prints_the_margins_and_peaks_of_a_pidf(capsys):
    assert (
        main(["evaluate", "--plant", "ah-lag:n=4", "--controller", "pidf", "--gains", "kp=1,ki=0.4,kd=1,tf=0.1", "--json"]) == 0
    )
    record = json.loads(capsys.readouterr().out)
    want = dense_reference(make_plant("ah-lag:n=4").instance(), LAG[0])
    assert [record[n] for n in METRICS] == pytest.approx([want[n] for n in METRICS], rel=1e-3)
    assert record["Mks"] == pytest.approx(11.0, rel=1e-12)  # kp + kd/tf, the high-frequency limit
