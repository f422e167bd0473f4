"""tools/rerun_results.py rewrites a stored file's recorded command and finds its fresh run."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("rerun_results", ROOT / "tools" / "rerun_results.py")
rerun = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rerun)


def test_the_command_goes_to_the_new_folder_for_the_stored_strategies_only():
    recorded = ("clfusion bench --quiet --force --out /tmp/old --benchmark av-digits "
                "--strategy exfecam,fecam,fetril --param mode=paper")  # fmt: skip
    argv = rerun._argv(recorded, Path("/new"), ["fetril", "exfecam"])
    assert argv[:4] == [sys.executable, "-m", "clfusion", "bench"]
    assert argv[4:] == [
        "--quiet",
        "--benchmark",
        "av-digits",
        "--strategy",
        "exfecam,fetril",
        "--param",
        "mode=paper",
        "--out",
        "/new",
        "--force",
        "--threads",
        "1",
    ]


def test_a_stored_run_matches_its_strategy_and_ablated_layers_only():
    def run(strategy: str, **params) -> dict:
        return {"strategy": strategy, "params": params}

    fresh = {Path(f"k{k}"): run("exfecam", layers=k, mode="exact") for k in (1, 2)}
    fresh[Path("fecam")] = run("fecam", layers=2)
    assert rerun._matches(run("fecam", layers=2, beta=0.5), fresh) == [Path("fecam")]
    # a mode that resolves its parameters otherwise now still matches on layers
    assert rerun._matches(run("exfecam", layers=2, mode="old"), fresh) == [Path("k2")]
    assert rerun._matches(run("fetril", layers=1), fresh) == []
