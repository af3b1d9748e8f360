"""The Åström–Hägglund families, the exact-delay path and the suite, against independent references."""

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from bench.simulation import engine
from bench.loop.margins import margins
from bench.model.registry import make_plant, plants
from bench.experiment.suite import DEFAULT_SUITE, expand
from plants import astrom
from tests.conftest import assert_one_line_usage_error, lti_instance
from tests.test_engine import trapezoid_integrals

BATCH = astrom.batch_specs()


def control_reference(inst, kp, ki, dt):
    """python-control step response of the PI loop (state space throughout), integrated on a grid of ``dt``."""
    pi = control.ss(control.tf([kp, ki], [1.0, 0.0])) if ki else control.ss([], [], [], [[kp]])
    loop = control.feedback(pi * inst.ss, 1)
    t = np.linspace(0.0, inst.horizon, int(round(inst.horizon / dt)) + 1)
    return trapezoid_integrals(t, 1.0 - np.squeeze(control.step_response(loop, T=t).outputs))


def fine_delay_reference(inst, X, *, scenario="servo"):
    """Integrals of the continuous loop with a delay, independent of the delay path.

    The digital PI + ZOH recursion (first order in dt) on grids of delay/2000 and
    delay/4000, Richardson-extrapolated to second order.
    """
    r, d = engine.SCENARIOS[scenario]
    out = []
    for nd in (2000, 4000):
        dt = inst.delay / nd
        n = int(round(inst.horizon / dt)) + 1
        out.append(
            engine.simulate_sampled(inst, X, schedule=None, n_samples=n, dt=dt, r=r, d=d, store=False, digital=True).integrals
        )
    return 2.0 * out[1] - out[0]


def test_the_batch_has_the_34_plants_of_the_paper_and_every_family_is_registered():
    assert len(BATCH) == 34 and len(set(BATCH)) == 34
    assert {cls.name for cls in astrom.FAMILIES} <= set(plants())
    assert expand("ah-batch") == BATCH
    assert expand("ah-fotd:T=2") == ["ah-fotd:T=2"]
    for spec in DEFAULT_SUITE:
        make_plant(spec).instance()


@pytest.mark.parametrize("spec", BATCH)
def test_every_batch_plant_matches_an_independent_reference_within_half_a_percent(spec):
    inst = make_plant(spec).instance()
    kp, ki = inst.hand_gains
    X = np.array([[kp, ki], [1.5 * kp, 1.2 * ki]])
    X = X[engine.simulate(inst, X).stable]
    ours = engine.simulate(inst, X).integrals
    if inst.delay:
        reference = fine_delay_reference(inst, X)
    else:
        reference = np.array([control_reference(inst, *x, inst.dt / 10) for x in X])
    np.testing.assert_allclose(ours, reference, rtol=5e-3)


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-sotd:T=0.5"])
def test_delay_path_load_scenario_matches_the_fine_step_reference(spec):
    inst = make_plant(spec).instance()
    X = np.array([inst.hand_gains])
    ours = engine.simulate(inst, X, scenario="load").integrals
    np.testing.assert_allclose(ours, fine_delay_reference(inst, X, scenario="load"), rtol=5e-3)


def test_load_step_integral_of_the_error_is_minus_one_over_ki_on_the_delay_path():
    # DC gain 1 and integral action: the integral of e settles at -d/ki
    inst = make_plant("ah-fotd:T=2").instance()
    kp, ki = inst.hand_gains
    sim = engine.simulate(inst, [[kp, ki]], scenario="load", horizon=4 * inst.horizon, store=True)
    assert np.trapezoid(-sim.y[0], sim.t) == pytest.approx(-1.0 / ki, rel=1e-6)


def test_delay_path_error_is_second_order_in_dt():
    errors = []
    X = np.array([[0.5, 0.5]])
    reference = None
    for dt in (0.1, 0.05, 0.025):
        inst = lti_instance([1.0], [1.0, 1.0], horizon=20.0, dt=dt, delay=1.0)
        reference = fine_delay_reference(inst, X) if reference is None else reference
        errors.append(abs(engine.simulate(inst, X).integrals[0, 3] / reference[0, 3] - 1.0))
    assert 3.0 < errors[0] / errors[1] < 5.0 and 3.0 < errors[1] / errors[2] < 5.0


