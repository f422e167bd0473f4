"""The fuzz suite at the command line (issue 24): random manifests (a ``--data`` folder),
mutated bundles and random ``--config`` files go through real ``clfusion`` processes, and each
must end with exit 0, or with exit 1 or 2 after exactly one ``clfusion: error:`` line (the last
on stderr; a bench's notes may come before it), never a traceback, a signal or a hang.

A real process per example costs about a second, so the default selection runs a few of each
(:data:`EXAMPLES`) and ``CLFUSION_FUZZ_LONG=1`` (set by the ``fuzz``-marked
:func:`test_the_long_cli_fuzz_run` for a child pytest) :data:`LONG_SCALE` times as many.
Derandomised like ``tests/test_fuzz.py``; ``CLFUSION_FUZZ_RANDOM=1`` draws new examples.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from featurefolder import feature_folder
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from test_fuzz import (
    CELL,
    JSON_VALUES,
    LONG_RUN_SECONDS,
    MUTATIONS,
    corrupted_copy,
    digest,
    long_run,
)

LONG_SCALE = 6
SCALE = LONG_SCALE if os.environ.get("CLFUSION_FUZZ_LONG") else 1
ROOT = Path(__file__).resolve().parents[1]
#: processes that a clfusion command may take (a hang fails the example)
TIMEOUT = 180


def cli_fuzz(examples: int):
    return settings(
        max_examples=examples * SCALE,
        deadline=None,  # a real process under a loaded machine: the timeout catches hangs
        database=None,
        derandomize=not os.environ.get("CLFUSION_FUZZ_RANDOM"),
        # no shrinking: each step is a process; the failing example is reported as drawn
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                               HealthCheck.function_scoped_fixture],
    )  # fmt: skip


def run_cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``clfusion ARGV`` in a process of its own, checked: exit 0, or one error line last."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1",
           "CLFUSION_CACHE": str(cwd / "cache")}  # fmt: skip
    done = subprocess.run(
        [sys.executable, "-m", "clfusion.cli", *argv], cwd=cwd, env=env, capture_output=True,
        text=True, timeout=TIMEOUT,
    )  # fmt: skip
    said = f"clfusion {' '.join(argv)}\nexit {done.returncode}\n{done.stderr[-4000:]}"
    assert "Traceback" not in done.stderr, said
    assert done.returncode in (0, 1, 2), said
    lines = done.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("clfusion: error:")]
    if done.returncode == 0:
        assert not errors, said
    else:
        assert errors == lines[-1:], said
    return done


@pytest.fixture(scope="module")
def place(digits_npz):
    """A scratch folder: the features data, a good exfecam bundle, a manifest folder."""
    from clfusion.model.model import Model

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = feature_folder(digits_npz, root / "data", per_class=3)
        Model.fit("exfecam", data=data).save(root / "good")
        files = root / "files"
        files.mkdir()
        for i, name in enumerate(sorted((data / "pixels").iterdir())[:4]):
            shutil.copy(name, files / f"p{i}.npy")
        for i, name in enumerate(sorted((data / "voice").iterdir())[:4]):
            shutil.copy(name, files / f"v{i}.npy")
        (files / "junk.npy").write_bytes(b"\x93NUMPY junk")
        np.save(files / "nan.npy", np.full(5, np.nan, dtype=np.float32))
        yield root


def _fresh(root: Path, name: str) -> Path:
    folder = root / name
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    return folder


# -- random manifests --------------------------------------------------------------------------

NPY = ["p0.npy", "p1.npy", "p2.npy", "p3.npy", "v0.npy", "v1.npy", "v2.npy", "v3.npy",
       "junk.npy", "nan.npy", "missing.npy", "../data/manifest.csv"]  # fmt: skip
HEADER = ["path", "label", "modality", "group", "split", "domain"]


def _rows(edits: list[tuple[int, int, str]]) -> list[list[str]]:
    """A manifest that runs (two classes of two files in two domains), then some cells
    replaced (row, column, value)."""
    rows = [[f"{k}{i}.npy", str(i // 2), "features", "", "train" if i % 2 else "test",
             "pixels" if k == "p" else "voice"] for k in "pv" for i in range(4)]  # fmt: skip
    for r, c, value in edits:
        rows[r % len(rows)][c % 6] = value
    return rows


MANIFEST_CELL = st.one_of(CELL, st.sampled_from(NPY), st.sampled_from(["features", "0", "1"]))
MANIFESTS = st.one_of(
    st.builds(_rows, st.lists(st.tuples(st.integers(0, 7), st.integers(0, 5), MANIFEST_CELL),
                              max_size=3)),
    st.lists(st.lists(MANIFEST_CELL, max_size=7), max_size=6),
)  # fmt: skip


def _manifest_commands(folder: Path, root: Path, out: Path) -> dict[str, list[str]]:
    return {
        "bench": ["bench", "--strategy", "fecam", "--data", str(folder), "--seeds", "1",
                  "--experiences", "1", "--quiet", "--out", str(out / "run")],
        "fit": ["fit", "--strategy", "exfecam", "--data", str(folder), "--quiet", "--out",
                str(out / "model")],
        "predict": ["predict", "--model", str(root / "good"), "--data", str(folder)],
        "learn": ["learn", "--model", str(root / "good"), "--data", str(folder), "--quiet",
                  "--out", str(out / "learned")],
    }  # fmt: skip


@cli_fuzz(1)
@given(
    rows=MANIFESTS,
    header=st.one_of(st.just(HEADER), st.lists(st.sampled_from(HEADER + ["x", ""]), max_size=6)),
    raw=st.one_of(st.none(), st.none(), st.none(), st.binary(max_size=200)),
    command=st.sampled_from(["bench", "fit", "predict", "learn"]),
)
def test_cli_on_random_manifests(place, rows, header, raw, command):
    folder = _fresh(place, "manifest")
    for name in (place / "files").iterdir():
        shutil.copy(name, folder / name.name)
    buf = io.StringIO()
    csv.writer(buf).writerows([header, *rows])
    (folder / "manifest.csv").write_bytes(buf.getvalue().encode() if raw is None else raw)
    before = digest(place / "good")
    out = _fresh(place, "out")
    run_cli(_manifest_commands(folder, place, out)[command], out)
    assert digest(place / "good") == before  # the model it read is never touched


# -- mutated bundles ---------------------------------------------------------------------------


@cli_fuzz(1)
@given(
    target=st.integers(0, 50),
    ops=st.one_of(st.none(), MUTATIONS),
    swap=st.one_of(st.none(), st.tuples(st.integers(0, 500), JSON_VALUES)),
    reseal=st.booleans(),
    command=st.sampled_from(["predict", "learn", "merge"]),
)
def test_cli_on_mutated_bundles(place, target, ops, swap, reseal, command):
    work = corrupted_copy(place / "good", place / "work", target, ops, swap, reseal)
    out = _fresh(place, "out")
    data = str(place / "data")
    argv = {
        "predict": ["predict", "--model", str(work), "--data", data, "--out", str(out / "p.csv")],
        "learn": ["learn", "--model", str(work), "--data", data, "--quiet", "--out",
                  str(out / "m")],
        "merge": ["merge", str(place / "good"), str(work), "--out", str(out / "m")],
    }[command]  # fmt: skip
    before = digest(place / "good")
    run_cli(argv, out)
    assert digest(place / "good") == before


# -- random config files -----------------------------------------------------------------------

OPTIONS = ["strategy", "seeds", "experiences", "batch-size", "param", "params", "noise", "ssl",
           "labeled", "pretrain", "threads", "jobs", "logger", "benchmark", "device", "force",
           "save-model", "ablate-layers", "unlabeled", "sigma", "nope", "resume"]  # fmt: skip
VALUES = st.one_of(
    st.sampled_from(["fecam", "exfecam", "fecam,exfecam", "nope", "", "random", "unseen",
                     "disjoint", "shared", "cpu", "cuda", "1", "0.5", "pixels=0.1", "1,2",
                     "layers=2", "threshold=0.5", "folder", "av-digits"]),
    st.integers(-3, 3), st.booleans(), st.none(), st.floats(), st.text(max_size=6),
    JSON_VALUES,
)  # fmt: skip
CONFIGS = st.dictionaries(st.sampled_from(OPTIONS), VALUES, max_size=5).map(
    lambda d: {"strategy": "fecam", "seeds": 1, "experiences": 1, **d}
)


def _yaml(config: dict) -> str:
    """The config as YAML (by hand, as a user might: flow style for lists and mappings)."""
    return "".join(f"{k}: {json.dumps(v)}\n" for k, v in config.items())


@cli_fuzz(1)
@given(
    config=st.one_of(CONFIGS, JSON_VALUES),
    form=st.sampled_from(["json", "yaml", "yml"]),
    raw=st.one_of(st.none(), st.none(), st.none(), st.binary(max_size=200)),
)
def test_cli_on_random_config_files(place, config, form, raw):
    out = _fresh(place, "out")
    path = out / f"config.{form}"
    if raw is not None:
        path.write_bytes(raw)
    elif form == "json" or not isinstance(config, dict):
        path.write_text(json.dumps(config))
    else:
        path.write_text(_yaml(config))
    argv = ["bench", "--config", str(path), "--data", str(place / "data"), "--quiet",
            "--out", str(out / "run")]  # fmt: skip
    run_cli(argv, out)


@pytest.mark.fuzz
@pytest.mark.slow
@pytest.mark.timeout(LONG_RUN_SECONDS + 60)
def test_the_long_cli_fuzz_run():
    """Every property above with :data:`LONG_SCALE` times its examples, in a child pytest."""
    print(f"long CLI fuzz run: {long_run(__file__, {}):.0f} s")
