"""Resumable runs: a ``bench`` or ``fit`` killed mid-run and started again with ``--resume``
ends with the same results.json / bundle as an uninterrupted run of the same seed.

The in-process tests interrupt a run after its k-th checkpoint (for every built-in strategy);
the subprocess tests kill a real ``clfusion`` process with SIGKILL once the checkpoint of a
randomly drawn experience is on disk.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clfusion.cli.main import main
from clfusion.core.files import partial_folder
from clfusion.experiment import results
from clfusion.experiment.resume import Checkpoint

#: fields that measure time, the only ones allowed to differ after a resume
TIMING = ("seconds", "prepare_seconds")
#: provenance that names the moment and the command line (``--resume`` is on it), nothing else
WHEN = ("timestamp", "command")


def comparable(result: dict) -> str:
    """results.json without its timing fields, as text: key order counts (it is the stream
    order of the domains)."""
    out = {k: v for k, v in result.items() if k not in TIMING}
    out["per_seed"] = [{k: v for k, v in r.items() if k != "seconds"} for r in result["per_seed"]]
    if "provenance" in out:
        out["provenance"] = {k: v for k, v in out["provenance"].items() if k not in WHEN}
    return json.dumps(out)


@pytest.fixture(scope="module")
def unsorted_npz(digits_npz, tmp_path_factory):
    """``digits.npz`` with its first domain renamed ``zpixels``: the stream order (zpixels,
    voice) is then not alphabetical, as a checkpoint that sorted its keys would make it."""
    with np.load(digits_npz) as data:
        arrays = dict(data)
    arrays["domain"] = np.where(arrays["domain"] == "pixels", "zpixels", arrays["domain"])
    path = tmp_path_factory.mktemp("unsorted") / "digits.npz"
    np.savez(path, **arrays)
    return path


def _bench_args(data: Path, out: Path, strategy: str, seeds: int = 2) -> list[str]:
    return [
        "bench", "--strategy", strategy, "--data", str(data), "--seeds", str(seeds),
        "--experiences", "3", "--quiet", "--out", str(out), "--threads", "1",
    ]  # fmt: skip


class Interrupted(BaseException):
    """Stands in for a kill: raised from inside the run, after a checkpoint is written."""


def _interrupt_after(monkeypatch, n: int) -> None:
    """Make the n-th checkpoint write the last thing the run does."""
    original = Checkpoint.save
    calls = {"n": 0}

    def save(self, progress, arrays):
        original(self, progress, arrays)
        calls["n"] += 1
        if calls["n"] == n:
            raise Interrupted

    monkeypatch.setattr(Checkpoint, "save", save)


@pytest.mark.parametrize(
    "strategy",
    # naive-concat: a network strategy (trains for seconds), resumed from its safetensors state
    ["exfecam", "fecam", "fetril", pytest.param("naive-concat", marks=pytest.mark.slow)],
)
def test_an_interrupted_bench_resumes_to_the_same_results(
    unsorted_npz, tmp_path, capsys, monkeypatch, strategy, one_thread
):
    digits_npz = unsorted_npz
    whole = tmp_path / "whole"
    assert main(_bench_args(digits_npz, whole, strategy)) == 0
    expected = json.loads((whole / "results.json").read_text())
    # 2 seeds x 6 experiences (3 per domain), plus one checkpoint per finished seed
    k = int(np.random.default_rng(len(strategy)).integers(1, 13))
    cut = tmp_path / "cut"
    with monkeypatch.context() as patch:
        _interrupt_after(patch, k)
        with pytest.raises(Interrupted):
            main(_bench_args(digits_npz, cut, strategy))
    # a killed run's folder: not there yet; its partial folder holds the checkpoint (issue 24)
    assert not cut.exists() and (partial_folder(cut) / ".checkpoint").is_dir()
    assert main([*_bench_args(digits_npz, cut, strategy), "--resume"]) == 0
    resumed = json.loads((cut / "results.json").read_text())
    assert resumed["domains"] == ["zpixels", "voice"]
    assert comparable(resumed) == comparable(expected)
    assert not (cut / ".checkpoint").exists()  # a finished run leaves no checkpoint behind
    assert not partial_folder(cut).exists()
    # experiences.csv is whole: the rows before the interruption kept, none twice
    assert (cut / "experiences.csv").read_text() == (whole / "experiences.csv").read_text()


def _count_checkpoints(monkeypatch, argv: list[str]) -> int:
    """How many checkpoints an uninterrupted run of ``argv`` writes."""
    original = Checkpoint.save
    calls = []

    def save(self, progress, arrays):
        original(self, progress, arrays)
        calls.append(1)

    with monkeypatch.context() as patch:
        patch.setattr(Checkpoint, "save", save)
        assert main(argv) == 0
    return len(calls)


@pytest.mark.parametrize("seeds", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_a_semi_supervised_bench_resumes_from_every_checkpoint(
    digits_npz, tmp_path, capsys, monkeypatch, one_thread, seeds
):
    """``--ssl random``: the pseudo-label counts of the experiences learned before the
    interruption and the strategy's random state (exfecam's reservoir draws across
    experiences) come back from the checkpoint, whichever checkpoint it is: every one (per
    seed 4 experiences, plus one when the seed is done) is tried. Two seeds (slow, 5-10 s):
    also the checkpoints of a seed after a finished one."""

    def argv(out: Path) -> list[str]:
        args = _bench_args(digits_npz, out, "exfecam", seeds=seeds)
        args[args.index("--experiences") + 1] = "2"
        return [*args, "--ssl", "random"]

    n = _count_checkpoints(monkeypatch, argv(tmp_path / "whole"))
    assert n == 5 * seeds
    expected = json.loads((tmp_path / "whole" / "results.json").read_text())
    assert expected["ssl"]["protocol"] == "random" and expected["ssl"]["accepted"]["mean"] > 0
    for k in range(1, n + 1):
        cut = tmp_path / f"cut{k}"
        with monkeypatch.context() as patch:
            _interrupt_after(patch, k)
            with pytest.raises(Interrupted):
                main(argv(cut))
        assert main([*argv(cut), "--resume"]) == 0
        resumed = json.loads((cut / "results.json").read_text())
        assert resumed["ssl"] == expected["ssl"], f"interrupted after checkpoint {k}"
        assert comparable(resumed) == comparable(expected), f"interrupted after checkpoint {k}"
        whole_csv = (tmp_path / "whole" / "experiences.csv").read_text()
        assert (cut / "experiences.csv").read_text() == whole_csv, f"after checkpoint {k}"


def test_resume_with_other_arguments_is_refused(digits_npz, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        _interrupt_after(patch, 3)
        with pytest.raises(Interrupted):
            main(_bench_args(digits_npz, out, "fecam"))
    capsys.readouterr()
    changed = [*_bench_args(digits_npz, out, "fecam", seeds=3), "--resume"]
    assert main(changed) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "seeds=2" in err and "seeds=3" in err
    assert main(["bench", "--strategy", "fecam", "--data", str(digits_npz), "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err


def test_a_damaged_checkpoint_is_one_line_not_a_traceback(
    digits_npz, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        _interrupt_after(patch, 2)
        with pytest.raises(Interrupted):
            main(_bench_args(digits_npz, out, "fecam"))
    state = partial_folder(out) / ".checkpoint" / "state.json"
    state.write_text(state.read_text()[:-5])
    capsys.readouterr()
    assert main([*_bench_args(digits_npz, out, "fecam"), "--resume"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "state.json" in err


# -- real processes, killed with SIGKILL ----------------------------------------------------


def _clfusion(argv: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "clfusion.cli", *argv],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def _progress(folder: Path) -> tuple[int, int] | None:
    """``(seeds done, experiences done)`` of the checkpoint in ``folder``, if one is readable."""
    try:
        progress = json.loads((folder / "state.json").read_text())["progress"]
    except (OSError, ValueError, KeyError):
        return None
    if "per_seed" not in progress:  # a fit's checkpoint
        return 0, int(progress["done"])
    current = progress.get("current") or {"done": 0}
    return len(progress["per_seed"]), int(current["done"])


def _kill_at(proc: subprocess.Popen, folder: Path, at: tuple[int, int], timeout: float) -> None:
    """SIGKILL ``proc`` as soon as its checkpoint in ``folder`` reaches ``at``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        now = _progress(folder)
        if now is not None and now >= at:
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.002)
    assert proc.wait(timeout) == -signal.SIGKILL, "the run ended before it could be killed"