@pytest.mark.parametrize("T", [1.0, 0.2])
def test_delay_path_stability_boundary_is_the_analytic_ultimate_gain(T):
    # e^-s/(1+sT) under P control: phase crossover atan(wT) + w = pi, Ku = sqrt(1 + (wT)^2)
    wu = brentq(lambda w: np.arctan(w * T) + w - np.pi, 1e-6, np.pi)
    Ku = np.hypot(1.0, wu * T)
    inst = make_plant(f"ah-fotd:T={T:g}").instance()
    kp = Ku * np.array([0.99, 1.01])
    assert engine.simulate(inst, np.column_stack([kp, np.zeros(2)])).stable.tolist() == [True, False]
    nd = inst.delay_samples
    assert engine.delay_loop_stable(inst.A, inst.B, inst.C, Ku * np.array([0.995, 1.005]), np.zeros(2), inst.dt, nd).tolist() == [
        True,
        False,
    ]


def test_schur_cohn_agrees_with_the_roots():
    rng = np.random.default_rng(7)
    polys = []
    for _ in range(300):
        deg = int(rng.integers(1, 40))
        half = deg // 2
        pairs = rng.uniform(0.3, 1.15, half) * np.exp(1j * rng.uniform(0.0, np.pi, half))
        real = rng.uniform(-1.15, 1.15, deg - 2 * half)
        polys.append(np.real(np.poly(np.concatenate([pairs, pairs.conj(), real]))) * rng.uniform(0.1, 10.0))
    width = max(len(p) for p in polys)
    coeffs = np.array([np.concatenate([np.zeros(width - len(p)), p]) for p in polys])
    truth = [np.abs(np.roots(p)).max() < 1.0 for p in polys]
    assert engine.schur_stable(coeffs).tolist() == truth
    assert 50 < sum(truth) < 250


def test_delay_path_stability_agrees_with_the_roots_of_its_characteristic_polynomial():
    inst = make_plant("ah-sotd:T=2").instance()
    open_den, num = engine.delay_loop_polynomials(inst.A, inst.B, inst.C, inst.dt, inst.delay_samples)
    X = np.random.default_rng(1).uniform(inst.bounds[0], inst.bounds[1], size=(40, 2))
    verdict = engine.delay_loop_stable(inst.A, inst.B, inst.C, X[:, 0], X[:, 1], inst.dt, inst.delay_samples)
    h = 0.5 * inst.dt
    for (kp, ki), ok in zip(X, verdict):
        poly = np.polyadd(np.polymul(open_den, [1.0, -1.0]), np.polymul(num, [kp + ki * h, ki * h - kp]))
        assert ok == (np.abs(np.roots(poly)).max() < 1.0)
    assert 0 < verdict.sum() < len(X)


@pytest.mark.parametrize("spec", ["ah-fotd:T=1", "ah-sotd:T=2", "ah-lag:n=4"])
def test_delay_path_stability_one_at_a_time_is_the_batched_verdict(spec):
    # one candidate: a fused row-and-recursion kernel; a batch: the rows, then the recursion across candidates
    inst = make_plant(spec).instance(np.random.default_rng(3))
    lo, hi = inst.bounds
    X = np.random.default_rng(2).uniform(lo, 2.0 * hi, size=(2000, 2))
    X[:200, 1] = 0.0  # proportional loops
    X[200:400, 1] = 1e-13  # a slow root the recursion cannot resolve, judged by its first-order position
    X[400:420, 1] = -1e-13
    args = (inst.A, inst.B, inst.C)
    batch = engine.delay_loop_stable(*args, X[:, 0], X[:, 1], inst.dt, inst.delay_samples)
    single = [engine.delay_loop_stable(*args, x[:1], x[1:], inst.dt, inst.delay_samples)[0] for x in X]
    assert batch.tolist() == single and 100 < batch.sum() < 1900 and not batch[400:420].any()


