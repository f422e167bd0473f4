"""Does another pre-training objective give vision features that flag never-seen digits better?

docs/model.md ("Measured") finds the av-digits vision domain flags never-seen digits 8 and 9 at
AUROC about 0.85 and puts it down to the features of an extractor pre-trained on 3 digits. This
study keeps everything of ``tools/measure_model.py`` (8 and 9 removed from the data; the split
of ``bench --pretrain disjoint``: 3 classes pre-train only, 5 are learned; the same network,
rows and seed 0) and changes only the pre-training objective of the vision extractor:

* ``ce``: plain cross-entropy, the library's objective until the study (the baseline);
* ``library``: the library's own objective now (``ce_augment_rotation`` as the vision modality
  declares it, through the core's trainer and its own random draws);
* ``ce_rotation``: cross-entropy plus an auxiliary head predicting which of 4 rotations was
  applied to the same images;
* ``ce_augment``: cross-entropy with random shifts/affine warps and label smoothing 0.1;
* ``ce_augment_rotation``: both of the above;
* ``supcon``: a supervised-contrastive loss on two augmented views (projection head).

Each candidate pre-trains (into its own temporary cache, so nothing is reused), an exfecam model
(defaults) is fitted on the learned classes' train rows, and its known test rows and every row
of 8 and 9 are classified: accuracy on the known rows and the AUROC of the best class score
(and of the p-value) separating them; with ``--held-out`` the same AUROCs on the real MNIST rows
outside the repository that ``measure_model --held-out`` reads. Rows of 8 and 9 train and choose
nothing. Each candidate is run from pre-training seeds 0, 1, 2 (the split is the same for all;
the library's own pre-training uses seed 0) and the mean is reported with every run.

    OMP_NUM_THREADS=1 python tools/extractor_study.py --held-out ../shared/data \\
        --out perf/extractor-study.json

``--domain audio`` runs the same study on the audio domain (FSDD log-mel batches
``(N, 1, 40, 32)``; outside rows: FSDD takes of speakers the repository lacks, with the share
of their known rows flagged unknown at the model's cut) into perf/extractor-study-audio.json:

* ``ce``: the baseline; ``library``: the library's own objective now (``ce_augment_flip``);
* ``ce_augment``: a circular time shift, one time and one frequency mask, label smoothing 0.1;
* ``ce_flip``: an auxiliary head predicting which of {none, time reversal, frequency flip,
  both} was applied (the spectrogram's 4 rotations: both flips turn it by 180 degrees);
* ``ce_augment_flip``, ``ce_augment_reverse`` (time reversal or not, 2 classes);
* ``ce_augment_warp`` (``_flip``): ``ce_augment`` after a random time stretch and mel warp.

Its transforms draw from a generator seeded from the pre-training seed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
CANDIDATES = ("ce", "ce_rotation", "ce_augment", "ce_augment_rotation", "supcon")
AUDIO_CANDIDATES = ("ce", "ce_augment", "ce_flip", "ce_augment_flip", "ce_augment_reverse",
                    "ce_augment_warp", "ce_augment_warp_flip")  # fmt: skip
#: the domain studied (``--domain``): the vision study's, unless told otherwise
DOMAIN = "vision"


def _augment(x):
    """A random affine warp per image: rotation up to 10 degrees, scale 0.9-1.1, shift up to
    3 pixels (drawn from torch's seeded global generator)."""
    import math

    import torch
    import torch.nn.functional as F

    n = len(x)
    angle = (torch.rand(n) * 2 - 1) * math.radians(10)
    scale = 0.9 + 0.2 * torch.rand(n)
    shift = (torch.rand(n, 2) * 2 - 1) * (3 / 16)
    cos, sin = torch.cos(angle) / scale, torch.sin(angle) / scale
    theta = torch.stack(
        [torch.stack([cos, -sin, shift[:, 0]], 1), torch.stack([sin, cos, shift[:, 1]], 1)], 1
    )
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, align_corners=False, padding_mode="zeros")


def _supcon(z, y, temperature: float = 0.1):
    """Supervised-contrastive loss (Khosla et al. 2020) of L2-normalised embeddings ``z``."""
    import torch
    import torch.nn.functional as F

    z = F.normalize(z, dim=1)
    sim = z @ z.T / temperature
    eye = torch.eye(len(z), dtype=torch.bool)
    sim = sim.masked_fill(eye, -1e9)
    positive = (y[:, None] == y[None, :]) & ~eye
    log_prob = sim - torch.logsumexp(sim, dim=1, keepdim=True)
    return -(log_prob * positive).sum(1).div(positive.sum(1).clamp(min=1)).mean()


