"""``clfusion tune``: search a strategy's parameters with Optuna on a validation split.

Why a validation split: a parameter chosen by its test accuracy makes that test accuracy an
optimistic estimate. Tuning here never touches the test rows: :func:`validation_view` carves a
stratified, group-aware part of each domain's *training* rows to play the test role, and the
rest of the training rows are the stream; the real test rows are left out of the view entirely.

Search space (``--param``, repeatable):

* ``name=low:high`` a uniform range: integers if both bounds are integers, else floats;
  ``name=low:high:log`` samples on a log scale (bounds > 0);
* ``name=a|b|c`` a categorical choice (each value read as JSON where it parses: numbers,
  true/false, else a string);
* ``name=value`` a fixed parameter, not searched.

Storage: by default Optuna's journal file ``OUT/study.journal`` (``JournalFileBackend``): an
embedded file that needs no server, survives an interruption (rerun the same command and the
study continues from its completed trials) and takes file locks, so ``--workers K`` local
processes can share it. ``--storage URL`` takes an SQLAlchemy URL instead:
``postgresql://user@host/db`` lets processes on one machine or many share one study (start
``clfusion tune`` with the same ``--storage`` and ``--study`` on each; give each machine its own
``--sampler-seed``, or their first random trials coincide); ``sqlite:///FILE`` works for one
process, and ``--workers`` above 1 with SQLite is refused, since SQLite's locking makes
concurrent writers fail with "database is locked" under load.

``--trials N`` is the number of completed trials the study should hold: a resumed study runs
only the missing ones, and trial numbers continue. Concurrent workers each stop once the study
has N completed trials, so up to K-1 extra trials may finish. A trial that fails (or is
interrupted) is recorded as FAIL and does not count. A worker killed outright (SIGKILL, out of
memory, power) cannot record anything: its trial stays RUNNING until a worker on the same
machine next starts or asks for a trial, which finds that the process named by the trial's
``worker`` attribute (``host:pid``) no longer runs, marks the trial FAIL and queues its
parameters once more as a new trial (user attribute ``retry_of``; a retried trial is not
retried again). In a database storage (``sqlite://``, ``postgresql://``) every worker also
records a heartbeat while it runs a trial (:func:`heartbeat`), so a trial of a worker killed on
another machine is failed once its heartbeat is ``GRACE_S`` seconds old, and retried once
(Optuna's ``RetryHeartbeatStaleTrialCallback``). In the journal file a RUNNING trial of another
machine is left alone (it may be alive); it never counts as complete. A local worker of
``--workers K`` killed by a signal is a warning, not a failure: its trial is retried, the first
process runs whatever the study still lacks, and the command writes ``best_params.json`` and
exits 0; a worker that exits with an error (status 1 or 2) still fails the command. See
``docs/reliability.md``.
"""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core.errors import ClfusionError, DataError, UsageError
from clfusion.core.files import atomic_write
from clfusion.core.threads import DEFAULT_THREADS, limit_threads, per_worker
from clfusion.experiment.ssl import SSLConfig
from clfusion.experiment.validation import VALIDATION_FRACTION, VALIDATION_SEED
from clfusion.tune.history import write_history
from clfusion.tune.space import distributions, layer_values
from clfusion.tune.storage import (
    check_values,
    heartbeat,
    open_storage,
    readable,
    reap_dead_trials,
    storage_of,
)

BEST_FILE = "best_params.json"


# -- the work of one worker -------------------------------------------------------------------
@dataclass
class TuneJob:
    """Everything a worker process needs (plain values, so it crosses a spawn boundary)."""

    strategy: str
    benchmark: str
    data: str | None
    space: dict[str, dict]
    fixed: dict[str, Any]
    trials: int
    seeds: int
    experiences: int | None
    batch_size: int
    ssl: dict = field(default_factory=dict)
    pretrain: str = "disjoint"
    storage: str | None = None
    study: str = ""
    out: str = "."
    sampler_seed: int = 0
    #: torch/BLAS threads in all, shared among the workers
    # (:func:`~clfusion.core.threads.per_worker`)
    threads: int = DEFAULT_THREADS
    classes_per_experience: int | None = None
    domain_order: str | None = None

    def settings(self) -> dict[str, Any]:
        """What makes two runs the same study (stored with it, checked on resume)."""
        return {
            "strategy": self.strategy,
            "benchmark": self.benchmark,
            "data": self.data,
            "space": self.space,
            "fixed": self.fixed,
            "seeds": self.seeds,
            "experiences": self.experiences,
            "batch_size": self.batch_size,
            "ssl": self.ssl,
            "pretrain": self.pretrain,
            # pre-trained weights depend on the thread count: a study resumed with another
            # would compare trials on different features
            "threads": self.threads,
            "validation": {"fraction": VALIDATION_FRACTION, "seed": VALIDATION_SEED},
            **(
                {"classes_per_experience": self.classes_per_experience}
                if self.classes_per_experience is not None
                else {}
            ),
            **({"domain_order": self.domain_order} if self.domain_order else {}),
        }

    def ssl_config(self) -> SSLConfig:
        ssl = dict(self.ssl)
        domains = ssl.pop("domains", None)
        return SSLConfig(**ssl, domains=tuple(domains) if domains is not None else None)


