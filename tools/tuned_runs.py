"""Every strategy with the same tuning budget: ``clfusion tune`` then ``clfusion bench``.

Issue 32 asks that the comparison not favour the strategy its authors tuned: each strategy gets
the same number of Optuna trials (``--trials``, 8 by default) on the validation split (rows
carved from the stream's training rows: no test row is read while tuning), over a search space
of two or three of its own parameters declared below (its feature depth ``layers`` and the one
or two parameters its method turns on). The best parameters then run the usual 3-seed bench on
the test split, recorded as ``--param`` flags so the stored command repeats the run on its own:

    python tools/tuned_runs.py OUT [--benchmark av-digits] [--strategies exfecam,fecam]

``OUT/tune/<strategy>/`` holds each study (best_params.json, trials.csv); each bench's
results.json is ``OUT/<strategy>/results.json``, copied to
``docs/results/tuned-<benchmark>/<strategy>.json`` (tools/doc_tables.py makes the table).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

#: per strategy, its ``--param`` search space (clfusion tune's syntax)
LAYERS = "layers=1|2|3"
NETWORK = [LAYERS, "lr=0.0001:0.01:log"]
SPACES: dict[str, list[str]] = {
    "exfecam": [LAYERS, "beta=0.25:1.0", "pool=0.0:1.0"],
    "fecam": [LAYERS, "beta=0.25:1.0", "gamma1=0.1:10.0:log"],
    "fetril": [LAYERS, "C=0.01:100.0:log"],
    "naive-concat": NETWORK,
    "joint-frozen": NETWORK,
    "av-naive": NETWORK,
    "av-replay": [*NETWORK, "per_class=5:40"],
    "av-ewc": [*NETWORK, "ewc_lambda=1.0:10000.0:log"],
    "av-lwf": [*NETWORK, "alpha=0.1:10.0:log"],
    "av-icarl": [*NETWORK, "per_class=5:40"],
    "av-gdumb": [*NETWORK, "per_class=5:40"],
    "av-agem": [*NETWORK, "per_class=5:40"],
    "av-der": [*NETWORK, "alpha=0.01:1.0:log"],
    "av-slda": [LAYERS, "shrinkage=0.0001:1.0:log"],
    "av-ncm": [LAYERS, "normalize=true|false"],
    "av-fecam": [LAYERS, "beta=0.25:1.0"],
}


def _clfusion(*argv: str) -> None:
    """Run one clfusion command on one thread; stop with its own error where it fails."""
    command = [sys.executable, "-m", "clfusion", *argv, "--threads", "1", "--quiet"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"failed: {' '.join(argv)}\n{done.stderr[-2000:]}")


def _text(value: object) -> str:
    """A parameter value as ``--param`` reads it back (JSON, bare text for a string)."""
    return value if isinstance(value, str) else json.dumps(value)


def tuned(strategy: str, benchmark: str, trials: int, out: Path) -> Path:
    """Tune ``strategy`` with ``trials`` trials (one seed each), then bench its best
    parameters on 3 seeds; the bench's results.json."""
    study = out / "tune" / strategy
    space = [f"--param={p}" for p in SPACES[strategy]]
    _clfusion("tune", "--strategy", strategy, "--benchmark", benchmark, "--trials", str(trials),
              "--seeds", "1", "--out", str(study), *space)  # fmt: skip
    best = json.loads((study / "best_params.json").read_text())
    params = best.get("params", best)
    flags = [f"--param={k}={_text(v)}" for k, v in params.items()]
    _clfusion("bench", "--strategy", strategy, "--benchmark", benchmark, "--seeds", "3",
              "--out", str(out / strategy), "--force", *flags)  # fmt: skip
    return out / strategy / "results.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--benchmark", default="av-digits")
    parser.add_argument("--strategies", default=",".join(SPACES))
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--store", action="store_true", help="copy into docs/results/tuned-*/")
    args = parser.parse_args()
    store = Path(__file__).resolve().parents[1] / "docs" / "results" / f"tuned-{args.benchmark}"
    for strategy in args.strategies.split(","):
        result = tuned(strategy, args.benchmark, args.trials, args.out)
        print(f"{strategy}: A_D {json.loads(result.read_text())['A_D']['mean']:.2f}", flush=True)
        if args.store:
            store.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(result, store / f"{strategy}.json")


if __name__ == "__main__":
    main()
