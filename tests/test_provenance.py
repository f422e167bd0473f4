"""A bench run's provenance, its config.json repeating it, ``--config`` files, the loggers
(per-experience CSV always, TensorBoard and MLflow on request) and report's CSV, on the real
``digits_npz`` features."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from needs import has, installed

from clfusion.cli.main import main

FAST = ["--seeds", "2", "--experiences", "2", "--quiet"]


def _bench(capsys, *argv: str) -> tuple[int, str]:
    code = main(["bench", *argv])
    return code, capsys.readouterr().err


#: the optional loggers the run uses: those installed (the tests that read one skip without it)
LOGGERS = [name for name in ("tensorboard", "mlflow") if has(name)]


@pytest.fixture(scope="module")
def run(digits_npz, tmp_path_factory) -> Path:
    """One fecam run with every installed logger."""
    out = tmp_path_factory.mktemp("prov") / "run"
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), *FAST, "--out", str(out)]
    argv += ["--logger", ",".join(LOGGERS)] if LOGGERS else []
    assert main([*argv, "--param", "beta=0.5"]) == 0
    return out


def test_results_record_provenance(run, digits_npz):
    import torch

    prov = json.loads((run / "results.json").read_text())["provenance"]
    assert prov["torch"] == torch.__version__ and prov["numpy"] == np.__version__
    assert prov["command"].startswith("clfusion bench --strategy fecam --data ")
    assert ("--logger " + ",".join(LOGGERS) in prov["command"]) == bool(LOGGERS)
    options = prov["options"]
    assert options["experiences"] == 2 and options["batch-size"] == 32
    assert options["threads"] == 1 and options["pretrain"] == "disjoint"
    assert options["param"] == {"beta": 0.5} and options["data"] == str(digits_npz.resolve())
    assert options["logger"] == ([",".join(LOGGERS)] if LOGGERS else [])
    assert prov["extractor_cache"] == {"pixels": None, "voice": None}  # features: no extractor
    assert prov["timestamp"].endswith("+00:00")
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True
    )
    assert prov["git_commit"] == (head.stdout.strip() if head.returncode == 0 else None)
    assert json.loads((run / "config.json").read_text()) == options


def test_config_json_repeats_the_run(run, tmp_path, capsys):
    out = tmp_path / "again"
    code, err = _bench(capsys, "--config", str(run / "config.json"), "--out", str(out))
    assert code == 0, err
    first = json.loads((run / "results.json").read_text())
    again = json.loads((out / "results.json").read_text())
    assert again["a_t"] == first["a_t"] and again["A_D"] == first["A_D"]
    assert again["provenance"]["options"] == first["provenance"]["options"]


def test_flags_win_over_a_yaml_config(digits_npz, tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        f"strategy: fecam\ndata: {digits_npz}\nseeds: 3\nbatch_size: 16\nquiet: true\n"
        "experiences: 2\nparam:\n  beta: 0.25\n"
    )
    out = tmp_path / "r"
    code, err = _bench(capsys, "--config", str(cfg), "--seeds", "1", "--out", str(out))
    assert code == 0, err
    result = json.loads((out / "results.json").read_text())
    assert result["seeds"] == [0] and result["params"]["beta"] == 0.25
    assert result["provenance"]["options"]["batch-size"] == 16


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"strategy": "fecam", "sedes": 2}', "--config {}: unknown option 'sedes' (options: "),
        ('{"pretrain": "both"}', "pretrain must be one of disjoint, shared, got 'both'"),
        ('{"seeds": "many"}', "--config {}: seeds: 'many' is not a valid value"),
        ('{"seeds": 2.5}', "seeds: 2.5 is not a valid value"),
        ('{"quiet": "yes"}', "quiet: 'yes' is not a valid value"),
        ("[1, 2]", "must hold a mapping"),
        ("{", "not valid .json"),
        ("{}", "bench needs --strategy"),
    ],
)
def test_bad_configs_are_one_line(tmp_path, capsys, text, message):
    cfg = tmp_path / "c.json"
    cfg.write_text(text)
    code, err = _bench(capsys, "--config", str(cfg), "--out", str(tmp_path / "o"))
    assert code == 2 and err.count("\n") == 1
    assert message.format(cfg) in err


def test_the_csv_logger_writes_every_experience(run):
    result = json.loads((run / "results.json").read_text())
    with open(run / "experiences.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["seed"], r["experience"]) for r in rows] == [
        (str(s), str(e)) for s in (0, 1) for e in range(4)
    ]
    for seed, per_seed in enumerate(result["per_seed"]):
        a_t = [a for d in result["domains"] for a in per_seed["a_t"][d]]
        mine = [r for r in rows if r["seed"] == str(seed)]
        assert [float(r["a_t"]) for r in mine] == pytest.approx(a_t, abs=1e-4)
        assert [r["domain"] for r in mine] == ["pixels", "pixels", "voice", "voice"]
        assert int(mine[-1]["memory_bytes"]) == per_seed["memory_bytes"]


@installed("tensorboard")
def test_tensorboard_events_hold_the_runs_numbers(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    result = json.loads((run / "results.json").read_text())
    for seed in (0, 1):
        events = EventAccumulator(str(run / "tensorboard" / f"seed{seed}"))
        events.Reload()
        a_t = [e.value for e in events.Scalars("a_t/voice")]
        assert a_t == pytest.approx(result["a_t"]["voice"][seed], abs=1e-3)
        assert events.Scalars("A_D")[0].value == pytest.approx(
            result["per_seed"][seed]["A_D"], abs=1e-3
        )


@installed("mlflow")
def test_mlflow_runs_hold_the_runs_numbers(run):
    from mlflow.tracking import MlflowClient

    result = json.loads((run / "results.json").read_text())
    client = MlflowClient(tracking_uri=(run / "mlruns").resolve().as_uri())
    experiment = client.get_experiment_by_name("folder")
    found = client.search_runs([experiment.experiment_id])
    assert sorted(r.info.run_name for r in found) == ["fecam-seed0", "fecam-seed1"]
    for r in found:
        seed = int(r.data.tags["seed"])
        assert r.data.metrics["A_D"] == pytest.approx(result["per_seed"][seed]["A_D"])
        assert r.data.params["beta"] == "0.5" and r.info.status == "FINISHED"
        history = client.get_metric_history(r.info.run_id, "a_t_pixels")
        assert [m.value for m in history] == pytest.approx(result["a_t"]["pixels"][seed])


def test_a_missing_optional_logger_package_names_the_extra(digits_npz, tmp_path, capsys):
    import importlib.util

    real = importlib.util.find_spec

    def without_mlflow(name, *args):
        return None if name == "mlflow" else real(name, *args)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(importlib.util, "find_spec", without_mlflow)
        code, err = _bench(
            capsys, "--strategy", "fecam", "--data", str(digits_npz), "--logger", "mlflow",
            "--out", str(tmp_path / "o"),
        )  # fmt: skip
    assert code == 2
    assert err == (
        "clfusion: error: logger 'mlflow' needs the mlflow package: "
        "pip install 'clfusion[mlflow]'\n"
    )
    assert not (tmp_path / "o").exists()  # refused before any work


def test_an_unknown_logger_is_one_line(digits_npz, tmp_path, capsys):
    code, err = _bench(
        capsys, "--strategy", "fecam", "--data", str(digits_npz), "--logger", "neptune",
        "--out", str(tmp_path / "o"),
    )  # fmt: skip
    assert code == 2 and "unknown logger 'neptune' (registered: mlflow, tensorboard, wandb)" in err


def test_report_writes_a_csv_of_the_comparison(run, tmp_path, capsys):
    assert main(["report", str(run), "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    result = json.loads((run / "results.json").read_text())
    with open(tmp_path / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1 and rows[0]["strategy"] == "fecam" and rows[0]["seeds"] == "2"
    assert float(rows[0]["A_D_mean"]) == result["A_D"]["mean"]
    assert float(rows[0]["A_T_voice_std"]) == result["A_T"]["voice"]["std"]
    assert int(rows[0]["memory_bytes"]) == result["memory_bytes"]
