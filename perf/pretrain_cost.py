"""Seconds per extractor: pre-training of av-digits' vision and audio extractors under the
library's objective against the two-pass objective it replaced, in one run on one thread.

The two-pass objective (:class:`TwoPass`, the library's before ``AUXILIARY_PASS``, with the
reference Adam it trained with) ran the network on the whole minibatch's random view for the
class loss, then again on a transformed copy of it for the auxiliary loss; the library's runs
it once, the batch's second half being the transformed copy
(:class:`clfusion.experiment.extractor._Objective`), with torch's fused Adam
(:func:`clfusion.experiment.extractor._optimizer`). Both train on the
same rows (the disjoint protocol's pre-training rows: four held-out digits) with the same
seed, one after the other, alternating the order per modality so a neighbour's load falls on
both; the ratio is of CPU seconds. Besides the seconds, each run's last-epoch train accuracy
and what the frozen features are for: a shrinkage LDA (scikit-learn) on the last two blocks'
features of the stream's train rows of the six other digits, scored on their test rows
(percent).

    python perf/pretrain_cost.py             # writes perf/pretrain-cost.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

OUT = Path(__file__).resolve().parent / "pretrain-cost.json"


class TwoPass:
    """The objective before one pass: the class head on the whole batch's view, then the
    auxiliary head on a transformed copy of the whole batch (two forward passes)."""

    def __init__(self, modality: Any, settings: Any, body: Any, head: Any, shape: tuple,
                 seed: int) -> None:  # fmt: skip
        import torch
        from torch import nn

        from clfusion.core.modality import dry_run

        self.modality, self.settings, self.body, self.head = modality, settings, body, head
        self.loss = nn.CrossEntropyLoss(label_smoothing=settings.label_smoothing)
        width = int(dry_run(body, shape).flatten(1).shape[1])
        self.extra = nn.Linear(width, settings.auxiliary_classes)
        self.gen = torch.Generator().manual_seed(seed + 1)

    def __call__(self, x: Any, y: Any) -> tuple[Any, Any, Any]:
        if self.settings.augment:
            x = self.modality.augment(x, self.gen)
        logits = self.head(self.body(x))
        loss = self.loss(logits, y)
        moved, targets = self.modality.auxiliary(x, self.gen)
        aux = self.extra(self.body(moved).flatten(1))
        return loss + self.loss(aux, targets), logits, y


def _inputs() -> dict[str, dict[str, np.ndarray]]:
    """Per domain of av-digits, its prepared pre-training rows and labels and its stream's
    train and test inputs and labels (the preparation of ``clfusion bench``, no extractor)."""
    from clfusion import Experiment
    from clfusion.experiment import prepare
    from clfusion.experiment.extractor import Extractor

    grabbed: dict[str, dict[str, np.ndarray]] = {}

    def capture(modality: Any, X: np.ndarray, y: np.ndarray, seed: int = 0, **_: Any) -> Any:
        grabbed[modality.name] = {"X": X, "y": y}
        return Extractor(modality.name, None)

    real, prepare.pretrain = prepare.pretrain, capture
    try:
        prepared = Experiment("exfecam", "av-digits", seeds=1, progress=False).prepare().first
    finally:
        prepare.pretrain = real
    for dom in next(iter(prepared.features.values())):
        shape = grabbed[dom.name]["X"].shape[1:]
        for split in ("train", "test"):
            grabbed[dom.name][split] = dom.X[split].reshape(-1, *shape)
            grabbed[dom.name][f"y_{split}"] = dom.y[split]
    return grabbed


def _probe(extractor: Any, data: dict[str, np.ndarray]) -> float:
    """Test accuracy of a shrinkage LDA on the frozen features of the stream's rows."""
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

    lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto")
    lda.fit(extractor.features(data["train"], 2), data["y_train"])
    return 100.0 * float(lda.score(extractor.features(data["test"], 2), data["y_test"]))


def _pretrain(name: str, data: dict[str, np.ndarray], objective: Any) -> dict[str, Any]:
    """One uncached pre-training under ``objective`` (``None``: the library's)."""
    import torch

    from clfusion.core import registry
    from clfusion.experiment import extractor

    modality = registry.lookup("modalities", name)
    real, real_opt = extractor._Objective, extractor._optimizer
    extractor._Objective = objective or real
    if objective is not None:  # the reference Adam the two-pass objective trained with
        extractor._optimizer = lambda settings, params: torch.optim.Adam(params, lr=settings.lr)
    try:
        torch.manual_seed(0)
        blocks, head = modality.build_network(tuple(data["X"].shape[1:]), int(data["y"].max()) + 1)
        start = time.perf_counter()
        cpu = time.process_time()
        acc, _ = extractor._train(modality, blocks, head, data["X"], data["y"], 0, False)
        seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu
    finally:
        extractor._Objective, extractor._optimizer = real, real_opt
    found = extractor.Extractor(name, blocks)
    return {
        "seconds": round(seconds, 2), "cpu_seconds": round(cpu_seconds, 2),
        "epochs": modality.training().epochs_for(len(data["y"])), "train_accuracy": round(acc, 2),
        "probe_accuracy": round(_probe(found, data), 2),
    }  # fmt: skip


def begin(argv: list[str] | None, doc: str, out: Path) -> tuple[Any, dict, dict[str, Any]]:
    """The command line (``--threads``, ``--out``), the thread limit, the inputs and the
    result's header: what the pre-training measurements of perf/ share."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=out)
    args = parser.parse_args(argv)
    from clfusion.core.threads import limit_threads

    limit_threads(args.threads)
    print(f"threads: {args.threads}", flush=True)
    result: dict[str, Any] = {"threads": args.threads, "machine": platform.processor() or
                              platform.machine(), "domains": {}}  # fmt: skip
    return args, _inputs(), result


def main(argv: list[str] | None = None) -> int:
    args, data, result = begin(argv, __doc__, OUT)
    for i, name in enumerate(("vision", "audio")):
        order = [("two_pass", TwoPass), ("one_pass", None)]
        runs = dict((key, _pretrain(name, data[name], obj)) for key, obj in order[:: 1 - 2 * i])
        # CPU seconds: what a neighbour's load on a shared machine inflates least
        cpu = {key: runs[key]["cpu_seconds"] for key in ("one_pass", "two_pass")}
        runs["cpu_ratio"] = round(cpu["one_pass"] / cpu["two_pass"], 3)
        result["domains"][name] = {"pretrain_rows": int(len(data[name]["y"])), **runs}
        print(name, json.dumps(result["domains"][name]), flush=True)
    total = {k: round(sum(d[k]["cpu_seconds"] for d in result["domains"].values()), 2)
             for k in ("two_pass", "one_pass")}  # fmt: skip
    result["total_cpu_seconds"] = total
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"both extractors: {total['two_pass']:.1f} CPU s two-pass, {total['one_pass']:.1f} "
          f"CPU s one pass; wrote {args.out}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