def _augment_audio(x, generator):
    """The audio modality's random view (a circular time shift, one time and one mel mask):
    the library's own transform, so the study and the library cannot drift apart."""
    from clfusion_modalities.audio import AudioModality

    return AudioModality().augment(x, generator)


def _flip(x, generator):
    """The audio modality's flip task (none, time, frequency, both: 4 classes)."""
    from clfusion_modalities.audio import AudioModality

    return AudioModality().auxiliary(x, generator)


def _reverse(x, generator):
    """Each spectrogram reversed in time or not (2 classes: speech decays, it does not swell)."""
    import torch

    k = torch.randint(0, 2, (len(x),), generator=generator)
    return torch.where((k == 1)[:, None, None, None], x.flip(3), x), k


def _rotate(x, generator):
    """The vision modality's rotation task, drawn from torch's global generator as the vision
    study ran (the same draws as its unseeded ``torch.randint``)."""
    import torch
    from clfusion_modalities.vision import VisionModality

    return VisionModality().auxiliary(x, torch.default_generator)


#: per auxiliary objective (the candidate's name ends in it): the transform and its classes
AUXILIARY = {"rotation": (_rotate, 4), "flip": (_flip, 4), "reverse": (_reverse, 2)}


def _auxiliary(kind: str):
    """The auxiliary transform and class count ``kind`` ends in, or ``None``."""
    return next((v for k, v in AUXILIARY.items() if kind.endswith("_" + k)), None)


def _warp(x, generator):
    """A random speaker-like warp of log-mel batches: time stretched by 0.9-1.1 about the
    clip's centre, the mel axis by 0.9-1.1 from its lowest band (a vocal-tract-length
    perturbation), edges repeated."""
    import torch
    import torch.nn.functional as F

    n = len(x)
    st, sf = 0.9 + 0.2 * torch.rand(2, n, generator=generator)
    zero = torch.zeros(n)
    theta = torch.stack([torch.stack([st, zero, zero], 1), torch.stack([zero, sf, sf - 1], 1)], 1)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, align_corners=False, padding_mode="border")


def _losses(kind: str, blocks, head, extra, generator=None):
    """The per-batch loss of ``kind`` from inputs and labels (``extra``: its own head); the
    audio objectives draw from ``generator``, the vision ones from torch's global one."""
    import torch
    from torch import nn

    augmented = kind.startswith("ce_augment")
    ce = nn.CrossEntropyLoss(label_smoothing=0.1 if augmented else 0.0)
    aux = _auxiliary(kind)

    def view(x):
        if DOMAIN == "vision":
            return _augment(x)
        return _augment_audio(_warp(x, generator) if "_warp" in kind else x, generator)

    def loss(x, y):
        if augmented:
            x = view(x)
        if kind == "supcon":
            views = torch.cat([view(x), view(x)])
            return _supcon(extra(blocks(views).flatten(1)), torch.cat([y, y]))
        if aux is None:
            return ce(head(blocks(x)), y)
        moved, k = aux[0](x, generator)
        return ce(head(blocks(x)), y) + ce(extra(blocks(moved).flatten(1)), k)

    return loss


def _extra_head(kind: str, blocks, shape):
    """The auxiliary head: the transform's logits, or a 128-d projection for supcon."""
    import torch
    from torch import nn

    with torch.no_grad():
        width = blocks(torch.zeros((2, *shape))).flatten(1).shape[1]
    if _auxiliary(kind) is not None:
        return nn.Linear(width, _auxiliary(kind)[1])
    if kind == "supcon":
        return nn.Sequential(nn.Linear(width, 256), nn.ReLU(), nn.Linear(256, 128))
    return nn.Identity()


