"""The command line: JSON keys, one-line errors with exit status 2, agreement with the engine."""

import json
import subprocess
import sys

import numpy as np
import pytest

from bench.cli import main
from bench.model.errors import UsageError
from tests.test_engine import control_reference

EVALUATE_KEYS = {"plant", "kp", "ki", "horizon", "dt", "ISE", "IAE", "ITAE", "ITSE", "overshoot_pct", "undershoot_pct",
                 "rise_time", "settling_time", "steady_state_error", "peak_u", "total_variation_u", "stable"}  # fmt: skip


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_evaluate_json_matches_an_independent_fine_grid_computation(capsys, stepper):
    code, out, err = run(capsys, "evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", "--json")
    assert code == 0 and err == ""
    record = json.loads(out)
    assert EVALUATE_KEYS <= set(record)
    assert record["stable"] is True and record["plant"] == "stepper"
    reference = control_reference(stepper, 20.0, 40.0, 0.2, 1e-6)
    ours = [record[k] for k in ("ISE", "IAE", "ITAE", "ITSE")]
    np.testing.assert_allclose(ours, reference, rtol=5e-3)


def test_evaluate_a_fuzzy_pi_names_its_four_parameters_and_is_the_engines_result(capsys, stepper):
    from bench.simulation import engine

    code, out, err = run(capsys, "evaluate", "--plant", "stepper", "--controller", "fuzzy-pi",
                         "--gains", "kp=20, ki=40,ke=3,kec=0.008", "--json")  # fmt: skip
    assert code == 0 and err == ""
    record = json.loads(out)
    assert record["controller"] == "fuzzy-pi"
    assert {k: record[k] for k in ("kp", "ki", "ke", "kec")} == {"kp": 20.0, "ki": 40.0, "ke": 3.0, "kec": 0.008}
    expected = engine.simulate(stepper, [[20.0, 40.0, 3.0, 0.008]], controller="fuzzy-pi").integrals[0]
    assert [record[k] for k in ("ISE", "IAE", "ITAE", "ITSE")] == expected.tolist()
    assert record["Ms"] is None  # margins are those of a fixed PI or PID only
    pi = json.loads(run(capsys, "evaluate", "--plant", "stepper", "--kp", "20", "--ki", "40", "--json")[1])
    assert record["ITSE"] != pi["ITSE"]


