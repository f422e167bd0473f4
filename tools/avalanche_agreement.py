"""Where Avalanche's FeCAM and NCM differ from clfusion's fecam, predictions compared.

For each benchmark and seed, ``fecam``, ``av-fecam`` and ``av-ncm`` learn the same stream from
the same frozen features (one prepared build, the runner's own loop,
:func:`clfusion.experiment.loop.run_seed`); at the end of the stream each predicts every test
row of every domain, and this script counts the test rows where two of them disagree, with
each one's accuracy on those rows. The result is written as JSON (docs/experiments.md, "The
field's baselines", quotes it):

    python tools/avalanche_agreement.py --out docs/results/baselines-agreement.json
"""

from __future__ import annotations

import argparse
import json
from itertools import combinations
from pathlib import Path

import numpy as np

from clfusion.core import registry
from clfusion.core.errors import ClfusionError
from clfusion.experiment.experiment import Experiment
from clfusion.experiment.loop import run_seed

NAMES = ("fecam", "av-fecam", "av-ncm")


def _predictions(prepared, seed: int, errors: dict[str, str]) -> dict[str, dict]:
    """Each strategy's final predictions of every domain's test rows; a strategy that cannot
    run on these features is left out, its one-line error kept in ``errors``."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in NAMES:
        strategy = registry.strategies()[name].for_stream_seed({}, seed)
        try:
            run_seed(strategy, prepared, seed, progress=False)
        except ClfusionError as exc:
            errors[name] = str(exc)
            continue
        out[name] = {d.name: strategy.predict(d.X["test"], d.name) for d in prepared.domains(1)}
    return out


def agreement(benchmark: str, seeds: int) -> dict:
    """Disagreement counts between the three, per domain, summed over ``seeds`` seeds."""
    prepared = Experiment("fecam", benchmark, seeds=1, progress=False).prepare().first
    domains = {d.name: d.y["test"] for d in prepared.domains(1)}
    table: dict[str, dict] = {}
    errors: dict[str, str] = {}
    for seed in range(seeds):
        preds = _predictions(prepared, seed, errors)
        for dom, y in domains.items():
            row = table.setdefault(dom, {"test_rows": 0, "accuracy": {}, "disagree": {}})
            row["test_rows"] += int(len(y))
            for name in preds:
                right = int(np.sum(preds[name][dom] == y))
                row["accuracy"][name] = row["accuracy"].get(name, 0) + right
            for a, b in combinations(list(preds), 2):
                key = f"{a} vs {b}"
                row["disagree"][key] = row["disagree"].get(key, 0) + int(
                    np.sum(preds[a][dom] != preds[b][dom])
                )
    for row in table.values():  # right answers summed over the seeds -> percent
        row["accuracy"] = {k: 100.0 * v / row["test_rows"] for k, v in row["accuracy"].items()}
    return {"benchmark": benchmark, "seeds": list(range(seeds)), "domains": table, "errors": errors}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--benchmarks", default="av-digits,icub-grasp")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    found = [agreement(b, args.seeds) for b in args.benchmarks.split(",")]
    args.out.write_text(json.dumps(found, indent=2) + "\n")
    print(json.dumps(found, indent=2))


if __name__ == "__main__":
    main()
