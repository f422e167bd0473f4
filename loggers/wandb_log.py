"""Weights & Biases runs: one W&B run per seed (the strategy's parameters as its config,
``a_t/<domain>`` and ``accuracy/experience_<j>`` by experience, ``A_D`` and ``forgetting`` in
its summary) and one run ``<strategy>-pretrain`` with each domain's extractor pre-training
(``pretrain/<domain>/loss`` and ``/accuracy`` by epoch, ``pretrain/<domain>/seconds`` in its
summary; no such run when every extractor came from the cache). Needs ``pip install
'clfusion[wandb]'``.

The runs go to W&B's own folder under the run's ``OUT`` (``OUT/wandb/``), or under
``$WANDB_DIR`` when that is set. W&B's usual settings apply: ``WANDB_MODE=offline`` writes
the runs only to disk (``wandb sync OUT/wandb/offline-run-*`` uploads them later), otherwise
W&B needs ``wandb login`` first; ``WANDB_PROJECT`` overrides the project, which is the
benchmark's name by default.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

from clfusion_loggers.seed_runs import SeedRuns, trained

from clfusion.core.errors import UsageError
from clfusion.core.hookspecs import hookimpl


class WandbLogger:
    """One W&B run per seed, finished when the seed's run ends."""

    name: ClassVar[str] = "wandb"
    description: ClassVar[str] = "Weights & Biases runs in OUT/wandb (WANDB_MODE=offline: on disk)"
    extra: ClassVar[str | None] = "wandb"
    needs: ClassVar[str] = "wandb"

    def __init__(self) -> None:
        self.runs: SeedRuns[Any] = SeedRuns(_seed_run)

    @hookimpl
    def clfusion_after_pretrain(
        self, run: dict, pretrain: dict, out: Path | None, params: dict
    ) -> None:
        domains = trained(pretrain)
        if out is None or not domains:
            return
        wb = _start(run, out, f"{run.get('strategy')}-pretrain", ["pretrain"], params)
        try:
            # one step per epoch holding every domain's values: W&B's steps only increase
            by_epoch: dict[int, dict[str, float]] = {}
            for domain, made in domains.items():
                for epoch in made["epochs"]:
                    values = by_epoch.setdefault(int(epoch["epoch"]), {})
                    values[f"pretrain/{domain}/loss"] = epoch["loss"]
                    values[f"pretrain/{domain}/accuracy"] = epoch["accuracy"]
                wb.summary[f"pretrain/{domain}/seconds"] = made["seconds"]
            for step in sorted(by_epoch):
                wb.log(by_epoch[step], step=step)
        finally:
            wb.finish()

    @hookimpl
    def clfusion_after_experience(
        self, run: dict, experience: dict, metrics: dict, out: Path | None, params: dict
    ) -> None:
        if out is None:
            return
        values = {f"a_t/{experience['domain']}": metrics["a_t"]}
        for seen, acc in enumerate(metrics["accuracy_row"]):
            values[f"accuracy/experience_{seen}"] = acc
        self.runs.get(run, out, params).log(values, step=int(experience["index"]))

    @hookimpl
    def clfusion_after_run(self, run: dict, results: dict, out: Path | None, params: dict) -> None:
        if out is None:
            return
        wb = self.runs.get(run, out, params)
        wb.summary["A_D"] = results["A_D"]
        wb.summary["forgetting"] = results["forgetting"]
        wb.finish()
        self.runs.forget(run, out)


def _seed_run(run: dict, out: Path, params: dict) -> Any:
    """The W&B run of one seed, named and tagged by strategy and seed."""
    tags = [str(run.get("strategy")), f"seed{run['seed']}"]
    return _start(run, out, f"{run.get('strategy')}-seed{run['seed']}", tags, params)


def _start(run: dict, out: Path, name: str, tags: list[str], config: dict) -> Any:
    """A new W&B run (several in one process: ``reinit="create_new"``, wandb 0.19.10 or
    later); W&B's refusal to start (not logged in, no network) is one line naming the way out."""
    import wandb

    folder = Path(os.environ.get("WANDB_DIR") or out)
    folder.mkdir(parents=True, exist_ok=True)
    try:
        return wandb.init(
            project=os.environ.get("WANDB_PROJECT") or str(run.get("benchmark") or "clfusion"),
            name=name,
            tags=tags,
            config=dict(config),
            dir=str(folder),
            reinit="create_new",
        )
    except Exception as exc:  # wandb's own errors (UsageError, CommError) share no base
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise UsageError(
            f"logger 'wandb' could not start a run ({reason}); run `wandb login`, or set "
            "WANDB_MODE=offline to write the runs to disk only"
        ) from None


@hookimpl
def clfusion_loggers() -> list[type]:
    return [WandbLogger]
