"""The semi-supervised and ``mode=authors`` runs of docs/experiments.md, in one process.

Each run is ``clfusion bench --strategy exfecam --ssl P [--ssl-domains D] --unlabeled U
[--param ...]`` on av-digits, 3 seeds, one thread (the same :class:`Experiment`, sharing one
preparation of the features instead of one per command); each results.json is written to
``OUT/<folder>/<label>/``, whose copies are ``docs/results/<folder>/<label>.json``.

    python tools/ssl_runs.py OUT
"""

import sys
from pathlib import Path

from clfusion.core.threads import limit_threads
from clfusion.experiment.experiment import Experiment
from clfusion.experiment.ssl import SSLConfig

limit_threads(1)
OUT = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/ssl")
runs = []
for p in ("random", "unseen"):
    d = ("audio",) if p == "unseen" else None
    runs += [
        (f"ssl-{p}/labeled-only", p, d, "pool", {"buffer_per_class": 0}),
        (f"ssl-{p}/pool", p, d, "pool", {}),
        (f"ssl-{p}/pool-gate0.9", p, d, "pool", {"gate": 0.9}),
        (f"ssl-{p}/pool-gate0", p, d, "pool", {"gate": 0}),
    ]
runs += [
    (
        "authors/labeled-only",
        "random",
        ("vision",),
        "pool",
        {"mode": "authors", "buffer_per_class": 0},
    ),
    ("authors/authors", "random", ("vision",), "pool", {"mode": "authors"}),
    ("authors/exact", "random", ("vision",), "pool", {}),
    (
        "authors/unseen-labeled-only",
        "unseen",
        ("audio",),
        "pool",
        {"mode": "authors", "buffer_per_class": 0},
    ),
    (
        "authors/unseen-authors",
        "unseen",
        ("audio",),
        "pool",
        {"mode": "authors", "threshold": 0.55},
    ),
    ("authors/exact-labeled-only", "random", ("vision",), "pool", {"buffer_per_class": 0}),
    ("authors/unseen-exact", "unseen", ("audio",), "pool", {}),
]
# issue 32: labels really scarce, ``pool`` routing, against the same labeled rows alone
SCARCE: dict[str, float] = {}
for share in (0.1, 0.3, 0.7):
    pct = round(100 * share)
    scarce = [
        (f"ssl-scarce/labeled{pct}-labeled-only", "random", None, "pool", {"buffer_per_class": 0}),
        (f"ssl-scarce/labeled{pct}-pool", "random", None, "pool", {}),
    ]
    runs += scarce
    SCARCE.update({run[0]: share for run in scarce})
for p in ("random", "unseen"):
    d = ("audio",) if p == "unseen" else None
    for u in ("experience", "mixed"):
        runs += [(f"ssl-{p}/{u}", p, d, u, {}), (f"ssl-{p}/{u}-gate0", p, d, u, {"gate": 0})]
prepared = None
for label, protocol, doms, routing, params in runs:
    out = OUT / label
    labeled = SCARCE.get(label, 0.7)
    if (out / "results.json").exists():
        continue
    exp = Experiment(
        "exfecam",
        "av-digits",
        params=params,
        seeds=3,
        progress=False,
        out=out,
        force=True,
        threads=1,
        ssl=SSLConfig(protocol=protocol, domains=doms, unlabeled=routing, labeled=labeled),
    )
    if prepared is None:
        prepared = exp.prepare()
    d = exp.run(prepared).data
    s = d["ssl"]
    print(
        label,
        round(d["A_D"]["mean"], 2),
        round(d["A_D"]["std"], 2),
        s["accepted"]["mean"],
        s.get("pooled_pseudo_label_accuracy"),
        s.get("unknown", {}).get("mean"),
        flush=True,
    )
