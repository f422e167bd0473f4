"""MLflow runs in the tracking store ``MLFLOW_TRACKING_URI`` names where it is set (a server
the user runs, a database), otherwise a local file store, ``OUT/mlruns`` (no server; ``mlflow ui
--backend-store-uri OUT/mlruns`` shows them): one MLflow run per seed, the strategy's
parameters as params, a_t per experience and A_D as metrics; and one run ``pretrain`` with each
domain's extractor pre-training: ``pretrain_loss_<domain>`` and ``pretrain_accuracy_<domain>``
by epoch, ``pretrain_seconds_<domain>`` (none where the extractor came from the cache). Needs
``pip install 'clfusion[mlflow]'``.

MLflow 3 keeps the file store in maintenance mode and refuses it unless
``MLFLOW_ALLOW_FILE_STORE`` is true, which this logger sets for its process when unset: a
SQLite store (the alternative needing no server) takes about ten seconds to create its tables
in every run folder."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

from clfusion_loggers.seed_runs import SeedRuns, trained

from clfusion.core.hookspecs import hookimpl


class MLflowLogger:
    """An ``MlflowClient`` on ``MLFLOW_TRACKING_URI`` or the run folder's own store: nothing
    global is touched."""

    name: ClassVar[str] = "mlflow"
    description: ClassVar[str] = "MLflow runs in $MLFLOW_TRACKING_URI or the file store OUT/mlruns"
    extra: ClassVar[str | None] = "mlflow"
    needs: ClassVar[str] = "mlflow"

    def __init__(self) -> None:
        self.runs: SeedRuns[tuple[Any, str]] = SeedRuns(_seed_run)

    @hookimpl
    def clfusion_after_pretrain(
        self, run: dict, pretrain: dict, out: Path | None, params: dict
    ) -> None:
        domains = trained(pretrain)
        if out is None or not domains:
            return
        tags = {"strategy": str(run.get("strategy")), "stage": "pretrain"}
        client, run_id = _start(run, out, "pretrain", tags, {})
        for domain, made in domains.items():
            client.log_param(run_id, f"modality_{domain}", made["modality"])
            for epoch in made["epochs"]:
                step = int(epoch["epoch"])
                client.log_metric(run_id, f"pretrain_loss_{domain}", epoch["loss"], step=step)
                acc = epoch["accuracy"]
                client.log_metric(run_id, f"pretrain_accuracy_{domain}", acc, step=step)
            client.log_metric(run_id, f"pretrain_seconds_{domain}", made["seconds"])
        client.set_terminated(run_id)

    @hookimpl
    def clfusion_after_experience(
        self, run: dict, experience: dict, metrics: dict, out: Path | None, params: dict
    ) -> None:
        if out is None:
            return
        client, run_id = self.runs.get(run, out, params)
        step = experience["index"]
        client.log_metric(run_id, f"a_t_{experience['domain']}", metrics["a_t"], step=step)

    @hookimpl
    def clfusion_after_run(self, run: dict, results: dict, out: Path | None, params: dict) -> None:
        if out is None:
            return
        client, run_id = self.runs.get(run, out, params)
        client.log_metric(run_id, "A_D", results["A_D"])
        client.log_metric(run_id, "forgetting", results["forgetting"])
        client.set_terminated(run_id)
        self.runs.forget(run, out)


def _seed_run(run: dict, out: Path, params: dict) -> tuple[Any, str]:
    """The MLflow run of one seed, named and tagged by strategy and seed."""
    tags = {"strategy": str(run.get("strategy")), "seed": str(run["seed"])}
    return _start(run, out, f"{run.get('strategy')}-seed{run['seed']}", tags, params)


def _start(run: dict, out: Path, name: str, tags: dict, params: dict) -> tuple[Any, str]:
    """A new MLflow run in the benchmark's experiment of ``OUT/mlruns``, its parameters
    logged: the client and the run's id."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri(out))
    experiment = str(run.get("benchmark") or "clfusion")
    found = client.get_experiment_by_name(experiment)
    exp_id = found.experiment_id if found else client.create_experiment(experiment)
    made = client.create_run(exp_id, run_name=name, tags=tags)
    for pname, value in params.items():
        client.log_param(made.info.run_id, pname, value)
    return client, made.info.run_id


def tracking_uri(out: Path) -> str:
    """``MLFLOW_TRACKING_URI`` where the user set it (MLflow's own convention: a team's
    server receives the runs), else the run folder's file store, allowed for this process."""
    uri = os.environ.get("MLFLOW_TRACKING_URI", "").strip()
    if uri:
        return uri
    os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
    return (Path(out) / "mlruns").resolve().as_uri()


@hookimpl
def clfusion_loggers() -> list[type]:
    return [MLflowLogger]
