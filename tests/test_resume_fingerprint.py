"""A checkpoint records the data it learned from: ``--resume`` on a changed manifest or file
is refused in one line naming the row (issue 24), for ``bench`` and ``fit``, after a real
SIGKILL; the data put back, the same checkpoint resumes."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from featurefolder import clfusion, env, feature_folder, killed_at_first_checkpoint

from clfusion.core.errors import UsageError
from clfusion.core.source import DomainData, Source
from clfusion.experiment.resume import Checkpoint


@pytest.fixture(scope="module")
def features(digits_npz, tmp_path_factory) -> Path:
    return feature_folder(digits_npz, tmp_path_factory.mktemp("features"))


def _rows(folder: Path) -> list[dict]:
    with open(folder / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _write_rows(folder: Path, rows: list[dict]) -> None:
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _relabel(folder: Path, index: int) -> tuple[str, str, str]:
    """Give manifest row ``index`` (0 = the first data row) another class; returns its file,
    old and new label."""
    rows = _rows(folder)
    old = rows[index]["label"]
    new = "9" if old != "9" else "8"
    rows[index]["label"] = new
    _write_rows(folder, rows)
    return rows[index]["path"], old, new


def _source(labels: list[int], items: list, classes=("a", "b")) -> Source:
    n = len(labels)
    dom = DomainData("d", "features", items, np.array(labels), [""] * n, ["train"] * n,
                     [f"manifest.csv row {i + 2}" for i in range(n)])  # fmt: skip
    return Source("s", list(classes), [dom])


def test_a_checkpoint_of_other_data_is_refused_naming_the_row(tmp_path):
    arrays = [np.full(3, i, dtype=np.float32) for i in range(4)]
    saved = Checkpoint(tmp_path / "c", {"seeds": 1}, _source([0, 0, 1, 1], arrays))
    saved.save({"done": 1}, {"w": np.zeros(2)})
    assert Checkpoint(tmp_path / "c", {"seeds": 1}, _source([0, 0, 1, 1], arrays)).load()
    with pytest.raises(UsageError) as label:
        Checkpoint(tmp_path / "c", {"seeds": 1}, _source([0, 1, 1, 1], arrays)).load()
    assert "label of manifest.csv row 3" in str(label.value)
    assert "was 'a', now 'b'" in str(label.value)
    changed = [*arrays[:2], arrays[2] + 1, arrays[3]]
    with pytest.raises(UsageError) as content:
        Checkpoint(tmp_path / "c", {"seeds": 1}, _source([0, 0, 1, 1], changed)).load()
    assert "manifest.csv row 4: the file changed" in str(content.value)
    with pytest.raises(UsageError) as fewer:
        Checkpoint(tmp_path / "c", {"seeds": 1}, _source([0, 0, 1], arrays[:3])).load()
    assert "has 3 samples, it had 4" in str(fewer.value)
    renamed = _source([0, 0, 1, 1], arrays, classes=("a", "c"))
    with pytest.raises(UsageError) as classes:
        Checkpoint(tmp_path / "c", {"seeds": 1}, renamed).load()
    assert "label of manifest.csv row 4 changed (was 'b', now 'c')" in str(classes.value)


def test_a_checkpoint_of_another_layout_is_refused(tmp_path):
    arrays = [np.zeros(2, dtype=np.float32)] * 2
    Checkpoint(tmp_path / "c", {"k": 1}).save({"done": 1}, None)  # no fingerprint: an old one
    with pytest.raises(UsageError, match="schema None"):
        Checkpoint(tmp_path / "c", {"k": 1}, _source([0, 1], arrays)).load()


def _one_line(done) -> str:
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


@pytest.mark.slow
def test_a_killed_bench_refuses_to_resume_on_an_edited_manifest(features, tmp_path):
    data = shutil.copytree(features, tmp_path / "data")
    environ = env(tmp_path)
    out = tmp_path / "run"
    argv = ["bench", "--strategy", "exfecam", "--data", str(data), "--seeds", "1",
            "--experiences", "2", "--quiet", "--threads", "1", "--out", str(out)]  # fmt: skip
    killed_at_first_checkpoint(argv, out.with_name(".run.partial") / ".checkpoint", environ)
    manifest = (data / "manifest.csv").read_bytes()
    path, old, new = _relabel(data, 2)
    done = clfusion([*argv, "--resume"], environ)
    line = _one_line(done)
    assert done.returncode == 2 and line.startswith("clfusion: error: cannot resume")
    assert f"label of manifest.csv row 4 ({path}) changed (was {old!r}, now {new!r})" in line
    (data / "manifest.csv").write_bytes(manifest)  # put back: the same checkpoint resumes
    np.save(data / path, np.load(data / path) + 1)  # but a file's content changed
    done = clfusion([*argv, "--resume"], environ)
    assert done.returncode == 2 and f"({path}): the file changed" in _one_line(done)
    shutil.rmtree(data)
    shutil.copytree(features, data)  # the data as it was, file times and all
    done = clfusion([*argv, "--resume"], environ)
    assert done.returncode == 0, done.stderr
    whole = tmp_path / "whole"
    argv[argv.index("--out") + 1] = str(whole)
    assert clfusion(argv, environ).returncode == 0
    a, b = (json.loads((f / "results.json").read_text()) for f in (out, whole))
    assert a["A_D"] == b["A_D"] and a["a_t"] == b["a_t"]


@pytest.mark.slow
def test_a_killed_fit_refuses_to_resume_on_an_edited_manifest(features, tmp_path):
    data = shutil.copytree(features, tmp_path / "data")
    environ = env(tmp_path)
    out = tmp_path / "model"
    argv = ["fit", "--strategy", "exfecam", "--data", str(data), "--quiet", "--out", str(out)]
    killed_at_first_checkpoint(argv, tmp_path / ".model.checkpoint", environ)
    assert not out.exists()
    path, old, new = _relabel(data, 40)
    done = clfusion([*argv, "--resume"], environ)
    line = _one_line(done)
    assert done.returncode == 2 and "cannot resume" in line and ".model.checkpoint" in line
    assert f"label of manifest.csv row 42 ({path}) changed (was {old!r}, now {new!r})" in line
    assert not out.exists()
    shutil.rmtree(data)
    shutil.copytree(features, data)
    done = clfusion([*argv, "--resume"], environ)
    assert done.returncode == 0, done.stderr
    assert "learned pixels" in done.stdout and (out / "manifest.json").is_file()


def test_fit_source_checks_an_unbound_checkpoint_against_its_own_source(tmp_path):
    """``Model.fit_source(checkpoint=Checkpoint(path, settings))``, no source given to the
    checkpoint: the fit binds it to the source it learns from, so a checkpoint of other data is
    refused (before anything is learned) and the ones it writes record the fingerprint."""
    from clfusion.model.model import Model

    rng = np.random.default_rng(0)
    arrays = [rng.normal(size=3).astype(np.float32) + i % 2 for i in range(8)]
    labels = [i % 2 for i in range(8)]
    path = tmp_path / "c"
    Model.fit_source("fecam", _source(labels, arrays), checkpoint=Checkpoint(path, {"k": 1}))
    state = json.loads((path / "state.json").read_text())
    assert state.get("data")  # the fingerprint of the data it learned from
    other = [*labels[:3], 1 - labels[3], *labels[4:]]
    with pytest.raises(UsageError, match="the data changed since the checkpoint"):
        Model.fit_source("fecam", _source(other, arrays), checkpoint=Checkpoint(path, {"k": 1}))
    again = Model.fit_source(
        "fecam", _source(labels, arrays), checkpoint=Checkpoint(path, {"k": 1})
    )
    assert again.learned["domains"]["d"]["rows"] == 8  # the same data resumes