def make_train(kind: str, record: dict, epochs: int | None = None):
    """A replacement for the library's ``_train`` that pre-trains with objective ``kind``
    (same batch size, learning rate and shuffling generator as the library; its epochs unless
    ``epochs`` is given)."""

    def train(modality, blocks, head, X, y, seed, progress):
        from dataclasses import replace

        import torch
        from torch import nn

        settings = modality.training()
        settings = replace(settings, epochs=epochs or settings.epochs)
        net = nn.Sequential(*blocks)
        extra = _extra_head(kind, net, X.shape[1:])
        params = [*net.parameters(), *head.parameters(), *extra.parameters()]
        opt = torch.optim.Adam(params, lr=settings.lr)
        # the audio transforms' own generator, apart from the shuffling one
        loss_fn = _losses(kind, net, head, extra, torch.Generator().manual_seed(1000 + seed))
        Xt = torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32))
        yt = torch.from_numpy(np.asarray(y, dtype=np.int64))
        gen = torch.Generator().manual_seed(seed)
        for module in (net, head, extra):
            module.train()
        for _ in range(settings.epochs):
            order = torch.randperm(len(Xt), generator=gen)
            for start in range(0, len(Xt), settings.batch_size):
                idx = order[start : start + settings.batch_size]
                if len(idx) < 2:
                    continue
                loss = loss_fn(Xt[idx], yt[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
        net.eval()
        record["epochs"] = settings.epochs
        with torch.no_grad():
            acc = float((head(net(Xt)).argmax(1) == yt).float().mean()) * 100
        return acc, []

    return train


def _source():
    """The av-digits source without 8 and 9 and with only the studied domain, split as
    ``measure_model`` splits it; with the removed rows' items and the removed classes."""
    from dataclasses import replace

    from measure_model import _declare_splits, _without

    from clfusion.core import registry

    source = registry.lookup("benchmarks", "av-digits").build(None)
    unknown = source.classes[-2:]
    known, held = _without(source, unknown)
    known = replace(known, domains=[d for d in known.domains if d.name == DOMAIN])
    _declare_splits(known)
    return known, held[DOMAIN], unknown


def _fit(kind: str, seed: int, source, epochs: int | None):
    """The exfecam model of ``source`` whose vision extractor pre-trained with objective
    ``kind`` from seed ``seed`` (the library always passes 0), in a throwaway cache; and the
    epochs trained."""
    from clfusion import Model
    from clfusion.core import registry
    from clfusion.experiment import extractor
    from clfusion.model import domain

    record: dict = {}
    trainer, pretrain = extractor._train, domain.pretrain

    def seeded(modality, X, y, _seed, **kw):
        return pretrain(modality, X, y, seed, **kw)

    domain.pretrain = seeded
    modality = registry.lookup("modalities", DOMAIN)
    declared = modality.epochs
    if kind == "library":  # the library's own objective, at --epochs if given
        modality.epochs = epochs or declared
    else:
        extractor._train = make_train(kind, record, epochs)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            model = Model.fit_source("exfecam", source, cache=Path(tmp))
    finally:
        extractor._train, domain.pretrain, modality.epochs = trainer, pretrain, declared
    return model, record.get("epochs")


def _scores(model, source, novel_items) -> dict:
    """Accuracy on the known test rows and the AUROCs against every row of 8 and 9."""
    from measure_model import _rates, _raw

    from clfusion.core import registry

    d = source.domains[0]
    modality = registry.lookup("modalities", d.modality)
    test = np.flatnonzero(d.splits == "test")
    names, _, _, kscores = model.classify(DOMAIN, [_raw(modality, d.items[i]) for i in test])
    _, _, _, nscores = model.classify(DOMAIN, [_raw(modality, it) for it in novel_items])
    truth = np.array([source.classes[int(d.labels[i])] for i in test])
    rates = _rates(model, {DOMAIN: kscores}, {DOMAIN: nscores}, DOMAIN)
    return {
        "accuracy_known": 100.0 * float(np.mean(np.array(names) == truth)),
        "auroc_best_score": rates["auroc_best_score"],
        "auroc_pvalue": rates["auroc"],
        "known_rows": rates["known_rows"],
        "unknown_rows": rates["unknown_rows"],
    }


#: the outside rows' raws per (folder, domain): decoded once per process, not per candidate
_HELD: dict = {}


def _outside(model, shared: Path, unknown: list[str]) -> dict:
    """The AUROCs on real rows outside the repository (as ``measure_model --held-out``: MNIST
    images, FSDD takes of speakers the repository lacks): learned digits known, 8 and 9 never
    seen; for audio also the share of known rows flagged unknown at the model's cut."""
    import csv

    from clfusion_benchmarks.av_digits import data_dir
    from measure_model import _held_rows, _rates, _raw

    from clfusion.core import registry

    if (shared, DOMAIN) not in _HELD:
        with open(data_dir() / "manifest.csv", newline="") as fh:
            vendored = {r["path"] for r in csv.DictReader(fh)}
        modality = registry.lookup("modalities", model.domains[DOMAIN].modality)
        items = _held_rows(shared, vendored)[DOMAIN]
        _HELD[shared, DOMAIN] = ([_raw(modality, it) for it, _ in items],
                                 np.array([c for _, c in items]))  # fmt: skip
    raws, labels = _HELD[shared, DOMAIN]
    _, _, _, scores = model.classify(DOMAIN, raws)
    known = np.isin(labels, sorted(model.learned_classes))
    rates = _rates(model, {DOMAIN: scores[known]}, {DOMAIN: scores[np.isin(labels, unknown)]},
                   DOMAIN)  # fmt: skip
    out = {"auroc_best_score": rates["auroc_best_score"], "auroc_pvalue": rates["auroc"]}
    if DOMAIN == "audio":
        out["unknown_rate_known"] = rates["unknown_rate_known"]
        out["known_rows"] = rates["known_rows"]
    return out


def run_candidate(kind: str, seed: int, shared: Path | None, epochs: int | None = None) -> dict:
    """Pre-train with ``kind`` from ``seed``, fit exfecam, score known test rows against 8, 9."""
    import torch

    from clfusion.core import registry

    source, novel_items, unknown = _source()
    start = time.perf_counter()
    model, epochs = _fit(kind, seed, source, epochs)
    fit_seconds = time.perf_counter() - start
    modality = registry.lookup("modalities", source.domains[0].modality)
    out = {
        "seed": seed,
        "unknown_classes": unknown,
        "pretrain_only_classes": model.pretrain_classes,
        **_scores(model, source, novel_items),
        # the library's class-held-out AUROCs (class / pooled scale) from the learned classes'
        # train rows only: a way to rank candidates that looks at no row of 8 or 9
        "class_held_out_auroc": [float(v) for v in model.scale_evidence[DOMAIN]],
        "pretrain_seconds": model.domains[DOMAIN].extractor.pretrain_seconds,
        "fit_seconds": fit_seconds,
        "epochs": epochs or modality.training().epochs,
        "threads": torch.get_num_threads(),
    }
    if shared is not None:
        out["outside_repository"] = _outside(model, shared, unknown)
    return out


def summarise(runs: list[dict]) -> dict:
    """Per candidate the mean (and min/max) over seeds of what the report compares."""
    keys = ("accuracy_known", "auroc_best_score", "auroc_pvalue", "pretrain_seconds")
    out: dict = {k: float(np.mean([r[k] for r in runs])) for k in keys}
    out["auroc_best_score_range"] = [min(r["auroc_best_score"] for r in runs),
                                     max(r["auroc_best_score"] for r in runs)]  # fmt: skip
    if all("outside_repository" in r for r in runs):
        out["outside_auroc_best_score"] = float(
            np.mean([r["outside_repository"]["auroc_best_score"] for r in runs])
        )
        if all("unknown_rate_known" in r["outside_repository"] for r in runs):
            out["outside_unknown_rate_known"] = float(
                np.mean([r["outside_repository"]["unknown_rate_known"] for r in runs])
            )
    out["class_held_out_auroc_pooled"] = float(
        np.mean([r["class_held_out_auroc"][1] for r in runs])
    )
    out.update(epochs=runs[0]["epochs"], threads=runs[0]["threads"], seeds=len(runs))
    return {**out, "per_seed": runs}


def main() -> None:
    global DOMAIN
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--domain", choices=("vision", "audio"), default="vision")
    parser.add_argument("--candidates", default=None, help="comma-separated (per domain)")
    parser.add_argument("--seeds", default="0,1,2", help="pre-training seeds, comma-separated")
    parser.add_argument("--held-out", type=Path, default=None, help="shared data folder")
    parser.add_argument("--epochs", type=int, default=None, help="override (keys KIND-Nep)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="perf/extractor-study.json (audio: perf/extractor-study-audio.json)",
    )
    args = parser.parse_args()
    DOMAIN = args.domain
    suffix = "" if DOMAIN == "vision" else f"-{DOMAIN}"
    args.out = args.out or Path(f"perf/extractor-study{suffix}.json")
    default = CANDIDATES if DOMAIN == "vision" else AUDIO_CANDIDATES
    args.candidates = args.candidates or ",".join(default)
    import torch

    torch.set_num_threads(1)
    results = json.loads(args.out.read_text()) if args.out.is_file() else {}
    for kind in args.candidates.split(","):
        seeds = [int(s) for s in args.seeds.split(",")]
        key = f"{kind}-{args.epochs}ep" if args.epochs else kind
        results[key] = summarise(
            [run_candidate(kind, s, args.held_out, args.epochs) for s in seeds]
        )
        shown = {k: v for k, v in results[key].items() if k != "per_seed"}
        print(key, json.dumps(shown), flush=True)
        args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
