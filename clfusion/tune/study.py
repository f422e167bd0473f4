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
machine is left alone (it may be alive); it never counts as complete. See
``docs/reliability.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import sys
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities
from clfusion.core.errors import ClfusionError, DataError, UsageError
from clfusion.core.files import atomic_write
from clfusion.core.threads import DEFAULT_THREADS, limit_threads, per_worker
from clfusion.experiment.ssl import SSLConfig

#: part of each domain's training rows that plays the test role while tuning
VALIDATION_FRACTION = 0.25
#: fixed, like the train/test split seed: every trial and worker sees the same validation rows
VALIDATION_SEED = 12345
DEFAULT_JOURNAL = "study.journal"
BEST_FILE = "best_params.json"


# -- search space ---------------------------------------------------------------------------
def _json_or_text(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _number(text: str) -> int | float | None:
    value = _json_or_text(text.strip())
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return value


def parse_space(items: list[str]) -> tuple[dict[str, dict], dict[str, Any]]:
    """Split ``--param`` texts into a search space (name -> spec) and fixed parameters."""
    space: dict[str, dict] = {}
    fixed: dict[str, Any] = {}
    for text in items:
        if "=" not in text:
            raise UsageError(f"--param takes name=low:high, name=a|b|c or name=value, got {text!r}")
        name, value = (part.strip() for part in text.split("=", 1))
        if not name:
            raise UsageError(f"--param {text!r} has no parameter name")
        if name in space or name in fixed:
            raise UsageError(f"--param {name} is given twice")
        parts = value.split(":")
        if "|" in value:
            choices = [_json_or_text(c.strip()) for c in value.split("|")]
            if len(set(map(json.dumps, choices))) != len(choices):
                raise UsageError(f"--param {name}: repeated choice in {value!r}")
            space[name] = {"type": "categorical", "choices": choices}
        elif len(parts) in (2, 3) and all(_number(p) is not None for p in parts[:2]):
            low, high = _number(parts[0]), _number(parts[1])
            log = len(parts) == 3
            if log and parts[2].strip() != "log":
                raise UsageError(f"--param {name}: the third part of a range can only be 'log'")
            if not low < high:
                raise UsageError(f"--param {name}: the range needs low < high, got {value!r}")
            if log and low <= 0:
                raise UsageError(f"--param {name}: a log range needs bounds > 0, got {value!r}")
            kind = "int" if isinstance(low, int) and isinstance(high, int) else "float"
            space[name] = {"type": kind, "low": low, "high": high, "log": log}
        else:
            fixed[name] = _json_or_text(value)
    if not space:
        raise UsageError("nothing to tune: give at least one --param name=low:high or name=a|b")
    return space, fixed


def distributions(space: dict[str, dict]) -> dict[str, Any]:
    """The Optuna distributions of a parsed search space."""
    from optuna.distributions import (
        CategoricalDistribution,
        FloatDistribution,
        IntDistribution,
    )

    out: dict[str, Any] = {}
    for name, spec in space.items():
        if spec["type"] == "categorical":
            out[name] = CategoricalDistribution(spec["choices"])
        elif spec["type"] == "int":
            out[name] = IntDistribution(spec["low"], spec["high"], log=spec["log"])
        else:
            out[name] = FloatDistribution(spec["low"], spec["high"], log=spec["log"])
    return out


def corner_params(space: dict[str, dict], fixed: dict[str, Any]) -> list[dict[str, Any]]:
    """Parameter sets at the edges of the space (every bound, every choice), to reject a
    space the strategy cannot take before any trial runs."""
    base = dict(fixed)
    for name, spec in space.items():
        base[name] = spec["choices"][0] if spec["type"] == "categorical" else spec["low"]
    out = [base]
    for name, spec in space.items():
        values = spec["choices"] if spec["type"] == "categorical" else [spec["high"]]
        out += [{**base, name: v} for v in values]
    return out


def layer_values(space: dict[str, dict], fixed: dict[str, Any], strategy_cls: type) -> set[int]:
    """Every intra-layer depth a trial may ask for, so features are extracted once for all."""
    layers = set()
    for params in corner_params(space, fixed):
        layers.add(int(strategy_cls.from_params(params).layers))
    spec = space.get("layers")
    if spec and spec["type"] == "int":
        layers |= set(range(int(spec["low"]), int(spec["high"]) + 1))
    return layers


# -- validation split -----------------------------------------------------------------------
def validation_view(
    prepared: Any, fraction: float = VALIDATION_FRACTION, seed: int = VALIDATION_SEED
) -> Any:
    """A :class:`~clfusion.experiment.runner.Prepared` whose ``test`` rows are carved from the
    training
    rows (stratified by class, whole groups only) and whose ``train`` rows are the rest.

    The real test rows are not in the view at all, so nothing evaluated while tuning can be a
    test sample. Rows declared ``unlabeled`` are kept as they are.
    """
    from clfusion.experiment.stream import DomainFeatures, _carve

    feats: dict[int, list] = {}
    sizes: list[str] = []
    for k, domains in prepared.features.items():
        feats[k] = []
        for dom in domains:
            held = _carve(dom.y["train"], dom.groups["train"], fraction, seed)
            if not held.any() or held.all():
                raise DataError(
                    f"domain {dom.name!r}: its {len(held)} training rows are too few (or in too "
                    "few groups) to carve a validation split for tuning"
                )
            X, y, groups, inputs = (
                {"train": a["train"][~held], "test": a["train"][held], "unlabeled": a["unlabeled"]}
                if a
                else {}
                for a in (dom.X, dom.y, dom.groups, dom.inputs)
            )
            classes = np.unique(y["train"])
            feats[k].append(DomainFeatures(dom.name, X, y, groups, classes, inputs))
            if k == min(prepared.features):
                sizes.append(f"{dom.name} {int((~held).sum())}/{int(held.sum())}")
    note = (
        f"tuning on a validation split of the training rows ({fraction:.0%}, stratified, by "
        f"group where groups exist; train/validation: {', '.join(sizes)}); test rows unused"
    )
    return dataclasses.replace(prepared, features=feats, notes=[*prepared.notes, note])


# -- storage ----------------------------------------------------------------------------------
def open_storage(url: str | None, out: Path) -> tuple[Any, str]:
    """The Optuna storage for ``--storage`` (see the module docstring) and a printable name
    with any password hidden."""
    import optuna

    if url is None:
        out.mkdir(parents=True, exist_ok=True)
        path = out / DEFAULT_JOURNAL
        backend = optuna.storages.journal.JournalFileBackend(str(path))
        return optuna.storages.JournalStorage(backend), str(path)
    if "://" not in url:
        path = Path(url)
        path.parent.mkdir(parents=True, exist_ok=True)
        backend = optuna.storages.journal.JournalFileBackend(str(path))
        return optuna.storages.JournalStorage(backend), str(path)
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        parsed = make_url(url)
    except ArgumentError as exc:
        raise UsageError(f"--storage: not a database URL: {exc}") from None
    shown = parsed.render_as_string(hide_password=True)
    if parsed.drivername == "postgresql":
        # SQLAlchemy 2.1 reads plain postgresql:// as psycopg 3; clfusion[postgres] installs
        # psycopg2, so use it unless psycopg 3 is there
        try:
            import psycopg  # noqa: F401
        except ImportError:
            parsed = parsed.set(drivername="postgresql+psycopg2")
            url = parsed.render_as_string(hide_password=False)
    try:
        return _rdb_storage(url), shown
    except ImportError as exc:
        raise UsageError(
            f"--storage {shown}: database driver missing ({exc}); for PostgreSQL install "
            "clfusion[postgres] (psycopg2-binary)"
        ) from None
    except Exception as exc:  # connection refused, unknown database, bad credentials
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"--storage {shown}: cannot open the study storage: {first}") from None