def test_gains_of_a_pi_are_the_kp_ki_shorthand(capsys):
    short = json.loads(run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--kp", "0.5", "--ki", "0.4", "--json")[1])
    named = json.loads(run(capsys, "evaluate", "--plant", "ah-fotd:T=1", "--controller", "pi", "--gains", "ki=0.4,kp=0.5",
                           "--json")[1])  # fmt: skip
    assert named == short and short["controller"] == "pi" and "ke" not in short


def test_evaluate_table_is_readable(capsys):
    code, out, _ = run(capsys, "evaluate", "--plant", "stepper:R=9", "--kp", "20", "--ki", "40")
    assert code == 0
    assert "ITSE" in out and "stepper:R=9" in out


def test_list_json_names_the_builtins(capsys):
    code, out, _ = run(capsys, "list", "--json")
    listing = json.loads(out)
    assert code == 0 and "stepper" in listing["plants"] and isinstance(listing["tuners"], list)


@pytest.mark.parametrize("argv, words", [
    (["evaluate", "--plant", "steper", "--kp", "1", "--ki", "1"], ["unknown plant 'steper'", "did you mean 'stepper'"]),
    (["evaluate", "--plant", "nosuch", "--kp", "1", "--ki", "1"], ["unknown plant 'nosuch'", "valid: ah-alpha"]),
    (["evaluate", "--plant", "ah-batch", "--kp", "1", "--ki", "1"], ["ah-batch is the whole", "(--plants", "one plant"]),
    (["tune", "--tuner", "pso", "--plant", "ah-batch"], ["ah-batch is the whole", "one plant"]),
    (["reference", "--plant", " ah-batch"], ["ah-batch is the whole", "one plant"]),
    (["evaluate", "--plant", "stepper:Q=3", "--kp", "1", "--ki", "1"], ["unknown parameter 'Q'", "valid:"]),
    (["evaluate", "--plant", "stepper:R=x", "--kp", "1", "--ki", "1"], ["parameter R"]),
    (["evaluate", "--plant", "stepper:R", "--kp", "1", "--ki", "1"], ["malformed"]),
    (["evaluate", "--plant", "stepper", "--kp", "nan", "--ki", "1"], ["--kp", "finite"]),
    (["evaluate", "--plant", "stepper", "--kp", "abc", "--ki", "1"], ["--kp", "not a number"]),
    # what Python's float() and int() read but no one writes: 2_0 as 20, full-width digits
    (["evaluate", "--plant", "stepper", "--kp", "2_0", "--ki", "1"], ["--kp", "not a number: '2_0'"]),
    (["evaluate", "--plant", "stepper", "--kp", "\uff12", "--ki", "1"], ["--kp", "not a number"]),
    (["evaluate", "--plant", "stepper:R=9_0", "--kp", "1", "--ki", "1"], ["parameter R", "must be a number, got '9_0'"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--budget", "4_0"], ["--budget", "not an integer: '4_0'"]),
    (["run", "--seeds", "\uff12", "--out", "never"], ["--seeds", "not an integer"]),
    (["run", "--budget", "4_0", "--out", "never"], ["--budget", "not an integer: '4_0'"]),
    (["tune", "--tuner", "pso", "--plant", "stepper", "--param", "n_particles=2_0"], ["n_particles: not a number: '2_0'"]),
    (["evaluate", "--plant", "stepper", "--kp", "-1", "--ki", "1"], ["--kp", ">= 0"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--dt", "0"], ["--dt", "> 0"]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--ki", "1", "--dt", "0.5", "--horizon", "0.1"], ["--dt"]),
    (["evaluate", "--plant", "stepper", "--kp", "1"], ["--ki"]),
    (["frobnicate"], ["invalid choice"]),
    (["evaluate", "--plant", "stepper"], ["--kp and --ki", "missing"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy", "--gains", "kp=1"], ["unknown controller 'fuzzy'", "fuzzy-pi"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,ki=40,ke=3,kc=1"],
     ["unknown gain 'kc'", "valid: kp, ki, ke, kec"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,ki=40,ke=3"], ["lacks kec"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,ki=40,ke=3,kec=inf"],
     ["--gains kec", "finite"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,ki=nan,ke=3,kec=1"], ["--gains ki"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,ki=40,ke=-3,kec=1"], [">= 0"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,kp=40,ke=3,kec=1"], ["twice"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--gains", "kp=20,ki,ke=3,kec=1"], ["malformed"]),
    (["evaluate", "--plant", "stepper", "--controller", "fuzzy-pi", "--kp", "1", "--ki", "1"],
     ["--gains kp=...,ki=...,ke=...,kec=..."]),
    (["evaluate", "--plant", "stepper", "--kp", "1", "--gains", "kp=1,ki=1"], ["--kp or --gains, not both"]),
])  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(capsys, argv, words):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    for word in words:
        assert word in err


def test_console_script_exits_2_without_traceback():
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "evaluate", "--plant", "nope", "--kp", "1", "--ki", "1"],
                          capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("tunebench: error: unknown plant 'nope'")
    assert "Traceback" not in proc.stderr


def test_run_help_names_every_shipped_experiment(capsys):
    from bench.experiment.config import shipped_experiments

    with pytest.raises(SystemExit) as stop:
        main(["run", "--help"])
    assert stop.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    listed = text.split("the name of a shipped one:", 1)[1].split(")")[0]
    assert set(shipped_experiments()) <= {name.strip(" ,") for name in listed.split()}


def test_the_plants_flag_narrows_a_config_and_its_boxes_go_with_the_plants_left_out(tmp_path):
    from bench.cli import build_parser, experiment_from_args

    config = tmp_path / "paper.toml"
    config.write_text('name = "paper"\ntuners = ["hand-pi"]\nplants = ["stepper", "ah-fotd:T=1"]\n\n[boxes]\n'
                      '"stepper" = [[0, 0], [200, 2000]]\n')  # fmt: skip
    narrowed = lambda *argv: experiment_from_args(build_parser().parse_args(["run", str(config), *argv]))  # noqa: E731
    assert narrowed("--plants", "ah-fotd:T=1").boxes == {}
    assert narrowed("--plants", "stepper:R=1.5,stepper").boxes == {"stepper": ((0.0, 0.0), (200.0, 2000.0))}
    config.write_text(config.read_text().replace('"stepper" =', '"steper" ='))  # a typo is still named
    with pytest.raises(UsageError, match="unknown plant 'steper'"):
        narrowed("--plants", "ah-fotd:T=1")


def test_quiet_silences_the_note_that_n_jobs_was_capped(capsys, tmp_path, no_report):
    argv = ["run", "--tuners", "hand-pi", "--plants", "stepper", "--seeds", "1", "--budget", "4", "--n-jobs", "64"]
    code, _, err = run(capsys, *argv, "--out", str(tmp_path / "loud"))
    assert code == 0 and "n_jobs 64 capped at" in err, err
    code, _, err = run(capsys, *argv, "--quiet", "--out", str(tmp_path / "quiet"))
    assert code == 0 and err == "", err


def test_main_shows_a_plugin_warning_as_one_line_and_any_other_as_the_format_it_found(monkeypatch):
    import warnings

    import bench.cli
    from bench.model.errors import PluginWarning

    def found(message, category, filename, lineno, line=None):
        return f"found: {message}\n"

    def command(argv):  # what a command's warnings would look like, inside main
        fmt = warnings.formatwarning
        return [
            fmt(PluginWarning("plugin 'x' failed"), PluginWarning, "a.py", 1),
            fmt(UserWarning("other"), UserWarning, "a.py", 1),
        ]

    monkeypatch.setattr(warnings, "formatwarning", found)
    monkeypatch.setattr(bench.cli, "run_command", command)
    assert main([]) == ["tunebench: warning: plugin 'x' failed\n", "found: other\n"]
    assert warnings.formatwarning is found


def test_tune_param_none_unclamps_a_swarm_whose_range_admits_none(capsys):
    argv = ["tune", "--tuner", "pso", "--plant", "ah-fotd:T=1", "--budget", "40", "--json", "--param", "velocity_clamp=none"]
    assert main(argv) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["params"]["velocity_clamp"] is None and record["status"] == "ok"
