"""Growing runs: an extended or merged run folder equals the run from scratch, and mismatches are refused."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from bench.experiment import run_folder
from bench.experiment.growing import merge
from bench.experiment.runner import Case, cases, run_experiment
from tests.test_bad_input import assert_one_line
from tests.test_run_folder import cli, runs_of, small_experiment, tree

TUNERS = ["hand-pi", "random-search"]


def cases_bytes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "cases").iterdir())}


def assert_same_tables(a: Path, b: Path) -> None:
    pd.testing.assert_frame_equal(runs_of(a), runs_of(b), check_exact=True)
    pd.testing.assert_frame_equal(
        pd.read_parquet(a / "history.parquet"), pd.read_parquet(b / "history.parquet"), check_exact=True
    )
    pd.testing.assert_frame_equal(pd.read_parquet(a / "references.parquet"), pd.read_parquet(b / "references.parquet"))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """Runs from scratch: 3 tuners x 2 plants x 3 seeds, the whole that the grown runs must equal."""
    exp = small_experiment(tuners=[*TUNERS, "grid-search"], plants=["stepper", "stepper:R=9"], seeds=3)
    return run_experiment(exp, tmp_path_factory.mktemp("scratch") / "run", quiet=True)


def test_extending_by_a_tuner_a_plant_and_seeds_equals_the_run_from_scratch(tmp_path, scratch, no_report, capsys):
    out = run_experiment(small_experiment(tuners=TUNERS, plants=["stepper"], seeds=2), tmp_path / "run", quiet=True)
    before = cases_bytes(out)
    code, _, err = cli(capsys, "run", "--resume", out, "--add-tuners", "grid-search", "--quiet")
    assert code == 0, err
    after = cases_bytes(out)
    assert {k: after[k] for k in before} == before  # every finished case stays bit-identical
    assert len(after) == len(before) + 2 * 2  # only grid-search's cases ran: one plant, two seeds, json + npy
    code, _, err = cli(capsys, "run", "--resume", out, "--add-plants", "stepper:R=9", "--add-seeds", "1", "--quiet")
    assert code == 0, err
    assert {k: cases_bytes(out)[k] for k in after} == after
    assert_same_tables(out, scratch)
    assert (out / "config.toml").read_text() == (scratch / "config.toml").read_text()
    assert run_folder.read_marker(out)["experiment_sha256"] == run_folder.read_marker(scratch)["experiment_sha256"]


def test_an_added_seed_is_the_case_a_run_from_scratch_computes(tmp_path, scratch, no_report):
    out = run_experiment(small_experiment(tuners=[*TUNERS, "grid-search"], plants=["stepper", "stepper:R=9"], seeds=2),
                         tmp_path / "run", quiet=True)  # fmt: skip
    run_experiment(small_experiment(tuners=[*TUNERS, "grid-search"], plants=["stepper", "stepper:R=9"], seeds=3), out,
                   quiet=True, resume=True, grow=True)  # fmt: skip
    assert cases_bytes(out).keys() == cases_bytes(scratch).keys()
    assert_same_tables(out, scratch)


@pytest.mark.parametrize("argv, words", [
    (["--add-seeds", "1", "--budget", "9"], ["differs", "budget: 8 (stored), 9 (asked)"]),
    (["--add-tuners", "hand-pi"], ["--add-tuners: 'hand-pi' is already in the run"]),
    (["--add-plants", "stepper"], ["--add-plants: 'stepper' is already in the run"]),
    (["--add-tuners", "grid-search", "--objective", "iae"], ["differs", "objectives"]),
    (["--add-seeds", "0"], ["--add-seeds", "must be >= 1"]),
    (["--tuners", "random-search,hand-pi", "--add-tuners", "grid-search"], ["in more than its added cases", "tuners: "]),
    (["--first-seed", "1", "--add-seeds", "1"], ["in more than its added cases", "first_seed: 0 (stored), 1 (asked)"]),
])  # fmt: skip
def test_an_extension_that_changes_other_settings_is_refused_in_one_line(tmp_path, no_report, capsys, argv, words):
    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    before = tree(out)
    code, _, err = cli(capsys, "run", "--resume", out, *argv, "--quiet")
    assert_one_line(code, err, *words)
    assert tree(out) == before


def test_an_addition_the_config_given_with_the_run_already_lists_names_the_config(tmp_path, no_report, capsys):
    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    config = tmp_path / "bigger.toml"
    config.write_text((out / "config.toml").read_text().replace('"stepper",', '"stepper",\n    "stepper:R=9",', 1))
    before = tree(out)
    code, _, err = cli(capsys, "run", config, "--resume", out, "--add-plants", "stepper:R=9", "--quiet")
    assert_one_line(code, err, f"--add-plants: 'stepper:R=9' is already in the experiment of {config}")
    assert tree(out) == before


def test_a_plain_resume_names_the_first_difference(tmp_path, no_report, capsys):
    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    code, _, err = cli(capsys, "run", "--resume", out, "--seeds", "2", "--quiet")
    assert_one_line(code, err, "differs", "seeds: 1 (stored), 2 (asked)")
    code, _, err = cli(capsys, "run", "--add-seeds", "2", "--quiet")
    assert_one_line(code, err, "--add-seeds", "--resume")


def test_an_interrupted_extension_leaves_a_folder_that_resumes(tmp_path, no_report):
    out = run_experiment(small_experiment(seeds=1), tmp_path / "run", quiet=True)
    bigger = small_experiment(seeds=2)
    from bench.experiment.runner import experiment_digest

    # the marker was written, config.toml not yet: the folder still holds the smaller experiment's cases
    run_folder.write_marker(out, experiment_digest(bigger), run_folder.marker_code(run_folder.read_marker(out)),
                            previous=experiment_digest(small_experiment(seeds=1)))  # fmt: skip
    run_experiment(bigger, out, quiet=True, resume=True, grow=True)
    assert "previous_sha256" not in run_folder.read_marker(out)
    assert len(pd.read_parquet(out / "runs.parquet")) == 2 * 2


# --------------------------------------------------------------------------- merge


def half(tmp_path: Path, name: str, first: int, n: int) -> Path:
    exp = small_experiment(tuners=[*TUNERS, "grid-search"], plants=["stepper", "stepper:R=9"], seeds=n, first_seed=first)
    return run_experiment(exp, tmp_path / name, quiet=True)


def test_a_merge_of_two_half_seed_runs_equals_the_whole_run(tmp_path, scratch, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 2), half(tmp_path, "b", 2, 1)
    sources = tree(a), tree(b)
    code, out, err = cli(capsys, "merge", b, a, "--out", tmp_path / "c")
    assert code == 0, err
    assert (tree(a), tree(b)) == sources  # the sources are read, never changed
    c = tmp_path / "c"
    assert cases_bytes(c) == cases_bytes(a) | cases_bytes(b)  # copied byte for byte
    assert len(cases_bytes(c)) == len(cases_bytes(scratch))
    # b first: the tuners and plants keep b's order (the same), the seeds are sorted
    assert_same_tables(c, scratch)
    assert run_folder.read_marker(c)["experiment_sha256"] == run_folder.read_marker(scratch)["experiment_sha256"]
    assert "median ITSE" in out


def test_runs_of_two_plants_with_their_own_boxes_merge_into_the_whole_run_and_a_plant_with_two_boxes_is_refused(
    tmp_path, no_report, capsys
):
    boxes = {"stepper": [[0.5, 1.0], [30.0, 900.0]], "stepper:R=9": [[0.1, 0.5], [20.0, 800.0]]}
    config = tmp_path / "boxes.toml"
    config.write_text('name = "b"\ntuners = ["random-search"]\nplants = ["stepper", "stepper:R=9"]\nseeds = 2\n'
                      'budget = 8\nn_jobs = 1\n[boxes]\n' + "".join(f'"{p}" = {json.dumps(b)}\n' for p, b in boxes.items()))  # fmt: skip
    for name, plant in (("a", "stepper"), ("b", "stepper:R=9"), ("again", "stepper")):
        code, _, err = cli(capsys, "run", config, "--plants", plant, "--out", tmp_path / name, "--quiet")
        assert code == 0, err
    code, _, err = cli(capsys, "run", config, "--out", tmp_path / "whole", "--quiet")
    assert code == 0, err
    code, _, err = cli(capsys, "merge", tmp_path / "a", tmp_path / "b", "--out", tmp_path / "c")
    assert code == 0, err
    assert_same_tables(tmp_path / "c", tmp_path / "whole")
    assert (
        run_folder.read_marker(tmp_path / "c")["experiment_sha256"]
        == run_folder.read_marker(tmp_path / "whole")["experiment_sha256"]
    )
    code, _, err = cli(capsys, "merge", tmp_path / "a", tmp_path / "again", "--out", tmp_path / "d")
    assert code == 0, err  # the same plant, the same box
    config.write_text(config.read_text().replace("30.0, 900.0", "30.0, 950.0"))
    code, _, err = cli(capsys, "run", config, "--plants", "stepper", "--out", tmp_path / "wider", "--quiet")
    assert code == 0, err
    code, _, err = cli(capsys, "merge", tmp_path / "a", tmp_path / "wider", "--out", tmp_path / "e")
    assert_one_line(code, err, "plant 'stepper' has another search box in", "[[0.5, 1.0], [30.0, 950.0]]")
    config.write_text(config.read_text().split("[boxes]")[0])
    code, _, err = cli(capsys, "run", config, "--plants", "stepper", "--out", tmp_path / "plain", "--quiet")
    assert code == 0, err
    code, _, err = cli(capsys, "merge", tmp_path / "a", tmp_path / "plain", "--out", tmp_path / "f")
    assert_one_line(code, err, "plant 'stepper' has another search box in", "(the plant's own) than in")


def test_a_slice_grown_by_a_plant_of_its_config_takes_that_plants_box_and_equals_the_whole_run(tmp_path, no_report, capsys):
    boxes = {"stepper": [[0.5, 1.0], [30.0, 900.0]], "stepper:R=9": [[0.1, 0.5], [20.0, 800.0]]}
    config = tmp_path / "boxes.toml"
    config.write_text('name = "b"\ntuners = ["random-search"]\nplants = ["stepper", "stepper:R=9"]\nseeds = 2\n'
                      'budget = 8\nn_jobs = 1\n[boxes]\n' + "".join(f'"{p}" = {json.dumps(b)}\n' for p, b in boxes.items()))  # fmt: skip
    for name in ("slice", "moved"):
        code, _, err = cli(capsys, "run", config, "--plants", "stepper", "--out", tmp_path / name, "--quiet")
        assert code == 0, err
    code, _, err = cli(capsys, "run", config, "--out", tmp_path / "whole", "--quiet")
    assert code == 0, err
    grow = ["--plants", "stepper", "--add-plants", "stepper:R=9", "--quiet"]
    code, _, err = cli(capsys, "run", config, "--resume", tmp_path / "slice", *grow)
    assert code == 0, err
    assert_same_tables(tmp_path / "slice", tmp_path / "whole")
    assert (tmp_path / "slice" / "config.toml").read_text() == (tmp_path / "whole" / "config.toml").read_text()
    assert run_folder.read_marker(tmp_path / "slice") == run_folder.read_marker(tmp_path / "whole")
    # a box of a plant the run already has is not the config's to change
    config.write_text(config.read_text().replace("30.0, 900.0", "30.0, 950.0"))
    before = tree(tmp_path / "moved")
    code, _, err = cli(capsys, "run", config, "--resume", tmp_path / "moved", *grow)
    assert_one_line(code, err, "in more than its added cases", "boxes: ")
    assert tree(tmp_path / "moved") == before


def test_overlapping_runs_merge_when_their_common_cases_agree(tmp_path, scratch, no_report):
    a, b = half(tmp_path, "a", 0, 2), half(tmp_path, "b", 1, 2)
    _, missing = merge(a, b, tmp_path / "c")
    assert missing == 0
    assert_same_tables(tmp_path / "c", scratch)


def test_a_source_on_a_read_only_mount_is_merged_under_a_shared_lock_and_refused_while_a_writer_holds_it(
    tmp_path, scratch, no_report, monkeypatch, capsys
):
    import errno
    import fcntl
    import os

    a, b = half(tmp_path, "a", 0, 2), half(tmp_path, "b", 2, 1)
    real_open = os.open

    def read_only(path, flags, *args, **kwargs):  # a's folder as on a read-only mount: its lock cannot be written
        if Path(path) == a / run_folder.LOCK and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, flags, *args, **kwargs)

    # a writer through another, writable mount of the folder holds its lock: the merge is refused, in one line
    writer = real_open(a / run_folder.LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    os.write(writer, json.dumps({"pid": 4242, "host": "elsewhere"}).encode())
    fcntl.flock(writer, fcntl.LOCK_EX)
    monkeypatch.setattr(run_folder.os, "open", read_only)
    try:
        code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
        assert_one_line(code, err, "is being written by another tunebench run", "4242")
    finally:
        os.close(writer)
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")  # the writer gone (its lock file left)
    assert code == 0, err
    assert_same_tables(tmp_path / "c", scratch)
    (a / run_folder.LOCK).unlink()
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "d", "--force")  # and without a lock file
    assert code == 0, err
    code, _, err = cli(capsys, "run", "--resume", a, "--add-seeds", "1")  # a writer still needs the lock
    assert_one_line(code, err, "cannot write to run folder", "Read-only file system")


def test_a_conflicting_case_is_refused(tmp_path, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 2), half(tmp_path, "b", 1, 2)
    path = b / "cases" / Case("hand-pi", "stepper", "itse", 1).file_name
    record = json.loads(path.read_text())
    record["row"]["message"] = "computed elsewhere"
    path.write_text(json.dumps(record))
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert_one_line(code, err, "conflicting case hand-pi/stepper/itse/seed 1", "(message differ)")
    assert "--retry-errors" not in err
    assert not (tmp_path / "c").exists()


def test_a_conflict_with_an_error_row_says_how_to_run_it_again_and_the_merge_then_succeeds(tmp_path, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 2), half(tmp_path, "b", 1, 2)
    path = b / "cases" / Case("hand-pi", "stepper", "itse", 1).file_name
    record = json.loads(path.read_text())
    record["row"] |= {"status": "error", "message": "TimeoutError: the case took longer than 1 s"}
    path.write_text(json.dumps(record))
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert_one_line(code, err, "(message, status differ)", f"{b} holds an error row: tunebench run --resume {b} --retry-errors")
    code, _, err = cli(capsys, "run", "--resume", b, "--retry-errors", "--quiet")
    assert code == 0, err
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert code == 0, err


def test_a_merge_with_a_gap_leaves_the_rest_to_resume(tmp_path, no_report, capsys):
    a = run_experiment(small_experiment(tuners=["hand-pi"], seeds=1), tmp_path / "a", quiet=True)
    b = run_experiment(small_experiment(tuners=["random-search"], seeds=1, first_seed=1), tmp_path / "b", quiet=True)
    code, out, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert code == 0, err
    assert "lacks 2 case(s)" in out and not (tmp_path / "c" / "runs.parquet").exists()
    code, out, _ = cli(capsys, "merge", a, b, "--out", tmp_path / "c d")
    assert out.rstrip().endswith(f"tunebench run --resume '{tmp_path / 'c d'}'")  # a command that pastes into a shell
    code, _, err = cli(capsys, "run", "--resume", tmp_path / "c", "--quiet")
    assert code == 0, err
    whole = run_experiment(small_experiment(tuners=["hand-pi", "random-search"], seeds=2), tmp_path / "whole", quiet=True)
    assert_same_tables(tmp_path / "c", whole)


@pytest.mark.parametrize("change, words", [
    ({"budget": 9}, ["different settings", "budget: 8 (a), 9 (b)"]),
    ({"first_seed": 5}, ["the seeds 0-1 (", "leave a gap"]),
    ({"tuners": [{"name": "random-search", "params": {"batch_size": 3}}]}, ["tuner 'random-search' has other parameters"]),
])  # fmt: skip
def test_runs_of_different_settings_are_refused(tmp_path, no_report, capsys, change, words):
    a = run_experiment(small_experiment(), tmp_path / "a", quiet=True)
    b = run_experiment(small_experiment(**change), tmp_path / "b", quiet=True)
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert_one_line(code, err, *words)


def test_merge_keeps_the_run_folder_rules(tmp_path, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 1), half(tmp_path, "b", 1, 1)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    code, _, err = cli(capsys, "merge", a, b, "--out", mine)
    assert_one_line(code, err, "exists and is not empty")
    code, _, err = cli(capsys, "merge", a, b, "--out", mine, "--force")
    assert_one_line(code, err, "not a tunebench run folder", "nothing was deleted")
    assert (mine / "notes.txt").read_text() == "keep"
    for argv, words in ((["merge", a, a, "--out", tmp_path / "c"], ["the same folder"]),
                        (["merge", a, b, "--out", a], ["one of the folders merged"]),
                        (["merge", a, b, "--out", b / "inner"], ["lies inside", "one of the folders merged"]),
                        (["merge", a, tmp_path / "none", "--out", tmp_path / "c"], ["not a run folder"])):  # fmt: skip
        assert_one_line(*cli(capsys, *argv)[::2], *words)
    assert cli(capsys, "merge", a, b, "--out", tmp_path / "c")[0] == 0
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")  # not empty now; merge has no --resume
    assert_one_line(code, err, "exists and is not empty", "use --force to replace it")
    assert "--resume" not in err
    assert cli(capsys, "merge", a, b, "--out", tmp_path / "c", "--force")[0] == 0  # a run folder: replaced


def test_a_source_being_written_is_refused(tmp_path, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 1), half(tmp_path, "b", 1, 1)
    with run_folder.locked(b, create=False):
        import subprocess
        import sys

        done = subprocess.run([sys.executable, "-m", "bench.cli", "merge", str(a), str(b), "--out", str(tmp_path / "c")],
                              capture_output=True, text=True)  # fmt: skip
    assert_one_line(done.returncode, done.stderr, "being written by another tunebench run")


def test_an_unusable_source_case_is_refused_not_quarantined(tmp_path, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 1), half(tmp_path, "b", 1, 1)
    path = b / "cases" / Case("hand-pi", "stepper", "itse", 1).file_name
    path.write_text("{not json")
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert_one_line(code, err, "unusable", f"--resume {b}")
    assert path.read_text() == "{not json" and not (b / "quarantine").exists()


def test_cases_of_a_seed_slice_are_numbered_from_its_first_seed():
    exp = small_experiment(seeds=2, first_seed=5)
    assert sorted({c.seed for c in cases(exp)}) == [5, 6]


def test_runs_of_different_code_merge_only_when_allowed(tmp_path, scratch, no_report, capsys):
    a, b = half(tmp_path, "a", 0, 2), half(tmp_path, "b", 1, 2)
    marker = run_folder.read_marker(b)
    run_folder.write_marker(b, marker["experiment_sha256"], ["v0-elsewhere"])
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c")
    assert_one_line(code, err, "different code", "v0-elsewhere", "--allow-code-change")
    code, _, err = cli(capsys, "merge", a, b, "--out", tmp_path / "c", "--allow-code-change")
    assert code == 0, err
    assert run_folder.read_marker(tmp_path / "c")["code"] == [*run_folder.read_marker(a)["code"], "v0-elsewhere"]
    assert_same_tables(tmp_path / "c", scratch)


def test_two_results_of_a_case_differ_in_the_columns_named_but_not_in_timing_provenance_or_traceback():
    import numpy as np

    from bench.experiment.growing import result_differences

    row = {"cost": 1.0, "kp": 2.0, "status": "error", "message": "RuntimeError: boom", "traceback": "/a/tuner.py line 3",
           "wall_time_s": 0.1, "tunebench_version": "1", "code_fingerprint": "x"}  # fmt: skip
    elsewhere = row | {"traceback": "/b/tuner.py line 3", "wall_time_s": 0.2, "tunebench_version": "2", "code_fingerprint": "y"}
    history = np.array([3.0, 1.0])
    assert result_differences((row, history), (elsewhere, history)) == []
    other = elsewhere | {"kp": 2.5, "message": "RuntimeError: bang"}
    assert result_differences((row, history), (other, history[:1])) == ["kp", "message", "history"]
    assert result_differences((row, history), ({k: v for k, v in row.items() if k != "cost"}, history)) == ["cost"]
