"""The set-up of the workers of a run's own Dask LocalCluster, as a worker plugin: a worker its nanny restarts (after
a crash) is set up as the first ones were."""

from __future__ import annotations

from distributed import WorkerPlugin

from bench.experiment.isolation import settle_worker


class LocalWorkerSetup(WorkerPlugin):
    """Each worker leaves Ctrl-C to the run and has the environment's ``PYTHONSAFEPATH`` as it was before the
    cluster started (``safe_path``): :func:`~bench.experiment.isolation.settle_worker`."""

    name = "tunebench-local-worker"

    def __init__(self, safe_path: str | None) -> None:
        self.safe_path = safe_path

    def setup(self, worker) -> None:
        settle_worker(self.safe_path)
