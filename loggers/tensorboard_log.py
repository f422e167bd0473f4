"""TensorBoard event files (``torch.utils.tensorboard``) under ``OUT/tensorboard/seed<N>``:
a_t per domain and the accuracy on every experience seen so far, by experience, then A_D;
and under ``OUT/tensorboard/pretrain`` each domain's extractor pre-training, by epoch
(``pretrain/<domain>/loss`` and ``/accuracy``) and its training time
(``pretrain/<domain>/seconds``; nothing where the extractor came from the cache).
Needs the ``tensorboard`` package: ``pip install 'clfusion[tensorboard]'``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

from clfusion_loggers.seed_runs import SeedRuns, trained

from clfusion.core.hookspecs import hookimpl


class TensorBoardLogger:
    """One ``SummaryWriter`` per seed, closed when the seed's run ends."""

    name: ClassVar[str] = "tensorboard"
    description: ClassVar[str] = "TensorBoard event files in OUT/tensorboard/seed<N>"
    extra: ClassVar[str | None] = "tensorboard"
    #: the module that must import for this logger to work
    needs: ClassVar[str] = "tensorboard"

    def __init__(self) -> None:
        self.writers: SeedRuns[Any] = SeedRuns(_seed_writer)

    @hookimpl
    def clfusion_after_pretrain(self, pretrain: dict, out: Path | None) -> None:
        domains = trained(pretrain)
        if out is None or not domains:
            return
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(Path(out) / "tensorboard" / "pretrain"))
        try:
            for domain, made in domains.items():
                for epoch in made["epochs"]:
                    step = int(epoch["epoch"])
                    writer.add_scalar(f"pretrain/{domain}/loss", epoch["loss"], step)
                    writer.add_scalar(f"pretrain/{domain}/accuracy", epoch["accuracy"], step)
                writer.add_scalar(f"pretrain/{domain}/seconds", made["seconds"], 0)
        finally:
            writer.close()

    @hookimpl
    def clfusion_after_experience(
        self, run: dict, experience: dict, metrics: dict, out: Path | None
    ) -> None:
        if out is None:
            return
        writer = self.writers.get(run, out, {})
        step = experience["index"]
        writer.add_scalar(f"a_t/{experience['domain']}", metrics["a_t"], step)
        for seen, acc in enumerate(metrics["accuracy_row"]):
            writer.add_scalar(f"accuracy/experience_{seen}", acc, step)

    @hookimpl
    def clfusion_after_run(self, run: dict, results: dict, out: Path | None) -> None:
        if out is None:
            return
        writer = self.writers.get(run, out, {})
        writer.add_scalar("A_D", results["A_D"], 0)
        writer.add_scalar("forgetting", results["forgetting"], 0)
        writer.close()
        self.writers.forget(run, out)


def _seed_writer(run: dict, out: Path, params: dict) -> Any:
    """One seed's ``SummaryWriter``, in ``OUT/tensorboard/seed<N>`` (no parameters logged)."""
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(Path(out) / "tensorboard" / f"seed{run['seed']}"))


@hookimpl
def clfusion_loggers() -> list[type]:
    return [TensorBoardLogger]