def _settings_json(settings: dict) -> str:
    return json.dumps(settings, sort_keys=True)


def open_study(job: TuneJob, worker: int) -> tuple[Any, str]:
    """Create or resume the study, refusing one that was made with other settings.

    The TPE sampler is seeded from ``--sampler-seed``, the worker's index and the number of
    trials already in the study: a run is reproducible from the same state, while a resumed
    study or a second worker does not replay the random start-up trials already tried.
    """
    import optuna

    storage, shown = open_storage(job.storage, Path(job.out))
    with readable(shown):  # a damaged journal or database: one line naming it
        study = optuna.create_study(
            storage=storage, study_name=job.study, direction="maximize", load_if_exists=True
        )
        seed = np.random.SeedSequence([job.sampler_seed, worker, len(study.trials)])
        sampler = optuna.samplers.TPESampler(
            seed=int(seed.generate_state(1)[0]),
            n_startup_trials=min(10, max(2, job.trials // 4)),
        )
        study = optuna.load_study(study_name=job.study, storage=storage, sampler=sampler)
        check_values(complete_trials(study), shown)
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise UsageError(f"study {job.study!r} in {shown} does not maximise; use another --study")
    mine = _settings_json(job.settings())
    stored = study.user_attrs.get("clfusion")
    if stored is None:
        study.set_user_attr("clfusion", mine)
    elif stored != mine:
        old, new = json.loads(stored), job.settings()
        key = next(k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k))
        raise UsageError(
            f"study {job.study!r} in {shown} was made with other settings ({key}: "
            f"{old.get(key)!r}, now {new.get(key)!r}); use another --study or --out"
        )
    return study, shown


def experiment(job: TuneJob, params: dict[str, Any], source: Any = None) -> Any:
    """The :class:`~clfusion.experiment.experiment.Experiment` a trial of ``job`` with
    ``params`` runs: the job's stream and seeds, scored on the validation split."""
    from clfusion.experiment.experiment import Experiment

    return Experiment(
        job.strategy,
        source if source is not None else job.benchmark,
        data=job.data if source is None else None,
        params=params,
        seeds=job.seeds,
        experiences=job.experiences,
        classes_per_experience=job.classes_per_experience,
        domain_order=job.domain_order,
        batch_size=job.batch_size,
        ssl=job.ssl_config(),
        pretrain=job.pretrain,
        split="validation",
        progress=False,
        tuning=True,
        threads=None,  # the worker's own share (Worker.run set it): per_worker(threads, workers)
    )


def evaluate(
    job: TuneJob, params: dict[str, Any], view: Any, source: Any = None
) -> tuple[float, dict[str, Any]]:
    """A trial: the mean validation A_D over the job's seeds (its experiment's), and what
    else a trial records."""
    results = experiment(job, params, source).run(prepared=view)
    a_d = [r["A_D"] for r in results.per_seed]
    info: dict[str, Any] = {"A_D_per_seed": a_d}
    if "ssl" in results.per_seed[0]:
        info["pseudo_label_accuracy_per_seed"] = [
            r["ssl"]["pseudo_label_accuracy"] for r in results.per_seed
        ]
    return float(np.mean(a_d)), info


def complete_trials(study: Any) -> list[Any]:
    from optuna.trial import TrialState

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


class Worker:
    """One tuning process: :meth:`setup` opens the study and prepares the features (once per
    process), :meth:`loop` runs trials until the study holds ``job.trials`` completed ones."""

    def __init__(
        self, job: TuneJob, worker: int = 0, progress: bool = True, threads: int | None = None
    ) -> None:
        self.job, self.worker, self.progress, self.threads = job, worker, progress, threads
        self.study: Any = None
        self.view: Any = None
        self.source: Any = None
        self.strategy_cls: Any = None

    def setup(self) -> bool:
        """False when the study is already complete (nothing is prepared then)."""
        import optuna

        job = self.job
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        limit_threads(self.threads)
        self.study, _ = open_study(job, self.worker)  # a bad storage fails before the features
        if len(complete_trials(self.study)) >= job.trials:
            return False
        exp = experiment(job, job.fixed)
        exp.progress = self.progress
        self.source, self.strategy_cls = exp.source, exp.strategy_cls
        layers = layer_values(job.space, job.fixed, self.strategy_cls)
        self.view = exp.prepare(layers=layers)
        if self.worker == 0:
            for note in self.view.notes:
                print(note, file=sys.stderr)
        return True

    def loop(self) -> int:
        """Run trials; returns how many this process completed."""
        from optuna.trial import TrialState

        from clfusion.core.progress import bar as progress_bar

        job, study = self.job, self.study
        dists = distributions(job.space)
        who = f"{socket.gethostname()}:{os.getpid()}"
        mine = 0
        done = len(complete_trials(study))
        bar = progress_bar(
            total=job.trials,
            initial=min(done, job.trials),
            desc="trials",
            disable=not self.progress,
        )
        try:
            while done < job.trials:
                _reap(study)
                with warnings.catch_warnings():  # clfusion beats itself: see heartbeat()
                    warnings.filterwarnings("ignore", message="Heartbeat of storage")
                    trial = study.ask(dists)
                trial.set_user_attr("worker", who)
                if surplus(study, trial.number, job.trials):  # the others hold the rest
                    trial.set_user_attr("surplus", True)
                    study.tell(trial, state=TrialState.FAIL)
                    break
                try:
                    params = {**job.fixed, **trial.params}
                    with heartbeat(storage_of(study), study, trial):
                        value, info = evaluate(job, params, self.view, self.source)
                    for key, val in info.items():
                        trial.set_user_attr(key, val)
                except BaseException:
                    study.tell(trial, state=TrialState.FAIL)
                    raise
                if not math.isfinite(value):
                    study.tell(trial, state=TrialState.FAIL)
                    raise DataError(f"trial {trial.number} gave a non-finite A_D ({value})")
                study.tell(trial, value)
                mine += 1
                done = len(complete_trials(study))
                bar.n = min(done, job.trials)
                bar.set_postfix(best=f"{study.best_value:.2f}")
                bar.refresh()
        finally:
            bar.close()
        return mine


def surplus(study: Any, number: int, trials: int) -> bool:
    """Whether trial ``number`` is one too many: ``trials`` complete or running trials were
    asked for before it. Two workers that both saw 39 of 40 complete asked for one each, and
    the study ended with 41; the later one now stops without running (marked FAIL, with the
    user attribute ``surplus``). A running trial whose worker dies is failed and rerun
    (:func:`_reap`), so the study still ends with ``trials`` complete ones."""
    from optuna.trial import TrialState

    states = (TrialState.COMPLETE, TrialState.RUNNING)
    ahead = [t for t in study.get_trials(deepcopy=False, states=states) if t.number < number]
    return len(ahead) >= trials


def _reap(study: Any) -> None:
    """Fail and requeue the trials of dead workers (:func:`reap_dead_trials`), saying so."""
    for number in reap_dead_trials(study):
        print(
            f"clfusion: trial {number} was left RUNNING by a killed worker: marked FAIL, its "
            "parameters queued again",
            file=sys.stderr,
        )


def _child(job: TuneJob, worker: int, threads: int, ready: Any, go: Any) -> None:
    """Entry point of a spawned worker: it prepares its features, says it is ready and waits
    for the others, so all workers start their trials together; user errors are one line and
    an exit status."""
    try:
        one = Worker(job, worker, progress=False, threads=threads)
        active = one.setup()
        ready.set()
        go.wait()
        if active:
            one.loop()
    except UsageError as exc:
        print(f"clfusion: worker {worker}: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except ClfusionError as exc:
        print(f"clfusion: worker {worker}: error: {exc}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)


def run(job: TuneJob, workers: int = 1, progress: bool = True) -> dict[str, Any]:
    """Run ``workers`` local processes (this one and ``workers - 1`` spawned) against the
    study, then write and return the best parameters.

    This process prepares its features first (so pre-trained extractors are cached before the
    children load them), then starts the children and waits until each has prepared (or died)
    before any worker runs a trial.
    """
    import multiprocessing as mp
    import time

    if workers > 1 and job.storage and job.storage.startswith("sqlite"):
        raise UsageError(
            "--workers above 1 cannot share an SQLite study reliably; use the default journal "
            "file (leave --storage out) or a postgresql:// storage"
        )
    threads = per_worker(job.threads, workers)
    first = Worker(job, 0, progress, threads)
    if not first.setup():
        return write_best(job)
    ctx = mp.get_context("spawn")
    go = ctx.Event()
    ready = [ctx.Event() for _ in range(1, workers)]
    children = [
        ctx.Process(target=_child, args=(job, w, threads, ready[w - 1], go))
        for w in range(1, workers)
    ]
    try:
        for child in children:
            child.start()
        while not all(e.is_set() or not c.is_alive() for e, c in zip(ready, children, strict=True)):
            time.sleep(0.05)
        go.set()
        first.loop()
    except BaseException:
        for child in children:
            child.terminate()
            child.join()
        raise
    for child in children:
        child.join()
    _after_workers(first, [(w, c.pid, c.exitcode) for w, c in enumerate(children, 1)])
    return write_best(job)


def _after_workers(first: Worker, ended: list[tuple[int, Any, Any]]) -> None:
    """Judge the children's ``(worker, pid, exit code)`` once they have ended.

    A worker that exited with an error (a positive code: 1 a data error, 2 a usage error)
    fails the command. A worker killed by a signal (a negative code: SIGKILL, the OOM killer)
    is a warning: its RUNNING trial is failed and queued again, this process runs the trials
    still missing (the retry among them), and the study ends complete all the same.
    """
    errors = [(w, code) for w, _, code in ended if code is not None and code > 0]
    if errors:
        raise ClfusionError(f"tuning worker {errors[0][0]} failed (exit code {errors[0][1]})")
    killed = [(w, pid, -code) for w, pid, code in ended if code is not None and code < 0]
    if not killed:
        return
    study = first.study
    _reap(study)  # a trial left RUNNING after this process's last trial
    first.loop()  # the trials the killed worker did not finish, if the study is short of them
    host = socket.gethostname()
    for w, pid, sig in killed:
        fails = [t for t in study.get_trials(deepcopy=False) if t.state.name == "FAIL"]
        failed = [t for t in fails if t.user_attrs.get("worker") == f"{host}:{pid}"]
        what = "its running trial was failed and retried" if failed else "it ran no trial then"
        print(
            f"clfusion: warning: tuning worker {w} was killed (signal {sig}); {what}",
            file=sys.stderr,
        )


def write_best(job: TuneJob) -> dict[str, Any]:
    """``OUT/best_params.json`` from the study's best trial (written to a temporary file, then
    renamed, so an interrupted write never leaves half a file), and beside it the trials table
    and figures of :func:`clfusion.tune.history.write_history`."""
    study, shown = open_study(job, 0)
    done = complete_trials(study)
    if not done:
        raise DataError(f"study {job.study!r} has no completed trial")
    best = max(done, key=lambda t: t.value)
    record = {
        "strategy": job.strategy,
        "benchmark": job.benchmark,
        "data": job.data,
        "params": {**job.fixed, **best.params},
        "searched": sorted(job.space),
        "value": best.value,
        "metric": "A_D (percent) on the validation split of the training rows, mean over seeds",
        "trial": best.number,
        "complete_trials": len(done),
        "study": job.study,
        "storage": shown,
        "seeds": job.seeds,
        "ssl": job.ssl,
        "threads": job.threads,
    }
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / BEST_FILE, json.dumps(record, indent=2))
    record["path"] = str(out / BEST_FILE)
    # the best trial's spread over seeds, for the printed summary (best_params.json is unchanged)
    record["A_D_per_seed"] = best.user_attrs.get("A_D_per_seed")
    record["history"], record["history_notes"] = write_history(study, out)
    return record


def load_params_file(path: Path, strategy: str) -> dict[str, Any]:
    """Parameters from ``bench --params FILE``: a ``best_params.json`` written by ``tune``
    (its ``params``; refused if it was tuned for another strategy) or a plain JSON object."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"--params: no file {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"--params {path}: not a JSON file ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"--params {path}: expected a JSON object of parameters")
    if isinstance(data.get("params"), dict):
        tuned_for = data.get("strategy")
        if tuned_for is not None and tuned_for != strategy:
            raise UsageError(
                f"--params {path} holds parameters of strategy {tuned_for!r}, not {strategy!r}"
            )
        return dict(data["params"])
    return data