def grid_optimum(inst, n=41):
    """Grid indices and gains of the ITSE optimum over the default box."""
    lo, hi = inst.bounds
    kp, ki = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n), indexing="ij")
    X = np.column_stack([kp.ravel(), ki.ravel()])
    cost = engine.simulate(inst, X).integrals[:, 3]
    k = int(np.argmin(cost))
    return divmod(k, n), X[k], cost


SUITE_AH = [s for s in DEFAULT_SUITE if s.startswith("ah-") and not s.startswith("ah-int")]


@pytest.mark.parametrize("spec", SUITE_AH + ["ah-alpha:a=0.2", "ah-nmp:a=5", "ah-fotd:T=10", "ah-sotd:T=5", "ah-osc:w0=10"])
def test_the_itse_optimum_lies_inside_the_default_box(spec):
    (i, j), _, cost = grid_optimum(make_plant(spec).instance())
    assert 0 < i < 40 and 0 < j < 40, (i, j)
    assert np.isfinite(cost).mean() > 0.15  # the box is not mostly unstable


def test_integrating_plant_servo_itse_is_best_without_integral_action():
    # 1/(s(s+1)): P control already removes the step error, integral action only adds a slow
    # tail, and along ki = 0 the ITSE falls towards 1/2 (e ~ exp(-t/2) cos(sqrt(kp) t)) as kp
    # grows. No box holds this optimum in its interior; the load scenario does need ki > 0.
    inst = make_plant("ah-int:n=1").instance()
    (_, j), _, _ = grid_optimum(inst)
    assert j == 0
    kp = np.array([1.0, 10.0, 1000.0])
    itse = engine.simulate(inst, np.column_stack([kp, np.zeros(3)]), dt=inst.dt / 20).integrals[:, 3]
    assert np.all(np.diff(itse) < 0) and itse[-1] == pytest.approx(0.5, abs=2e-3)
    load = engine.simulate(inst, [[0.5, 0.0], [0.5, 0.05]], scenario="load").integrals[:, 3]
    assert load[1] < load[0]


@pytest.mark.parametrize("spec", BATCH)
def test_hand_gains_are_stable_with_a_bounded_sensitivity(spec):
    inst = make_plant(spec).instance()
    lo, hi = inst.bounds
    assert np.all(lo <= inst.hand_gains) and np.all(inst.hand_gains <= hi)
    assert margins(inst, *inst.hand_gains)["Ms"] <= astrom.MS_TARGET


def test_simc_half_rule_check_values():
    # Skogestad (2003): SIMC on 1/(s+1)^4 by the half rule: tau = 1.5, theta = 2.5, Kc = 0.30, Ti = 1.5
    model = make_plant("ah-lag:n=4").model()
    assert model.half_rule() == (1.5, 2.5)
    assert make_plant("ah-lag:n=4").instance().hand_gains == pytest.approx((0.3, 0.2))
    # a zero (1 - a s) adds its inverse-response time a to the delay
    assert make_plant("ah-nmp:a=2").model().half_rule() == (1.5, 3.5)
    # e^-s/(1+sT)^2: tau1 = 1.5 T, theta = 1 + T/2
    assert make_plant("ah-sotd:T=2").model().half_rule() == (3.0, 2.0)


def resolvable(inst, w) -> np.ndarray:
    """The relative error a backward-stable evaluation of ``C (sI - A)^-1 B`` may leave at each ``s = jw``.

    ``n eps ||M|| ||u|| ||x|| / |y|`` with ``M = sI - A``, ``x = M^-1 B``,
    ``u = M^-T C^T`` and ``y = C x``: the first-order effect of the normwise
    backward error ``n eps ||M||`` of LU with partial pivoting. Far above the
    corners of a high-order lag the output is the smallest state (in
    companion form ``|y|/||x|| = |s|^(1-n)``, 3e-11 for n = 8 at w = 31.6),
    so this reaches 1e-4 there and the digits actually lost depend on the
    machine's LAPACK. The realisation is not at fault: perturbing each of its
    nonzero entries by eps moves ``y`` by at most ~50 eps (the componentwise
    condition number) on every member of the batch.
    """
    n, eps = inst.A.shape[0], np.finfo(float).eps
    tol = []
    for s in 1j * w:
        M = s * np.eye(n) - inst.A
        x, u = np.linalg.solve(M, inst.B[:, 0]), np.linalg.solve(M.T, inst.C[0])
        tol.append(n * eps * np.linalg.norm(M, 2) * np.linalg.norm(u) * np.linalg.norm(x) / abs(inst.C[0] @ x))
    return np.array(tol)


