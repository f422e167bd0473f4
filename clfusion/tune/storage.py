"""Where a study lives and how a killed worker's trial is found: Optuna's journal file or a
database (SQLite, PostgreSQL), clfusion's own heartbeat for database storages, and the reaping
of trials left RUNNING by a dead process (:mod:`clfusion.tune.study`'s docstring)."""

from __future__ import annotations

import os
import socket
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from clfusion.core.errors import ClfusionError, DataError, UsageError

DEFAULT_JOURNAL = "study.journal"


def open_storage(url: str | None, out: Path) -> tuple[Any, str]:
    """The Optuna storage for ``--storage`` (see the module docstring) and a printable name
    with any password hidden."""

    if url is None:
        out.mkdir(parents=True, exist_ok=True)
        return _journal(out / DEFAULT_JOURNAL), str(out / DEFAULT_JOURNAL)
    if "://" not in url:
        Path(url).parent.mkdir(parents=True, exist_ok=True)
        return _journal(Path(url)), str(Path(url))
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


#: what a study storage raises where its file was damaged: the journal's JSON decoder
#: (ValueError: a garbage line, bytes that are not UTF-8), Optuna's replay of a log it does not
#: know (AssertionError "Should not reach."), SQLite's "file is not a database" (SQLAlchemy,
#: Optuna's StorageInternalError), a value of the wrong type (TypeError, KeyError)
_DAMAGE = (ValueError, AssertionError, TypeError, KeyError, IndexError)


@contextmanager
def readable(shown: str) -> Iterator[None]:
    """Turn a damaged study storage's error inside the block into one line naming it and
    saying what to do (a traceback of 20 to 100 lines otherwise)."""
    import optuna
    from sqlalchemy.exc import SQLAlchemyError

    try:
        yield
    except ClfusionError:
        raise
    except (*_DAMAGE, SQLAlchemyError, optuna.exceptions.StorageInternalError) as exc:
        cause = exc.__cause__ if isinstance(exc, optuna.exceptions.StorageInternalError) else exc
        first = str(cause or exc).strip().splitlines()
        reason = f"{type(cause or exc).__name__}: {first[0][:160]}" if first else type(exc).__name__
        raise DataError(f"{shown}: {damaged()} ({reason})") from None


def damaged() -> str:
    """What the one line says about a damaged study, and what to do."""
    return (
        "the study storage is damaged or not a study, and cannot be read; start a new study "
        "(another --study name or --out folder), keeping the damaged one aside"
    )


def check_values(trials: list[Any], shown: str) -> None:
    """Every complete trial's value is a finite number (a value edited to 'NaN' in SQLite had
    made Optuna compare a string with a float: ``TypeError``)."""
    import math

    for trial in trials:
        value = trial.value
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
        ):
            raise DataError(
                f"{shown}: trial {trial.number} holds the value {value!r}, not a finite A_D: "
                f"{damaged()}"
            )


def _journal(path: Path) -> Any:
    """Optuna's journal storage on ``path``, whose log it replays when opened."""
    import optuna

    backend = optuna.storages.journal.JournalFileBackend(str(path))
    with readable(str(path)):
        return optuna.storages.JournalStorage(backend)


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


def storage_of(study: Any) -> Any:
    """The storage a study was opened on (Optuna keeps it as ``Study._storage``)."""
    return study._storage


def _fail_stale_heartbeats(study: Any) -> list[int]:
    """Optuna's own check, in a database storage: RUNNING trials whose heartbeat is older
    than ``GRACE_S`` are marked FAIL (and retried once by the storage's callback)."""
    import optuna
    from optuna.trial import TrialState

    if not getattr(storage_of(study), "get_heartbeat_interval", lambda: None)():
        return []
    running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    failed = study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
    return sorted(t.number for t in failed if t.number in running)
