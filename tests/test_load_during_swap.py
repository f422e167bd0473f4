"""A reader never sees a bundle half swapped (issue 35 item 7): a ``Model.load`` while a
``learn`` put its new bundle in place had reported the live bundle damaged ("content does not
match its SHA-256") about once in 1,360 loads, because it read the manifest of one folder and a
file of the other. Readers take no lock; a load whose folder changed while it read (another
inode at the path) is read again (:func:`clfusion.core.bundle.read_consistently`)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clfusion.core.bundle import read_consistently
from clfusion.core.errors import DataError
from clfusion.model.model import Model

#: 1,500 loads: before the fix about one load in 1,360 failed, so 1,500 catch that about two
#: times in three; the retry itself is tested exactly below. Each load retries while the
#: writer swaps without pause: 3,000 loads took 143 s in a ci-dry-run (CLFUSION_SWAP_LOADS)
LOADS = int(os.environ.get("CLFUSION_SWAP_LOADS", "1500"))
ROOT = Path(__file__).resolve().parents[1]

#: a writer that puts model A and model B in place of the target in turn until told to stop
WRITER = """
import sys
from pathlib import Path
from clfusion.model.model import Model
a, b, target, stop = (Path(p) for p in sys.argv[1:5])
models, saves = [Model.load(a), Model.load(b)], 0
print("ready", flush=True)
while not stop.exists():
    models[saves % 2].save(target)
    saves += 1
print(saves, flush=True)
"""


def _fit(classes: int) -> Model:
    rng = np.random.default_rng(classes)
    y = np.repeat(np.arange(classes), 20)
    X = rng.normal(size=(len(y), 5)) + y[:, None]
    return Model.fit(
        "exfecam", X=X, y=y.astype(str), domain="a", modalities={"a": "features"},
        params={"mode": "exact"}, splits="train",
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(600)  # about 13 s alone on 2 cores; far slower beside other jobs
def test_loads_during_swaps_see_the_old_or_the_new_bundle(tmp_path):
    a, b = _fit(3).save(tmp_path / "a"), _fit(4).save(tmp_path / "b")
    target, stop = Model.load(a).save(tmp_path / "live"), tmp_path / "stop"
    seen = {3: 0, 4: 0}
    writer = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(a), str(b), str(target), str(stop)],
        stdout=subprocess.PIPE, text=True, cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    try:
        assert writer.stdout.readline().strip() == "ready"
        started = time.perf_counter()
        for _ in range(LOADS):
            model = Model.load(target)  # any error fails the test
            assert len(model.classes) in seen and len(model.learned_classes) == len(model.classes)
            seen[len(model.classes)] += 1
        seconds = time.perf_counter() - started
    finally:
        stop.touch()
        out, _ = writer.communicate(timeout=60)
    saves = int(out.split()[-1])
    print(f"{LOADS} loads in {seconds:.1f} s during {saves} swaps: {seen}")
    assert saves > LOADS // 20 and min(seen.values()) > 0  # the swaps did interleave


def test_a_read_is_repeated_when_the_folder_changed_under_it(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    calls = []

    def read():
        calls.append(1)
        if len(calls) == 1:  # the folder is replaced while the first read runs
            os.rename(folder, tmp_path / "old")
            folder.mkdir()
            raise DataError("content does not match its SHA-256")
        return "read"

    assert read_consistently(folder, read) == "read" and len(calls) == 2


def test_a_damaged_folder_that_does_not_change_is_refused_at_once(tmp_path):
    calls = []

    def read():
        calls.append(1)
        raise DataError("damaged")

    (tmp_path / "m").mkdir()
    with pytest.raises(DataError, match="damaged"):
        read_consistently(tmp_path / "m", read)
    assert len(calls) == 1


def test_a_folder_that_keeps_changing_is_one_line(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()

    def read():
        os.rename(folder, tmp_path / f"old{time.perf_counter_ns()}")
        folder.mkdir()
        return "mixed"

    with pytest.raises(DataError, match="changed while it was read") as raised:
        read_consistently(folder, read)
    assert "\n" not in str(raised.value)
