"""``bench --jobs N``: several strategies at once in forked workers give exactly the results of
the serial loop, in plan order."""

from __future__ import annotations

import json

from clfusion.cli.main import main
from clfusion.experiment import parallel


def _bench(digits_npz, out, jobs: int) -> None:
    argv = ["bench", "--strategy", "fecam,exfecam,fetril", "--data", str(digits_npz),
            "--seeds", "2", "--experiences", "2", "--quiet", "--jobs", str(jobs),
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0


def _measured(path) -> dict:
    """A results.json without what measures time or names the command line."""
    result = json.loads(path.read_text())
    out = {k: v for k, v in result.items() if k not in ("seconds", "prepare_seconds", "notes")}
    out["per_seed"] = [{k: v for k, v in r.items() if k != "seconds"} for r in out["per_seed"]]
    out["provenance"] = {
        k: v for k, v in out["provenance"].items() if k not in ("timestamp", "command", "options")
    }
    return out


def test_jobs_give_the_serial_results(digits_npz, tmp_path):
    _bench(digits_npz, tmp_path / "serial", 1)
    _bench(digits_npz, tmp_path / "parallel", 2)
    for name in ("fecam", "exfecam", "fetril"):
        serial = _measured(tmp_path / "serial" / name / "results.json")
        assert serial["strategy"] == name
        assert _measured(tmp_path / "parallel" / name / "results.json") == serial
    table = (tmp_path / "parallel" / "comparison.md").read_text()
    assert table.index("fecam") < table.index("exfecam") < table.index("fetril")  # plan order


def test_costliest_runs_start_first():
    assert parallel.schedule([1.0, 30.0, 9.0, 30.0]) == [1, 3, 2, 0]  # ties in order given
    tasks = [lambda: "cheap", lambda: "dear"]
    assert parallel.run_all(tasks, [1.0, 30.0], 1) == ["cheap", "dear"]
    assert parallel.run_all(tasks, [1.0, 30.0], 2) == ["cheap", "dear"]  # forked, plan order


def test_jobs_below_one_are_refused(digits_npz, tmp_path, capsys):
    argv = ["bench", "--strategy", "fecam,exfecam", "--data", str(digits_npz), "--jobs", "0",
            "--out", str(tmp_path / "x")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--jobs" in err
