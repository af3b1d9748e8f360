"""The IOHprofiler export: iohinspector loads it, and it holds exactly the stored best-so-far curves."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from tests.test_report import synthetic_run

from bench.cli import main
from bench.reporting.figures import slug
from bench.reporting.export import export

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
            np.testing.assert_array_equal(part["raw_y"].to_numpy(), stored["best"].to_numpy())
            compared += len(part)
    assert compared == len(history) > 0


def test_export_refuses_a_non_empty_folder_and_an_unknown_format(exported, tmp_path, capsys):
    run_dir, out = exported
    assert main(["export", str(run_dir), "--format", "ioh", str(out)]) == 2
    assert "exists and is not an empty folder" in capsys.readouterr().err
    assert main(["export", str(run_dir), "--format", "coco", str(tmp_path / "x")]) == 2
    with pytest.raises(Exception, match="unknown export format"):
        export(run_dir, "coco", tmp_path / "y")
