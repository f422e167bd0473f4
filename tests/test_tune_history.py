"""What ``clfusion tune`` writes beside ``best_params.json``: the trials table and Optuna's
history and parameter-importance figures (:mod:`clfusion.tune.history`); a study whose
importances cannot be computed gets a note, not a crash."""

from __future__ import annotations

import csv
import json

import optuna
import pytest

from clfusion.cli.main import main
from clfusion.tune import history


def _tune(capsys, data, out, trials: int, *space: str) -> tuple[int, str, str]:
    argv = ["tune", "--strategy", "exfecam", "--data", str(data), "--trials", str(trials)]
    for item in space:
        argv += ["--param", item]
    code = main([*argv, "--seeds", "1", "--experiences", "2", "--quiet", "--out", str(out)])
    stdout, err = capsys.readouterr()
    return code, stdout, err


def _study(out, name="tune-exfecam-folder"):
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(out / "study.journal"))
    )
    return optuna.load_study(study_name=name, storage=storage)


def _png(path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tune_writes_the_trials_table_and_figures(digits_npz, tmp_path, capsys):
    out = tmp_path / "tune"
    code, stdout, err = _tune(capsys, digits_npz, out, 3, "beta=0.1:2.0", "layers=1")
    assert code == 0, err
    study = _study(out)
    with open(out / history.TRIALS_FILE, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["number"]) for r in rows] == [t.number for t in study.trials] == [0, 1, 2]
    for row, trial in zip(rows, study.trials, strict=True):
        assert row["state"] == "COMPLETE"
        assert float(row["value"]) == trial.value
        assert float(row["param_beta"]) == trial.params["beta"]
        assert json.loads(row["A_D_per_seed"]) == trial.user_attrs["A_D_per_seed"]
    assert "param_layers" not in rows[0]  # a fixed parameter is not a trial's parameter
    assert _png(out / history.HISTORY_FIGURE) and _png(out / history.IMPORTANCE_FIGURE)
    for name in (history.TRIALS_FILE, history.HISTORY_FIGURE, history.IMPORTANCE_FIGURE):
        assert f"wrote {out / name}" in stdout
    # the best trial's validation A_D over its one seed: a std of 0, printed by the formatter
    assert "validation A_D " in stdout and " ± 0.00" in stdout and "note" not in err


def test_one_trial_gets_a_note_instead_of_importances(digits_npz, tmp_path, capsys):
    out = tmp_path / "tune"
    code, stdout, err = _tune(capsys, digits_npz, out, 1, "beta=0.1:2.0")
    assert code == 0, err
    assert _png(out / history.HISTORY_FIGURE)
    assert not (out / history.IMPORTANCE_FIGURE).exists()
    assert (
        "clfusion: note: no importance.png: parameter importances not computed, it needs at "
        "least 2 completed trials, the study has 1"
    ) in err
    with open(out / history.TRIALS_FILE, newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 1


@pytest.mark.parametrize(
    "values, params, expect",
    [
        ([50.0, 60.0], [{"x": 1}, {"x": 1}], "no searched parameter took more than one value"),
        ([50.0, 50.0], [{"x": 1}, {"x": 2}], "every completed trial has the same value"),
        ([50.0, 60.0], [{}, {}], "no searched parameter took more than one value"),
        ([50.0, 60.0], [{"x": 1}, {"x": 2}], ""),
    ],
)
def test_importance_problem_names_why(values, params, expect):
    study = optuna.create_study(direction="maximize")
    dist = optuna.distributions.IntDistribution(0, 5)
    for value, p in zip(values, params, strict=True):
        study.add_trial(
            optuna.trial.create_trial(params=p, distributions={k: dist for k in p}, value=value)
        )
    assert history.importance_problem(study) == expect


def test_a_failed_and_a_running_trial_are_rows_without_a_value(tmp_path):
    study = optuna.create_study(direction="maximize")
    dist = optuna.distributions.FloatDistribution(0.0, 1.0)
    study.add_trial(
        optuna.trial.create_trial(params={"x": 0.5}, distributions={"x": dist}, value=7.0)
    )
    study.add_trial(
        optuna.trial.create_trial(
            params={"x": 0.2}, distributions={"x": dist}, state=optuna.trial.TrialState.FAIL
        )
    )
    written, notes = history.write_history(study, tmp_path)
    with open(tmp_path / history.TRIALS_FILE, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["state"], r["value"], r["param_x"]) for r in rows] == [
        ("COMPLETE", "7.0", "0.5"),
        ("FAIL", "", "0.2"),
    ]
    assert tmp_path / history.HISTORY_FIGURE in written
    assert notes == [
        "no importance.png: parameter importances not computed, it needs at least 2 completed "
        "trials, the study has 1"
    ]
