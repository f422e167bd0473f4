"""An experiment as a library object: one strategy over a benchmark's stream, for every seed.

``clfusion bench``, ``clfusion tune`` and :meth:`clfusion.Model.fit` are thin callers of
:class:`Experiment`, and a notebook uses it directly::

    from clfusion import Experiment
    results = Experiment("exfecam", "av-digits", seeds=3).run()
    results.A_D  # {"mean": ..., "std": ...}

It owns what makes runs comparable: the one seed rule (each seed gets a fresh strategy from
:meth:`~clfusion.core.strategy.Strategy.for_stream_seed`), checkpoints after every experience
and ``resume``, the results (results.json and experiences.csv in ``out``) and their
provenance. Everything it is given is resolved and checked when it is built
(:mod:`clfusion.experiment.plan`), its loggers and evaluator included, on a plugin manager of
its own (:class:`~clfusion.experiment.hooks.Hooks`): a bad value is one line before any work.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from clfusion.core import capabilities
from clfusion.core.errors import UsageError
from clfusion.core.threads import DEFAULT_THREADS, threads_limited
from clfusion.experiment import provenance
from clfusion.experiment.evaluation import Evaluator
from clfusion.experiment.hooks import Hooks
from clfusion.experiment.loop import run_seed, summarise
from clfusion.experiment.plan import (
    as_path,
    check_counts,
    resolve_loggers,
    resolve_metrics,
    resolve_source,
    resolve_ssl,
    resolve_strategy,
    strategy_name,
)
from clfusion.experiment.prepare import (
    EXTRACTOR_DRAWS,
    Draws,
    Prepared,
    check_noise,
    prepare_draws,
)
from clfusion.experiment.recorders import ExperienceTable
from clfusion.experiment.results import Results
from clfusion.experiment.resume import Checkpoint
from clfusion.experiment.ssl import check_groups
from clfusion.experiment.stream import PRETRAIN_PROTOCOLS, check_domain_order
from clfusion.experiment.validation import validation_view

#: what an experiment evaluates on: the test rows, or a validation split of the training rows
SPLITS = ("test", "validation")
CHECKPOINT = ".checkpoint"


class Experiment:
    """One strategy over one benchmark's stream, for ``seeds`` seeds (module docstring).

    ``strategy``: a registered name, a :class:`~clfusion.core.strategy.Strategy` subclass or
    an instance (unregistered classes work: nothing needs packaging); ``params`` go over its
    parameters. ``benchmark``: a registered name, a :class:`~clfusion.core.source.Source` or
    ``None`` (the ``data`` folder or ``.npz``, else the default benchmark). ``ssl``: ``None``,
    ``"random"``, ``"unseen"`` or an :class:`~clfusion.experiment.ssl.SSLConfig`.
    ``loggers``: names, classes or objects observing the lifecycle hooks; ``evaluator``: the
    class that measures each seed (:class:`~clfusion.experiment.evaluation.Evaluator`);
    ``metrics``: metric plugin classes it measures besides the installed ones
    (:class:`~clfusion.experiment.evaluation.Metric` subclasses).
    ``out``: the folder results go to (``None``: nothing is written); ``resume`` continues
    the run there from its last finished experience, ``force`` replaces an earlier run.
    ``split="validation"`` evaluates on a validation split of the training rows (tuning).
    ``source``: the :class:`~clfusion.core.source.Source` ``benchmark`` and ``data`` already
    built (the runs of one bench share one build; the names are still checked and recorded).
    ``threads``: torch and BLAS threads while it prepares and runs, ``clfusion bench``'s
    default (:data:`~clfusion.core.threads.DEFAULT_THREADS`), so both pre-train the same
    extractor and give the same numbers; the caller's counts are put back after; ``None``
    runs on the process's own counts (``clfusion tune``'s workers set theirs).
    ``extractor``: ``per-seed`` (each seed pre-trains its own extractor, seeded by it) or
    ``one`` (one extractor for every seed: the seeds vary only the stream), see
    :mod:`clfusion.experiment.prepare`.
    """

    def __init__(
        self,
        strategy: Any,
        benchmark: Any = None,
        *,
        data: str | Path | None = None,
        params: dict[str, Any] | None = None,
        seeds: int = 3,
        experiences: int | None = None,
        classes_per_experience: int | None = None,
        domain_order: Any = None,
        batch_size: int = 32,
        ssl: Any = None,
        pretrain: str = "disjoint",
        noise: tuple[Any, ...] | None = None,
        evaluator: type = Evaluator,
        loggers: Any = (),
        metrics: Any = (),
        out: str | Path | None = None,
        resume: bool = False,
        force: bool = False,
        split: str = "test",
        progress: bool = True,
        cache: Path | None = None,
        threads: int | None = DEFAULT_THREADS,
        tuning: bool = False,
        source: Any = None,
        extractor: str = "per-seed",
    ) -> None:
        check_counts(seeds=seeds, experiences=experiences, batch_size=batch_size,
                     classes_per_experience=classes_per_experience, threads=threads)  # fmt: skip
        if experiences is not None and classes_per_experience is not None:
            raise UsageError("give --experiences or --classes-per-experience, not both")
        self.classes_per_experience = classes_per_experience
        self.strategy_cls, self.params = resolve_strategy(strategy, params)
        self.benchmark, self.source = resolve_source(benchmark, data, source)
        self.data = Path(data).resolve() if data is not None else None
        self.seeds, self.experiences, self.batch_size = seeds, experiences, batch_size
        self.ssl = resolve_ssl(ssl)
        self._check_plan(pretrain, split, extractor)
        self.extractor = extractor
        self.domain_order = check_domain_order(domain_order, [d.name for d in self.source.domains])
        self.pretrain, self.split, self.noise = pretrain, split, noise
        self.noise_record = check_noise(self.source, noise)
        self.evaluator, self.tuning = evaluator, tuning
        self.hooks = Hooks(resolve_loggers(loggers))
        #: the metric plugins measured, by the name results.json keeps them under
        self.metrics = resolve_metrics(metrics)
        self.out = as_path("out", out)
        self.resume, self.force, self.progress, self.cache = resume, force, progress, cache
        self.threads = threads
        #: the command line and options results.json's provenance records (set by the CLI)
        self.command: list[str] | None = None
        self.options: dict[str, Any] | None = None
        #: more top-level fields of results.json (an ablation's ``{"param", "value"}``)
        self.extra: dict[str, Any] = {}
        #: what ``resume`` continues from, loaded (and checked) once, when the plan is built
        self._loaded: tuple[dict[str, Any], Any] | None = None
        self._checkpoint = self._open_checkpoint()

    @property
    def name(self) -> str:
        """The strategy's name, as results.json records it."""
        return strategy_name(self.strategy_cls)

    def _check_plan(self, pretrain: str, split: str, extractor: str) -> None:
        """The choices, and the SSL options against the source's domains and groups."""
        if extractor not in EXTRACTOR_DRAWS:
            raise UsageError(
                f"extractor must be one of {', '.join(EXTRACTOR_DRAWS)}, got {extractor!r}"
            )
        if pretrain not in PRETRAIN_PROTOCOLS:
            raise UsageError(
                f"pretrain must be one of {', '.join(PRETRAIN_PROTOCOLS)}, got {pretrain!r}"
            )
        if split not in SPLITS:
            raise UsageError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        names = [d.name for d in self.source.domains]
        self.ssl.selected(names)
        has_groups = {d.name: bool((d.groups != "").any()) for d in self.source.domains}
        check_groups(self.ssl, names, has_groups)

    def settings(self) -> dict[str, Any]:
        """Everything that decides the outcome (a checkpoint continues only the same run)."""
        return {
            "strategy": self.name,
            "params": self.params,
            "benchmark": self.benchmark,
            "data": str(self.data) if self.data is not None else None,
            "seeds": self.seeds,
            "experiences": self.experiences,
            "batch_size": self.batch_size,
            "ssl": self.ssl.as_dict([d.name for d in self.source.domains]),
            "pretrain": self.pretrain,
            "noise": self.noise_record,
            "split": self.split,
            "threads": self.threads,
            "extractor": self.extractor,
            # only when given: the settings of a run made without it stay what they were
            **(
                {"classes_per_experience": self.classes_per_experience}
                if self.classes_per_experience is not None
                else {}
            ),
            **({"domain_order": list(self.domain_order)} if self.domain_order else {}),
        }

    def strategy_for(self, seed: int) -> Any:
        """A fresh strategy for ``seed``, by the one seed rule."""
        return self.strategy_cls.for_stream_seed(self.params, seed)

    # -- preparation ------------------------------------------------------------------------
    @property
    def layers(self) -> int:
        return int(self.strategy_cls.from_params(self.params).layers)

    def prepare(self, layers: set[int] | None = None, keep_inputs: bool | None = None) -> Draws:
        """Decode, pre-train and extract (:func:`~clfusion.experiment.prepare.prepare_draws`:
        one extractor per seed, or one for all), for this strategy's ``layers`` or every value
        of ``layers``; with ``split="validation"`` the test rows are replaced by a validation
        split of the training rows."""
        uses = capabilities.has(self.strategy_cls, "uses_inputs")
        keep = uses if keep_inputs is None else keep_inputs
        with threads_limited(self.threads):  # the count keys the extractor cache
            draws = prepare_draws(
                self.source,
                layers or {self.layers},
                list(range(self.seeds)),
                self.extractor,
                progress=self.progress,
                cache=self.cache,
                noise=self.noise,
                pretrain_protocol=self.pretrain,
                keep_inputs=keep,
            )
        return draws.map(validation_view) if self.split == "validation" else draws

    # -- the run ----------------------------------------------------------------------------
    def run(self, prepared: Draws | Prepared | None = None) -> Results:
        """Every seed not yet done (all of them, unless resuming); the summarised results,
        written to ``out`` when there is one. ``prepared`` (from :meth:`prepare`, shared by
        several experiments on one benchmark) saves preparing again; a single
        :class:`~clfusion.experiment.prepare.Prepared` serves every seed, and results.json
        then says one extractor was used."""
        with threads_limited(self.threads):
            return self._run(prepared)

    def _run(self, given: Draws | Prepared | None) -> Results:
        draws = given if given is not None else self.prepare()
        if isinstance(draws, Prepared):
            draws = Draws.one(draws, range(self.seeds))
        per_seed, current, strategy = self._resume_point()
        info = {"strategy": self.name, "benchmark": self.benchmark}
        info.update({"tuning": True} if self.tuning else {})
        if self.out is not None:
            table = ExperienceTable(self.out, list(self.source.classes))
            done = int(current["done"]) if current and current["seed"] == len(per_seed) else 0
            if self.resume:
                table.resume(len(per_seed), done)
            self.hooks.add(table)
        if not per_seed and current is None:  # a fresh run, not one resumed
            params = self.recorded_params()
            pretrain = draws.first.pretraining()
            self.hooks.hook.clfusion_after_pretrain(
                run=info, pretrain=pretrain, out=self.out, params=params
            )
        for seed in range(len(per_seed), self.seeds):
            strategy = self.strategy_for(seed)
            prepared = draws.for_seed(seed)
            per_seed.append(self._seed(strategy, prepared, seed, info, per_seed, current))
            self._save(per_seed, None, strategy.state_arrays())
        return self._finish(draws, per_seed, strategy)

    def _seed(
        self, strategy: Any, prepared: Prepared, seed: int, info: dict, done: list, current: Any
    ) -> dict[str, Any]:
        """One seed's run, checkpointed after every experience."""
        finished = list(done)
        return run_seed(
            strategy,
            prepared,
            seed,
            hooks=self.hooks,
            evaluator=self.evaluator,
            metrics=self.metrics,
            n_experiences=self.experiences,
            classes_per_experience=self.classes_per_experience,
            domain_order=self.domain_order,
            batch_size=self.batch_size,
            run_info=info,
            out=self.out,
            progress=self.progress,
            ssl=self.ssl if self.ssl.active else None,
            checkpoint=(lambda p: self._save(finished, p)) if self._checkpoint else None,
            resumed=current if current and current["seed"] == seed else None,
        )

    def _finish(self, draws: Draws, per_seed: list[dict], strategy: Any) -> Results:
        import torch

        from clfusion.core.device import current_device

        result = summarise(
            self.name, self.benchmark, self.recorded_params(), per_seed, draws.first, self.metrics
        )
        result["prepare_seconds"] = draws.seconds
        result["extractor_draws"] = draws.mode
        result["threads"] = self.threads if self.threads is not None else torch.get_num_threads()
        result["device"] = current_device()
        result.update(self.extra)
        result["provenance"] = provenance.collect(
            self.command, self.options if self.options is not None else self.settings(), draws
        )
        results = Results(result, strategy)
        if self.out is not None:
            results.write(self.out / "results.json")
            if self._checkpoint is not None:
                self._checkpoint.remove()
        return results

    def recorded_params(self) -> dict[str, Any]:
        """Every parameter of the strategy, defaults filled in (results.json's ``params``)."""
        return self.strategy_cls.from_params(self.params).get_params()

    # -- checkpoints ------------------------------------------------------------------------
    def _open_checkpoint(self) -> Checkpoint | None:
        """The checkpoint of ``out``; an earlier run there is refused without ``force`` (or
        ``resume``), and ``resume`` with other settings than the checkpoint's, here."""
        if self.out is None:
            if self.resume:
                raise UsageError("--resume needs --out: the folder of the run to continue")
            return None
        checkpoint = Checkpoint(self.out / CHECKPOINT, self.settings(), self.source)
        if self.resume and checkpoint.exists():
            self._loaded = checkpoint.load()  # other settings: one line now, before any work
        elif self.resume and (self.out / "results.json").exists():
            raise UsageError(f"--resume: the run in {self.out} is complete (results.json)")
        elif (self.out / "results.json").exists() and not self.force:
            raise UsageError(
                f"--out {self.out} already holds a run ({self.out / 'results.json'}); choose "
                "another folder or pass --force to replace it"
            )
        return checkpoint

    def _resume_point(self) -> tuple[list[dict], dict | None, Any]:
        """The seeds done, the current seed's progress and (all seeds done) the last seed's
        strategy; a fresh start removes an old checkpoint."""
        checkpoint, loaded = self._checkpoint, self._loaded
        if loaded is None:
            if checkpoint is not None:
                if self.resume:
                    self._say(f"--resume: no checkpoint in {self.out}: starting from the start")
                checkpoint.remove()
            return [], None, None
        progress, arrays = loaded
        per_seed, current = list(progress["per_seed"]), progress.get("current")
        current = {**current, "arrays": arrays} if current is not None else None
        self._say(_where(self.name, per_seed, current, self.seeds))
        strategy = None
        if len(per_seed) >= self.seeds:
            strategy = self.strategy_for(self.seeds - 1)
            strategy.load_state_arrays(arrays)
        return per_seed, current, strategy

    def _save(self, per_seed: list[dict], current: dict | None, arrays: Any = None) -> None:
        """The checkpoint: the seeds done and the current seed's progress (its strategy's
        arrays travel in ``current["arrays"]``, or ``arrays`` when a seed has just ended)."""
        if self._checkpoint is None:
            return
        if current is not None:
            current = dict(current)
            arrays = current.pop("arrays")
        self._checkpoint.save({"per_seed": per_seed, "current": current}, arrays)

    def _say(self, line: str) -> None:
        print(line, file=sys.stderr)


def _where(name: str, per_seed: list[dict], current: dict | None, seeds: int) -> str:
    """Where a resumed run continues, in one line."""
    if len(per_seed) >= seeds:
        return f"resuming {name}: every seed was done; writing the results"
    seed = len(per_seed)
    done = int(current["done"]) if current is not None and current["seed"] == seed else 0
    return f"resuming {name}: seed {seed}, after {done} experience(s) of it"