def _env(tmp_path: Path) -> dict:
    root = Path(__file__).resolve().parents[1]
    return {
        **os.environ,
        "CLFUSION_CACHE": str(tmp_path / "cache"),
        "PYTHONPATH": str(root),
        "OMP_NUM_THREADS": "1",
    }


@pytest.mark.slow
def test_a_sigkilled_bench_resumes_to_the_same_results(unsorted_npz, tmp_path):
    digits_npz = unsorted_npz
    env = _env(tmp_path)
    argv = _bench_args(digits_npz, tmp_path / "whole", "exfecam", seeds=3)
    assert subprocess.run([sys.executable, "-m", "clfusion.cli", *argv], env=env).returncode == 0
    expected = results.validate(tmp_path / "whole" / "results.json")
    rng = np.random.default_rng(13)
    for trial in range(2):  # two kills at random experiences of the first two seeds
        out = tmp_path / f"killed{trial}"
        at = (int(rng.integers(0, 2)), int(rng.integers(1, 7)))
        proc = _clfusion(_bench_args(digits_npz, out, "exfecam", seeds=3), env)
        _kill_at(proc, partial_folder(out) / ".checkpoint", at, timeout=120)
        assert not out.exists()
        resume = _bench_args(digits_npz, out, "exfecam", seeds=3) + ["--resume"]
        done = subprocess.run([sys.executable, "-m", "clfusion.cli", *resume], env=env)
        assert done.returncode == 0
        assert comparable(results.validate(out / "results.json")) == comparable(expected)
        # the killed run's temporary checkpoint folders went with the resume (issue 24)
        assert not [p.name for p in out.iterdir() if p.name.startswith("..checkpoint.")]
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


