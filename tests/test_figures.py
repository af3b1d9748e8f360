"""Figure styles and file formats."""

from __future__ import annotations

import pytest
from matplotlib.figure import Figure

from bench.reporting import figures
from bench.model.registry import tuners


def test_fifteen_tuners_get_fifteen_different_styles():
    names = [f"t{i:02d}" for i in range(15)]
    styles = figures.tuner_styles(names)
    assert len({(s.colour, s.marker, s.linestyle) for s in styles.values()}) == 15
    # two tuners of one colour differ in line style, marker and box hatch
    for a in range(15):
        for b in range(a + 1, 15):
            sa, sb = styles[names[a]], styles[names[b]]
            if sa.colour == sb.colour:
                assert sa.linestyle != sb.linestyle and sa.marker != sb.marker and sa.hatch != sb.hatch


def test_a_tuner_keeps_its_style_whatever_the_other_tuners_of_the_run():
    registered = list(tuners())
    every = figures.tuner_styles(registered)
    some = figures.tuner_styles(registered[::-3] + ["not-installed"])
    assert all(some[t] == every[t] for t in registered[::-3])
    assert some["not-installed"] == figures.slot_style(len(registered))  # after the registered ones
    assert len(set(every.values())) == len(registered)


def test_save_writes_each_format_and_returns_the_png(tmp_path):
    fig = Figure()
    fig.subplots().plot([1, 2], [3, 4])
    path = figures.save(fig, tmp_path / "f.png", ["svg", "png", "pdf"])
    assert path == tmp_path / "f.png" and path.read_bytes().startswith(b"\x89PNG")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.pdf", "f.png", "f.svg"]
    first = (tmp_path / "f.svg").read_bytes(), (tmp_path / "f.pdf").read_bytes()
    figures.save(fig, tmp_path / "f.png", ["pdf", "svg"])
    assert ((tmp_path / "f.svg").read_bytes(), (tmp_path / "f.pdf").read_bytes()) == first  # no dates, fixed ids


@pytest.mark.parametrize("value", [["gif"], ["svg", "svg"], []])
def test_figure_formats_are_validated_in_the_config(value):
    from bench.experiment.config import parse_experiment
    from bench.model.errors import UsageError

    with pytest.raises(UsageError, match="figure_formats"):
        parse_experiment({"figure_formats": value})
    exp = parse_experiment({"figure_formats": ["pdf", "png"]})
    assert "figure_formats" not in exp.model_dump()  # not part of what the experiment asks for: not in its digest
    assert 'figure_formats = [\n    "pdf",\n    "png",\n]' in exp.to_toml()


def test_a_median_run_whose_controller_is_unstable_draws_no_step_response(tmp_path):
    import math

    import pandas as pd

    # a trade-off case with an empty front: finite cost 1, its reported controller unstable (no stable point found)
    row = {"tuner": "random-search", "plant": "ah-fotd:T=1", "objective": "itse,Ms", "scenario": "servo", "seed": 0,
           "status": "ok", "cost": 1.0, "stable": False, "controller": "pi", "kp": 2.73, "ki": 2.73, "rise_time": math.inf}  # fmt: skip
    runs = pd.DataFrame([row])
    assert figures.median_case(runs) is None
    styles = figures.tuner_styles(["random-search"])
    assert figures.step_response_figure(runs, "itse,Ms", "servo", "ah-fotd:T=1", tmp_path / "step.png", styles) is None
    stable = pd.DataFrame([row | {"stable": True, "kp": 0.69, "ki": 0.99, "rise_time": 0.9}])
    assert figures.median_case(stable) is not None
    assert figures.step_response_figure(stable, "itse,Ms", "servo", "ah-fotd:T=1", tmp_path / "step.png", styles) is not None


def test_a_median_controller_unstable_on_the_nominal_plant_is_named_not_drawn(tmp_path):
    import pandas as pd

    from bench.simulation.engine import simulate
    from bench.model.registry import make_plant

    # stable on its own perturbed instance (it was tuned there), unstable on the nominal ah-osc:w0=2
    row = {"plant": "ah-osc:w0=2", "objective": "itse", "scenario": "servo", "seed": 0, "status": "ok", "cost": 8.5,
           "stable": True, "controller": "pi", "rise_time": 0.95}  # fmt: skip
    runs = pd.DataFrame([row | {"tuner": "a", "kp": 0.019364, "ki": 1.152936}, row | {"tuner": "b", "kp": 0.4453, "ki": 0.251}])
    assert list(simulate(make_plant("ah-osc:w0=2").instance(), runs[["kp", "ki"]].to_numpy()).stable) == [False, True]
    path = figures.step_response_figure(
        runs, "itse", "servo", "ah-osc:w0=2", tmp_path / "step.png", figures.tuner_styles(["a", "b"])
    )
    assert path is not None and path.stat().st_size > 0
