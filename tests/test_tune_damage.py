"""A damaged tune study is one line naming its file and what to do (issue 35 item 4): SQLite
bytes overwritten (was 102 lines ending in ``StorageInternalError``), a trial value edited to
'NaN' (``TypeError: '<' not supported``), a garbage line appended to the journal
(``JSONDecodeError``), a journal of binary bytes (``UnicodeDecodeError``, or ``AssertionError:
Should not reach.`` where the bytes parse as a log of an unknown kind)."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import optuna
import pytest
from featurefolder import feature_folder

from clfusion.cli.main import main
from clfusion.core.errors import DataError
from clfusion.tune import study as tune
from clfusion.tune.space import distributions

SAID = "the study storage is damaged or not a study, and cannot be read; start a new study"


def _job(out: Path, storage: str | None = None) -> tune.TuneJob:
    return tune.TuneJob(
        strategy="exfecam", benchmark="folder", data=None,
        space={"threshold": {"type": "float", "low": 0.5, "high": 0.99, "log": False}},
        fixed={}, trials=3, seeds=1, experiences=None, batch_size=32, study="s",
        out=str(out), threads=1, storage=storage,
    )  # fmt: skip


def _filled(job: tune.TuneJob) -> tune.TuneJob:
    """The job's study with two complete trials."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study, _ = tune.open_study(job, 0)
    for value in (50.0, 60.0):
        trial = study.ask(distributions(job.space))
        study.tell(trial, value)
    return job


def _refused(job: tune.TuneJob, shown: str, *extra: str) -> str:
    for call in (lambda: tune.open_study(job, 0), lambda: tune.write_best(job)):
        with pytest.raises(DataError) as raised:
            call()
        text = str(raised.value)
        assert text.startswith(f"{shown}: ") and "\n" not in text, text
        assert all(e in text for e in extra), text
    return text


def test_a_garbage_line_in_the_journal(tmp_path):
    job = _filled(_job(tmp_path))
    with open(tmp_path / "study.journal", "a") as fh:
        fh.write("garbage {\n")
    assert "JSONDecodeError" in _refused(job, str(tmp_path / "study.journal"), SAID)


@pytest.mark.parametrize(
    "raw, cause",
    [(bytes(range(256)) * 20, "UnicodeDecodeError"),
     (b'{"op_code": 99, "worker_id": "x"}\n', "AssertionError")],
)  # fmt: skip
def test_a_binary_or_unknown_journal(tmp_path, raw, cause):
    (tmp_path / "study.journal").write_bytes(raw)
    assert cause in _refused(_job(tmp_path), str(tmp_path / "study.journal"), SAID)


def test_sqlite_bytes_overwritten(tmp_path):
    db = tmp_path / "s.db"
    job = _filled(_job(tmp_path / "out", f"sqlite:///{db}"))
    raw = bytearray(db.read_bytes())
    raw[4096 : 4096 + 512] = b"\xff" * 512
    db.write_bytes(bytes(raw))
    _refused(job, f"sqlite:///{db}", SAID)


@pytest.mark.parametrize("value", ["'NaN'", "'x'"])
def test_a_trial_value_that_is_not_a_number(tmp_path, value):
    db = tmp_path / "s.db"
    job = _filled(_job(tmp_path / "out", f"sqlite:///{db}"))
    with sqlite3.connect(db) as con:
        con.execute(f"update trial_values set value={value} where trial_value_id=1")
    text = _refused(job, f"sqlite:///{db}", "trial 0 holds the value", "not a finite A_D", SAID)
    assert "Traceback" not in text


def test_a_good_study_still_opens(tmp_path):
    job = _filled(_job(tmp_path))
    study, shown = tune.open_study(job, 0)
    assert shown == str(tmp_path / "study.journal") and len(study.trials) == 2


def test_the_command_says_it_in_one_line(digits_npz, tmp_path, capsys):
    features = feature_folder(digits_npz, tmp_path / "features", per_class=3)
    out = tmp_path / "t"
    out.mkdir()
    (out / "study.journal").write_text(json.dumps({"op_code": 0}) + "\nnot json\n")
    code = main(["tune", "--strategy", "exfecam", "--data", str(features), "--param",
                 "threshold=0.3:0.99", "--trials", "1", "--seeds", "1", "--quiet",
                 "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 1 and err.startswith(f"clfusion: error: {out / 'study.journal'}: {SAID}")
    assert len(err.splitlines()) == 1