@pytest.mark.parametrize("spec", BATCH)
def test_transfer_functions_are_the_papers(spec):
    plant = make_plant(spec)
    inst = plant.instance()
    s = control.tf("s")
    name, value = spec.split(":")[0], float(spec.split("=")[1])
    expected = {
        "ah-lag": lambda: 1 / (s + 1) ** int(value),
        "ah-alpha": lambda: 1 / ((1 + s) * (1 + value * s) * (1 + value**2 * s) * (1 + value**3 * s)),
        "ah-nmp": lambda: (1 - value * s) / (s + 1) ** 3,
        "ah-fotd": lambda: 1 / (1 + s * value),
        "ah-sotd": lambda: 1 / (1 + s * value) ** 2,
        "ah-osc": lambda: value**2 / ((s + 1) * (s**2 + 0.2 * value * s + value**2)),
        "ah-int": lambda: 1 / (s * (s + 1) ** int(value)),
    }[name]()
    w = np.logspace(-2, 1.5, 50)
    # 1e-9, or what python-control's solve can resolve where that is coarser (ah-lag:n=8 and ah-alpha:a=0.1
    # at the top frequencies); the realisation itself pins the response to ~50 eps (resolvable's docstring)
    realised, papers = np.squeeze(inst.ss(1j * w)), np.squeeze(expected(1j * w))
    np.testing.assert_array_less(np.abs(realised / papers - 1), np.maximum(1e-9, resolvable(inst, w)))
    assert inst.delay == (1.0 if name in ("ah-fotd", "ah-sotd") else 0.0)
    if inst.delay:
        assert inst.delay_samples >= astrom.MIN_DELAY_SAMPLES and inst.delay_samples % 10 == 0


def test_perturbed_instances_are_seeded_and_keep_the_nominal_design():
    plant = make_plant("ah-sotd:T=2")
    nominal = plant.instance()
    a = plant.instance(np.random.default_rng(5))
    b = plant.instance(np.random.default_rng(5))
    c = plant.instance(np.random.default_rng(6))
    np.testing.assert_array_equal(a.A, b.A)
    np.testing.assert_array_equal(a.C, b.C)
    assert not np.array_equal(a.A, c.A)
    assert (a.hand_gains, a.horizon, a.dt, a.delay) == (nominal.hand_gains, nominal.horizon, nominal.dt, nominal.delay)
    np.testing.assert_array_equal(a.bounds[1], nominal.bounds[1])
    state = np.random.get_state()[1].copy()
    for seed in range(200):
        inst = plant.instance(np.random.default_rng(seed))
        gain = control.dcgain(inst.ss)
        lags = np.sort(-1.0 / np.linalg.eigvals(inst.A).real)
        assert 0.9 <= gain <= 1.1
        assert np.all((lags >= 1.8) & (lags <= 2.2))
    np.testing.assert_array_equal(np.random.get_state()[1], state)


@pytest.mark.parametrize("spec, words", [
    ("ah-lag:n=0", ["n", "in [1, 12]"]), ("ah-lag:n=1.5", ["integer"]), ("ah-fotd:L=1", ["unknown parameter 'L'", "valid: T"]),
    ("ah-osc:w0=-2", ["w0", "in [0.01, 100]"]),
])  # fmt: skip
def test_bad_specs_are_one_line_errors(spec, words):
    assert_one_line_usage_error(make_plant, spec, words=words)
