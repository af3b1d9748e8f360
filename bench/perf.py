"""``tunebench perf``: time the engine against python-control in one process.

Each case is timed after a warm-up, as the median of several repeats; the
baseline is python-control's ``step_response`` plus the same trapezoid
integrals on the same grid, one candidate at a time, timed in the same run.
"""

from __future__ import annotations

import json
import time

import numpy as np

from bench import engine
from bench.registry import make_plant

STEPPER_DT = 2e-5  # 10,001 samples over the 0.2 s window


def median_time(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def control_itse(inst, kp: float, ki: float, t: np.ndarray) -> float:
    """The baseline: python-control step response of one candidate, ITSE by the trapezoid rule."""
    import control

    loop = control.feedback(control.tf([kp, ki], [1.0, 0.0]) * control.ss2tf(inst.ss), 1)
    e = 1.0 - np.squeeze(control.step_response(loop, T=t).outputs)
    return float(np.trapezoid(t * e * e, t))


def lti_case(name: str, batch: int, repeats: int, baseline_repeats: int) -> dict:
    inst = make_plant("stepper").instance()
    X = np.random.default_rng(0).uniform([1.0, 1.0], [100.0, 1000.0], size=(batch, 2))
    n_samples = int(round(inst.horizon / STEPPER_DT)) + 1
    t = np.arange(n_samples) * STEPPER_DT
    ours = median_time(lambda: engine.simulate(inst, X, dt=STEPPER_DT), repeats) / batch
    base = median_time(lambda: control_itse(inst, *X[0], t), baseline_repeats)
    itse = engine.simulate(inst, X[:1], dt=STEPPER_DT).integrals[0, 3]
    ref = control_itse(inst, *X[0], t)
    return {
        "case": name, "samples": n_samples, "batch": batch,
        "us_per_candidate": ours * 1e6, "ns_per_sample_candidate": ours / n_samples * 1e9,
        "baseline": "python-control step_response", "baseline_us_per_candidate": base * 1e6,
        "speedup": base / ours, "max_rel_err": abs(itse - ref) / abs(ref),
    }  # fmt: skip


def main(*, json_out: bool = False, quick: bool = False) -> int:
    repeats, baseline_repeats = (3, 2) if quick else (15, 5)
    rows = [
        lti_case("lti-single", 1, repeats, baseline_repeats),
        lti_case("lti-batch64", 64, repeats, baseline_repeats),
    ]
    if json_out:
        print(json.dumps(rows))
        return 0
    print(f"{'case':<14}{'samples':>9}{'batch':>7}{'us/cand':>11}{'ns/sample':>11}{'baseline us':>13}{'speedup':>9}{'rel err':>10}")
    for r in rows:
        print(f"{r['case']:<14}{r['samples']:>9}{r['batch']:>7}{r['us_per_candidate']:>11.1f}{r['ns_per_sample_candidate']:>11.2f}"
              f"{r['baseline_us_per_candidate']:>13.0f}{r['speedup']:>8.0f}x{r['max_rel_err']:>10.1e}")  # fmt: skip
    return 0