#: database storages: a worker records a heartbeat every HEARTBEAT_S seconds while it runs a
#: trial; a RUNNING trial without one for GRACE_S seconds (its worker killed, on any machine)
#: is failed by the next worker to ask for a trial, and its parameters retried once
HEARTBEAT_S = 60
GRACE_S = 180


def _rdb_storage(url: str) -> Any:
    import optuna

    with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna since 2.8
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(
            url,
            heartbeat_interval=HEARTBEAT_S,
            grace_period=GRACE_S,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                max_retry=1
            ),
        )


@contextmanager
def heartbeat(storage: Any, study: Any, trial: Any) -> Iterator[None]:
    """While the block runs, record ``trial``'s heartbeat every ``HEARTBEAT_S`` seconds in a
    storage that keeps heartbeats (Optuna drives this only inside ``study.optimize``; clfusion
    runs an ask-and-tell loop, so it beats itself). Elsewhere (journal file) a no-op."""
    interval = getattr(storage, "get_heartbeat_interval", lambda: None)()
    if not interval:
        yield
        return
    study_id = storage.get_study_id_from_name(study.study_name)
    trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, trial.number)
    stop = threading.Event()

    def beat() -> None:
        while True:
            storage.record_heartbeat(trial_id)
            if stop.wait(interval):
                return

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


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
    study = optuna.create_study(
        storage=storage, study_name=job.study, direction="maximize", load_if_exists=True
    )
    seed = np.random.SeedSequence([job.sampler_seed, worker, len(study.trials)])
    sampler = optuna.samplers.TPESampler(
        seed=int(seed.generate_state(1)[0]),
        n_startup_trials=min(10, max(2, job.trials // 4)),
    )
    study = optuna.load_study(study_name=job.study, storage=storage, sampler=sampler)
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


def evaluate(
    strategy_cls: type,
    params: dict[str, Any],
    view: Any,
    job: TuneJob,
) -> tuple[float, dict[str, Any]]:
    """Mean validation A_D over the job's seeds, and what else a trial records."""
    from clfusion.experiment.runner import run_seed

    ssl = job.ssl_config()
    a_d, accuracy = [], []
    for seed in range(job.seeds):
        result = run_seed(
            strategy_cls.from_params(params),
            view,
            seed,
            n_experiences=job.experiences,
            batch_size=job.batch_size,
            progress=False,
            ssl=ssl,
            run_info={"strategy": job.strategy, "benchmark": job.benchmark, "tuning": True},
        )
        a_d.append(result["A_D"])
        if "ssl" in result:
            accuracy.append(result["ssl"]["pseudo_label_accuracy"])
    info: dict[str, Any] = {"A_D_per_seed": a_d}
    if accuracy:
        info["pseudo_label_accuracy_per_seed"] = accuracy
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
        self.strategy_cls: Any = None

    def setup(self) -> bool:
        """False when the study is already complete (nothing is prepared then)."""
        import optuna

        from clfusion.core import registry
        from clfusion.experiment.runner import prepare

        job = self.job
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        limit_threads(self.threads)
        self.strategy_cls = registry.lookup("strategies", job.strategy)
        benchmark = registry.lookup("benchmarks", job.benchmark)
        self.study, _ = open_study(job, self.worker)  # a bad storage fails before the features
        if len(complete_trials(self.study)) >= job.trials:
            return False
        source = benchmark.build(Path(job.data) if job.data else None)
        layers = layer_values(job.space, job.fixed, self.strategy_cls)
        prepared = prepare(
            source,
            layers,
            progress=self.progress,
            pretrain_protocol=self.job.pretrain,
            keep_inputs=capabilities.has(self.strategy_cls, "uses_inputs"),
        )
        self.view = validation_view(prepared)
        if self.worker == 0:
            for note in self.view.notes:
                print(note, file=sys.stderr)
        return True

    def loop(self) -> int:
        """Run trials; returns how many this process completed."""
        from optuna.trial import TrialState
        from tqdm.auto import tqdm

        job, study = self.job, self.study
        dists = distributions(job.space)
        who = f"{socket.gethostname()}:{os.getpid()}"
        mine = 0
        done = len(complete_trials(study))
        bar = tqdm(
            total=job.trials,
            initial=min(done, job.trials),
            desc="trials",
            disable=not self.progress,
        )
        try:
            while done < job.trials:
                for number in reap_dead_trials(study):
                    print(
                        f"clfusion: trial {number} was left RUNNING by a killed worker: marked "
                        "FAIL, its parameters queued again",
                        file=sys.stderr,
                    )
                with warnings.catch_warnings():  # clfusion beats itself: see heartbeat()
                    warnings.filterwarnings("ignore", message="Heartbeat of storage")
                    trial = study.ask(dists)
                trial.set_user_attr("worker", who)
                try:
                    params = {**job.fixed, **trial.params}
                    with heartbeat(_storage_of(study), study, trial):
                        value, info = evaluate(self.strategy_cls, params, self.view, job)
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


def _alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine runs (a zombie, killed but not yet reaped by
    its parent, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rpartition(")")[2].split()[0] != "Z"


def reap_dead_trials(study: Any) -> list[int]:
    """Mark FAIL every RUNNING trial whose worker process on this machine has died (module
    docstring), queue each one's parameters again unless it was itself a retry, and return
    the numbers of the trials failed."""
    from optuna.trial import TrialState

    reaped = _fail_stale_heartbeats(study)
    host = socket.gethostname()
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        name, _, pid = str(trial.user_attrs.get("worker", "")).rpartition(":")
        if name != host or not pid.isdigit() or _alive(int(pid)):
            continue
        try:
            study.tell(trial.number, state=TrialState.FAIL)
        except (RuntimeError, ValueError):  # another worker reaped it first
            continue
        reaped.append(trial.number)
        if "retry_of" not in trial.user_attrs and "failed_trial" not in trial.system_attrs:
            study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
    return reaped


def _storage_of(study: Any) -> Any:
    """The storage a study was opened on (Optuna keeps it as ``Study._storage``)."""
    return study._storage


def _fail_stale_heartbeats(study: Any) -> list[int]:
    """Optuna's own check, in a database storage: RUNNING trials whose heartbeat is older
    than ``GRACE_S`` are marked FAIL (and retried once by the storage's callback)."""
    import optuna
    from optuna.trial import TrialState

    if not getattr(_storage_of(study), "get_heartbeat_interval", lambda: None)():
        return []
    running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    failed = study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
    return sorted(t.number for t in failed if t.number in running)


def run_worker(
    job: TuneJob, worker: int = 0, progress: bool = True, threads: int | None = None
) -> int:
    """Prepare once, then run trials; returns how many this process completed."""
    one = Worker(job, worker, progress, threads)
    return one.loop() if one.setup() else 0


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
    failed = [(w, c.exitcode) for w, c in enumerate(children, 1) if c.exitcode != 0]
    if failed:
        raise ClfusionError(f"tuning worker {failed[0][0]} failed (exit code {failed[0][1]})")
    return write_best(job)


def write_best(job: TuneJob) -> dict[str, Any]:
    """``OUT/best_params.json`` from the study's best trial (written to a temporary file, then
    renamed, so an interrupted write never leaves half a file)."""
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