@pytest.mark.slow
def test_a_sigkilled_fit_resumes_to_the_same_bundle(digits_npz, tmp_path):
    from clfusion.model.model import Model

    env = _env(tmp_path)

    def fit(out: Path) -> list[str]:
        return ["fit", "--strategy", "exfecam", "--data", str(digits_npz), "--out", str(out),
                "--quiet"]  # fmt: skip

    assert subprocess.run([sys.executable, "-m", "clfusion.cli", *fit(tmp_path / "m")], env=env)
    out = tmp_path / "killed"
    proc = _clfusion(fit(out), env)
    _kill_at(proc, out.with_name(f".{out.name}.checkpoint"), (0, 1), timeout=120)
    assert not out.exists()
    done = subprocess.run([sys.executable, "-m", "clfusion.cli", *fit(out), "--resume"], env=env)
    assert done.returncode == 0
    whole, resumed = Model.load(tmp_path / "m"), Model.load(out)
    a, b = whole.strategy.state_arrays(), resumed.strategy.state_arrays()
    assert sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a)
    assert whole.classes == resumed.classes and sorted(whole.calibration) == sorted(
        resumed.calibration
    )
    for d, table in whole.calibration.items():
        assert all(np.array_equal(v, resumed.calibration[d][c]) for c, v in table.items())


@pytest.mark.parametrize("extra", [[], pytest.param(["--save-model"], marks=pytest.mark.slow)])
def test_a_bench_of_several_runs_resumes_past_the_one_that_had_finished(
    digits_npz, tmp_path, monkeypatch, one_thread, extra
):
    """Killed in its second run: ``--resume`` keeps the first run's results as written (not
    run again, not refused as complete) and continues the second from its checkpoint."""
    argv = [*_bench_args(digits_npz, tmp_path / "whole", "fecam,fetril", seeds=1), *extra]
    assert main(argv) == 0
    cut = tmp_path / "cut"
    argv = [*_bench_args(digits_npz, cut, "fecam,fetril", seeds=1), *extra]
    original, seen = Checkpoint.save, []

    def save(self, progress, arrays):  # killed after the second run's first checkpoint
        original(self, progress, arrays)
        seen.append(self.path)
        if seen[-1] != seen[0]:
            raise Interrupted

    with monkeypatch.context() as patch:
        patch.setattr(Checkpoint, "save", save)
        with pytest.raises(Interrupted):
            main(argv)
    part = partial_folder(cut)
    first, second = seen[0].parent.name, seen[-1].parent.name
    assert {first, second} == {"fecam", "fetril"}
    assert (part / first / "results.json").is_file() and not (part / first / ".checkpoint").exists()
    assert (part / second / ".checkpoint").is_dir()
    written = (part / first / "results.json").read_bytes()
    assert main([*argv, "--resume"]) == 0
    assert (cut / first / "results.json").read_bytes() == written  # read back, not run again
    for name in ("fecam", "fetril"):
        expected = json.loads((tmp_path / "whole" / name / "results.json").read_text())
        resumed = json.loads((cut / name / "results.json").read_text())
        assert comparable(resumed) == comparable(expected), name
    assert not partial_folder(cut).exists() and not (cut / second / ".checkpoint").exists()
    if extra:  # the first run's model kept, the second's written
        assert all((cut / name / "model" / "manifest.json").is_file() for name in (first, second))
