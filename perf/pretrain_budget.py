"""Seconds per extractor as av-digits' pre-training pool grew: a budget of optimiser steps
(``TrainingSettings.reference_rows``) against epochs as passes, in one run on one thread.

Vendoring the whole MNIST subset and FSDD made the default protocol's pre-training pool (every
row of the four held-out digits) 2000 images and 1200 clips, where it was 640 and 300. Three
pre-trainings per modality, one after the other with the same seed:

* ``old_pool``: a stratified draw of the new pool of the old pool's size, with the declared
  epochs: what pre-training cost before the pool grew (the reference the budget keeps);
* ``epochs``: the whole pool for the declared epochs as passes (``reference_rows`` 0): what
  it would cost had the epochs stayed passes;
* ``budget``: the whole pool under the library's step budget (fewer epochs, about as many
  optimiser steps as ``old_pool``).

Each records wall and CPU seconds, epochs, optimiser steps, last-epoch train accuracy and the
probe accuracy of the frozen features (perf/pretrain_cost.py's shrinkage LDA on the last two
blocks over the stream's train rows of the six other digits, scored on their test rows:
1800/600 images, 450/450 clips).

    python perf/pretrain_budget.py            # writes perf/pretrain-budget.json
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pretrain_cost import _probe, begin  # noqa: E402  (perf/ is no package)

OUT = Path(__file__).resolve().parent / "pretrain-budget.json"


def _draw(y: np.ndarray, rows: int, seed: int = 0) -> np.ndarray:
    """Indices of ``rows`` rows, the same share of every class, in pool order."""
    rng = np.random.default_rng(seed)
    classes = np.unique(y)
    per = rows // len(classes)
    picked = [np.sort(rng.permutation(np.flatnonzero(y == c))[:per]) for c in classes]
    return np.sort(np.concatenate(picked))


def _run(name: str, data: dict[str, np.ndarray], rows: np.ndarray, budget: bool) -> dict:
    """One uncached pre-training of ``name`` on ``rows`` of the pool; with ``budget=False``
    the modality's epochs are passes (its ``reference_rows`` set to 0)."""
    import torch

    from clfusion.core import registry
    from clfusion.experiment import extractor

    modality = registry.lookup("modalities", name)
    settings = modality.training()
    if not budget:
        settings = dataclasses.replace(settings, reference_rows=0)
    X, y = data["X"][rows], data["y"][rows]
    modality.training = lambda: settings  # the instance's, for this run only
    try:
        torch.manual_seed(0)
        blocks, head = modality.build_network(tuple(X.shape[1:]), int(y.max()) + 1)
        start, cpu = time.perf_counter(), time.process_time()
        acc, history = extractor._train(modality, blocks, head, X, y, 0, False)
        seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu
    finally:
        del modality.training
    epochs = len(history)
    return {
        "rows": int(len(y)), "epochs": epochs,
        "steps": epochs * math.ceil(len(y) / settings.batch_size),
        "seconds": round(seconds, 2), "cpu_seconds": round(cpu_seconds, 2),
        "train_accuracy": round(acc, 2),
        "probe_accuracy": round(_probe(extractor.Extractor(name, blocks), data), 2),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from clfusion.core import registry

    args, data, result = begin(argv, __doc__, OUT)
    for name in ("vision", "audio"):
        d = data[name]
        old = registry.lookup("modalities", name).training().reference_rows
        whole = np.arange(len(d["y"]))
        runs = {
            "old_pool": _run(name, d, _draw(d["y"], old), True),
            "epochs": _run(name, d, whole, False),
            "budget": _run(name, d, whole, True),
        }
        runs["budget_over_old_cpu"] = round(
            runs["budget"]["cpu_seconds"] / runs["old_pool"]["cpu_seconds"], 3
        )
        result["domains"][name] = {"stream_test_rows": int(len(d["y_test"])), **runs}
        print(name, json.dumps(result["domains"][name]), flush=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
