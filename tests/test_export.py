"""The IOHprofiler export: iohinspector loads it, and it holds exactly the stored best-so-far curves."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from tests.test_report import synthetic_run

from bench.cli import main
from bench.reporting.figures import slug
from bench.reporting.export import INF_STANDIN, export

iohinspector = pytest.importorskip("iohinspector")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    run_dir = synthetic_run(tmp_path_factory.mktemp("run"))
    out = tmp_path_factory.mktemp("ioh") / "data"
    assert main(["export", str(run_dir), "--format", "ioh", str(out)]) == 0
    return run_dir, out


def test_iohinspector_loads_one_dataset_per_tuner_and_plant(exported):
    run_dir, out = exported
    manager = iohinspector.DataManager()
    manager.add_folder(str(out))
    runs = pd.read_parquet(run_dir / "runs.parquet")
    with_history = runs[runs["n_evals"] > 0]
    assert len(manager.data_sets) == with_history.groupby(["tuner", "plant"]).ngroups == 7  # zn is n/a on stepper
    overview = manager.overview.to_pandas()
    assert len(overview) == len(with_history)
    assert set(overview["instance"]) == set(runs["seed"] + 1)
    assert (overview["dimension"] == np.where(overview["algorithm_name"] == "fuzzy-pi", 4, 2)).all()


def test_every_run_is_the_stored_best_so_far_curve(exported):
    run_dir, out = exported
    history = pd.read_parquet(run_dir / "history.parquet")
    status = pd.read_parquet(run_dir / "runs.parquet").set_index(["tuner", "plant", "seed"])["status"]
    manager = iohinspector.DataManager()
    manager.add_folder(str(out))
    compared = 0
    for dataset in manager.data_sets:
        tuner, plant = dataset.algorithm.name, dataset.function.name.split("_itse_")[0]
        loaded = dataset.scenarios[0].load()
        by_run = {r.id: r.instance - 1 for r in dataset.scenarios[0].runs}
        for run_id, part in loaded.to_pandas().groupby("run_id"):
            seed = by_run[run_id]
            stored = history[(history["tuner"] == tuner) & (history["plant"].map(slug) == plant)
                             & (history["seed"] == seed)]  # fmt: skip
            np.testing.assert_array_equal(part["evaluations"].to_numpy(), stored["eval"].to_numpy())
            # a failed case reached nothing, as the report counts it, whatever its tuner evaluated
            failed = status[(tuner, stored["plant"].iloc[0], seed)] == "error"
            expected = np.full(len(stored), INF_STANDIN) if failed else stored["best"].to_numpy()
            np.testing.assert_array_equal(part["raw_y"].to_numpy(), expected)
            compared += len(part)
    assert compared == len(history) > 0


def test_export_refuses_a_non_empty_folder_and_an_unknown_format(exported, tmp_path, capsys):
    run_dir, out = exported
    assert main(["export", str(run_dir), "--format", "ioh", str(out)]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err
    assert main(["export", str(run_dir), "--format", "coco", str(tmp_path / "x")]) == 2
    with pytest.raises(Exception, match="unknown export format"):
        export(run_dir, "coco", tmp_path / "y")


def test_a_failed_case_is_exported_as_a_run_that_reaches_nothing(exported, tmp_path):
    import json
    import shutil

    from bench.experiment.provenance import to_parquet

    run_dir = shutil.copytree(exported[0], tmp_path / "run")
    runs = pd.read_parquet(run_dir / "runs.parquet")
    failed = runs.index[(runs["n_evals"] > 1) & (runs["status"] == "ok")][0]
    runs.loc[failed, "status"] = "error"  # an error row keeps its best candidate and history: the export must not show them
    to_parquet(runs, run_dir / "runs.parquet")
    written = export(run_dir, "ioh", tmp_path / "ioh")
    case = runs.loc[failed]
    [meta] = [json.loads(p.read_text()) for p in written if json.loads(p.read_text())["algorithm"]["name"] == case["tuner"]
              and slug(case["plant"]) in p.name]  # fmt: skip
    [entry] = [e for e in meta["scenarios"][0]["runs"] if e["instance"] == case["seed"] + 1]
    assert entry["best"]["x"] == [None] * len(entry["best"]["x"]) and entry["best"]["y"] == INF_STANDIN
    assert entry["evals"] == case["n_evals"]
