"""MLflow runs in a local file store, ``OUT/mlruns`` (no server; ``mlflow ui
--backend-store-uri OUT/mlruns`` shows them): one MLflow run per seed, the strategy's
parameters as params, a_t per experience and A_D as metrics. Needs ``pip install
'clfusion[mlflow]'``.

MLflow 3 keeps the file store in maintenance mode and refuses it unless
``MLFLOW_ALLOW_FILE_STORE`` is true, which this logger sets for its process when unset: a
SQLite store (the alternative needing no server) takes about ten seconds to create its tables
in every run folder."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

from clfusion.core.hookspecs import hookimpl


class MLflowLogger:
    """An ``MlflowClient`` on the run folder's own store: nothing global is touched."""

    name: ClassVar[str] = "mlflow"
    description: ClassVar[str] = "MLflow runs in the local file store OUT/mlruns"
    extra: ClassVar[str | None] = "mlflow"
    needs: ClassVar[str] = "mlflow"

    def __init__(self) -> None:
        self.runs: dict[tuple[Path, int], tuple[Any, str]] = {}

    def _run(self, run: dict, out: Path, params: dict) -> tuple[Any, str]:
        from mlflow.tracking import MlflowClient

        key = (Path(out), run["seed"])
        if key not in self.runs:
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
            client = MlflowClient(tracking_uri=(Path(out) / "mlruns").resolve().as_uri())
            name = str(run.get("benchmark") or "clfusion")
            found = client.get_experiment_by_name(name)
            exp_id = found.experiment_id if found else client.create_experiment(name)
            tags = {"strategy": str(run.get("strategy")), "seed": str(run["seed"])}
            made = client.create_run(
                exp_id, run_name=f"{run.get('strategy')}-seed{run['seed']}", tags=tags
            )
            for pname, value in params.items():
                client.log_param(made.info.run_id, pname, value)
            self.runs[key] = (client, made.info.run_id)
        return self.runs[key]

    @hookimpl
    def clfusion_after_experience(
        self, run: dict, experience: dict, metrics: dict, out: Path | None, params: dict
    ) -> None:
        if out is None:
            return
        client, run_id = self._run(run, out, params)
        step = experience["index"]
        client.log_metric(run_id, f"a_t_{experience['domain']}", metrics["a_t"], step=step)

    @hookimpl
    def clfusion_after_run(self, run: dict, results: dict, out: Path | None, params: dict) -> None:
        if out is None:
            return
        client, run_id = self._run(run, out, params)
        client.log_metric(run_id, "A_D", results["A_D"])
        client.log_metric(run_id, "forgetting", results["forgetting"])
        client.set_terminated(run_id)
        del self.runs[(Path(out), run["seed"])]


@hookimpl
def clfusion_loggers() -> list[type]:
    return [MLflowLogger]
