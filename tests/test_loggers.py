"""The loggers receive the extractors' pre-training (loss and accuracy per epoch, training
time) and the Weights & Biases logger writes what the run measured, offline
(``WANDB_MODE=offline``, its files in ``tmp_path``). One run on real MNIST images with a cold
extractor cache, so pre-training happens; a second on the warm cache trains nothing."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from needs import installed
from realdata import mnist_folder

from clfusion.cli.main import main
from clfusion.core import registry

LOGGERS = "tensorboard,mlflow,wandb"
#: the runs of ``logged`` log to all three
needs_all = installed(*LOGGERS.split(","))


def _bench(data: Path, out: Path) -> None:
    argv = ["bench", "--strategy", "fecam", "--data", str(data), "--seeds", "1"]
    argv += ["--experiences", "2", "--pretrain", "shared", "--quiet", "--logger", LOGGERS]
    assert main([*argv, "--out", str(out)]) == 0


@pytest.fixture(scope="module")
def logged(tmp_path_factory) -> dict[str, Path]:
    """The cold-cache run ``cold`` and the warm-cache run ``warm``, every logger on."""
    root = tmp_path_factory.mktemp("loggers")
    data = mnist_folder(root / "data", 10, range(4))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CLFUSION_CACHE", str(root / "cache"))
        mp.setenv("WANDB_MODE", "offline")
        mp.setenv("WANDB_DIR", str(root / "wandb-dir"))
        mp.setenv("WANDB_SILENT", "true")
        for name in ("WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
            mp.setenv(name, str(root / "wandb-home"))  # nothing written outside tmp_path
        _bench(data, root / "cold")
        mp.setenv("WANDB_DIR", str(root / "wandb-warm"))
        _bench(data, root / "warm")
    return {"cold": root / "cold", "warm": root / "warm", "root": root}


def _epochs() -> int:
    return int(registry.lookup("modalities", "vision").training().epochs)


def _tensorboard(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def _mlflow_runs(out: Path) -> dict[str, object]:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=(out / "mlruns").resolve().as_uri())
    experiment = client.get_experiment_by_name("folder")
    return client, {r.info.run_name: r for r in client.search_runs([experiment.experiment_id])}


@needs_all
@pytest.mark.slow  # pre-trains a small CNN once and starts five offline W&B runs
def test_tensorboard_and_mlflow_receive_the_pretraining_loss_per_epoch(logged):
    board = _tensorboard(logged["cold"] / "tensorboard" / "pretrain")
    loss = board["pretrain/camera/loss"]
    assert [step for step, _ in loss] == list(range(_epochs()))
    assert all(math.isfinite(v) and v > 0 for _, v in loss)
    assert loss[-1][1] < loss[0][1]  # training lowered the loss
    assert len(board["pretrain/camera/accuracy"]) == _epochs()
    (seconds,) = board["pretrain/camera/seconds"]
    assert seconds[1] > 0
    client, runs = _mlflow_runs(logged["cold"])
    assert set(runs) == {"pretrain", "fecam-seed0"}
    history = client.get_metric_history(runs["pretrain"].info.run_id, "pretrain_loss_camera")
    got = sorted((m.step, m.value) for m in history)
    assert [step for step, _ in got] == [step for step, _ in loss]
    # every logger got the same epochs
    assert [v for _, v in got] == pytest.approx([v for _, v in loss], rel=1e-6)
    assert runs["pretrain"].data.metrics["pretrain_seconds_camera"] == pytest.approx(seconds[1])
    # a warm cache trains nothing: no pre-training to log
    assert not (logged["warm"] / "tensorboard" / "pretrain").exists()
    assert set(_mlflow_runs(logged["warm"])[1]) == {"fecam-seed0"}


def _offline_runs(folder: Path) -> dict[str, Path]:
    """The offline W&B run folders below ``folder``, by run name (``wandb-metadata.json``
    does not name the run; the run's config file and its ``.wandb`` log are read instead)."""
    found = {}
    for run_dir in sorted(folder.rglob("offline-run-*")):
        history, summary = _read_wandb(run_dir)
        found[summary["_name"]] = run_dir
    return found


#: a ``.wandb`` file: the header ``:W&B``, a 2-byte magic and a version byte, then records in
#: LevelDB's log format (32 KiB blocks; per chunk a CRC, a little-endian length and a type)
WANDB_BLOCK = 32768
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def _wandb_records(path: Path) -> list[bytes]:
    """The serialised records of an offline run's ``.wandb`` transaction log. wandb 0.31 reads
    it in its Go core only (the Python ``datastore`` reader is gone), so the test unframes the
    LevelDB-style chunks itself and parses them with wandb's own protobuf classes."""
    data = path.read_bytes()
    assert data[:4] == b":W&B", "not a W&B transaction log"
    records, pending, pos = [], b"", 7
    while pos + 7 <= len(data):
        left = WANDB_BLOCK - pos % WANDB_BLOCK
        if left < 7:  # a block's tail too short for a chunk header is padding
            pos += left
            continue
        length = int.from_bytes(data[pos + 4 : pos + 6], "little")
        kind = data[pos + 6]
        pending += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (FULL, LAST):
            records.append(pending)
            pending = b""
        elif kind not in (FIRST, MIDDLE):
            break  # zero padding at the end of the file
    return records


def _read_wandb(run_dir: Path) -> tuple[list[dict], dict]:
    """The history rows and the final summary of an offline run, from its ``.wandb`` log; the
    summary also gets the run's name (``_name``)."""
    from wandb.proto import wandb_internal_pb2

    (path,) = run_dir.glob("*.wandb")
    history: list[dict] = []
    summary: dict = {}
    for data in _wandb_records(path):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(data)
        kind = record.WhichOneof("record_type")
        if kind == "history":
            items = record.history.item
            history.append({_key(i): json.loads(i.value_json) for i in items})
        elif kind == "summary":
            summary.update({_key(i): json.loads(i.value_json) for i in record.summary.update})
        elif kind == "run":
            summary["_name"] = record.run.display_name
    return history, summary


def _key(item) -> str:
    """A history or summary item's key (W&B splits ``a/b`` keys into ``nested_key``)."""
    return item.key or "/".join(item.nested_key)


@needs_all
@pytest.mark.slow
def test_wandb_offline_runs_hold_the_runs_numbers(logged):
    result = json.loads((logged["cold"] / "results.json").read_text())
    runs = _offline_runs(logged["root"] / "wandb-dir")
    assert set(runs) == {"fecam-pretrain", "fecam-seed0"}
    history, summary = _read_wandb(runs["fecam-seed0"])
    a_t = [row["a_t/camera"] for row in history if "a_t/camera" in row]
    assert a_t == pytest.approx(result["a_t"]["camera"][0], abs=1e-6)
    assert summary["A_D"] == pytest.approx(result["per_seed"][0]["A_D"])
    history, summary = _read_wandb(runs["fecam-pretrain"])
    loss = [row["pretrain/camera/loss"] for row in history if "pretrain/camera/loss" in row]
    board = _tensorboard(logged["cold"] / "tensorboard" / "pretrain")
    assert loss == pytest.approx([v for _, v in board["pretrain/camera/loss"]], rel=1e-6)
    assert summary["pretrain/camera/seconds"] > 0
    # nothing was written outside WANDB_DIR, and the warm run made no pre-training run
    assert not (logged["cold"] / "wandb").exists()
    assert set(_offline_runs(logged["root"] / "wandb-warm")) == {"fecam-seed0"}


@installed("wandb")
@pytest.mark.slow  # starts W&B's service process
def test_wandb_refusing_to_start_is_one_line(digits_npz, tmp_path, capsys, monkeypatch):
    """Online without an API key, W&B refuses the run: one line naming both ways out."""
    import wandb

    wandb.teardown()  # the settings of an earlier (offline) test's W&B service are process-wide
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.setenv("WANDB_MODE", "online")
    monkeypatch.setenv("NETRC", str(tmp_path / "no-netrc"))
    for name in ("WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR", "WANDB_DIR"):
        monkeypatch.setenv(name, str(tmp_path / "wandb"))
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "1"]
    code = main([*argv, "--quiet", "--logger", "wandb", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    (line,) = [line for line in err.splitlines() if "error" in line]
    assert code == 2 and line.startswith("clfusion: error: logger 'wandb' could not start a run")
    assert "wandb login" in line and "WANDB_MODE=offline" in line
    assert not (tmp_path / "o" / "results.json").exists()


@installed("mlflow")
def test_mlflow_honours_the_tracking_uri(digits_npz, tmp_path, monkeypatch):
    """``MLFLOW_TRACKING_URI`` set by the user (MLflow's convention: a team's store) receives
    the runs; the run folder then holds no ``mlruns`` of its own."""
    from mlflow.tracking import MlflowClient

    store = (tmp_path / "team-store").resolve().as_uri()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "1"]
    assert main([*argv, "--quiet", "--logger", "mlflow", "--out", str(tmp_path / "o")]) == 0
    assert not (tmp_path / "o" / "mlruns").exists()
    client = MlflowClient(tracking_uri=store)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    assert [r.info.run_name for r in runs] == ["fecam-seed0"] and "A_D" in runs[0].data.metrics
