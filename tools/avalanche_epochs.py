"""How many epochs the Avalanche baselines need: training accuracy on the first experience.

Issue 32 found the ``av-*`` network baselines under-trained at Avalanche's 10 epochs (the audio
network at 85.9% training accuracy). This measures, for each of them, each benchmark and each
domain, the training accuracy on the first experience of seed 0's stream after ``E`` epochs
(Adam, the adapter's own defaults otherwise), from the same frozen features the runs use. The
adapter's default is the smallest ``E`` of the grid where every one of them reaches 99% on
every domain: the choice reads training rows only, never a test row.

    python tools/avalanche_epochs.py --out perf/avalanche-epochs.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from clfusion.core import registry
from clfusion.experiment.experiment import Experiment
from clfusion.experiment.stream import experience_plan

#: the ``av-*`` strategies that train a network with ``epochs`` (SLDA, NCM, FeCAM do not)
NETWORKS = (
    "av-naive", "av-replay", "av-ewc", "av-lwf", "av-icarl", "av-gdumb", "av-agem", "av-der",
)  # fmt: skip
GRID = (10, 20, 50, 100, 200)
TARGET = 99.0
#: predicts by the nearest mean of its exemplars, not by the network it trains
NOT_COUNTED = ("av-icarl",)
BATCH = 32


def _first_experiences(benchmark: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per domain, the training rows of its first experience in seed 0's stream."""
    prepared = Experiment("av-naive", benchmark, seeds=1, progress=False).prepare().first
    domains = prepared.domains(1)
    plan = experience_plan(domains, prepared.n_classes, None, 0)
    out = {}
    for dom in domains:
        first = next(e for e in plan if e.domain == dom.name)
        mask = np.isin(dom.y["train"], first.classes)
        out[dom.name] = (dom.X["train"][mask], dom.y["train"][mask])
    return out


def training_accuracy(name: str, epochs: int, X: np.ndarray, y: np.ndarray, domain: str) -> float:
    """Percent of the experience's own rows that ``name`` with ``epochs`` predicts right after
    learning them (in batches of 32, as the runs do)."""
    strategy = registry.strategies()[name].for_stream_seed({"epochs": epochs}, 0)
    for start in range(0, len(y), BATCH):
        strategy.partial_fit(X[start : start + BATCH], y[start : start + BATCH], domain)
    strategy.end_experience(domain)
    return 100.0 * float(np.mean(strategy.predict(X, domain) == y))


def measure(benchmarks: list[str]) -> dict:
    """Training accuracy per benchmark, domain, strategy and epoch count, and the choice."""
    table: dict[str, dict] = {}
    for benchmark in benchmarks:
        for domain, (X, y) in _first_experiences(benchmark).items():
            row = table.setdefault(f"{benchmark}/{domain}", {"rows": int(len(y))})
            for name in NETWORKS:
                row[name] = {str(e): training_accuracy(name, e, X, y, domain) for e in GRID}
                print(benchmark, domain, name, row[name], flush=True)
    counted = [n for n in NETWORKS if n not in NOT_COUNTED]
    scores = [[row[n] for row in table.values() for n in counted]]
    enough = [
        e for i, e in enumerate(GRID)
        if all(acc[str(f)] >= TARGET for acc in scores[0] for f in GRID[i:])
    ]  # fmt: skip
    return {
        "target_training_accuracy": TARGET, "grid": list(GRID), "batch": BATCH,
        "not_counted": list(NOT_COUNTED), "converged_at": enough[0] if enough else None,
        "chosen_epochs": 2 * enough[0] if enough else None, "accuracy": table,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benchmarks", default="av-digits,icub-grasp")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    found = measure(args.benchmarks.split(","))
    args.out.write_text(json.dumps(found, indent=2) + "\n")
    print("chosen epochs:", found["chosen_epochs"])


if __name__ == "__main__":
    main()
