"""A validation split of the training rows, for tuning: the test rows are not in the view at
all, so nothing evaluated while tuning can be a test sample."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from clfusion.core.errors import DataError
from clfusion.experiment.stream import DomainFeatures, carve

#: the share of each class's training rows carved for validation, and the carving's seed
VALIDATION_FRACTION = 0.25
VALIDATION_SEED = 12345


def validation_view(
    prepared: Any, fraction: float = VALIDATION_FRACTION, seed: int = VALIDATION_SEED
) -> Any:
    """A :class:`~clfusion.experiment.prepare.Prepared` whose ``test`` rows are carved from the
    training
    rows (stratified by class, whole groups only) and whose ``train`` rows are the rest.

    The real test rows are not in the view at all, so nothing evaluated while tuning can be a
    test sample. Rows declared ``unlabeled`` are kept as they are.
    """
    feats: dict[int, list] = {}
    sizes: list[str] = []
    for k, domains in prepared.features.items():
        feats[k] = []
        for dom in domains:
            held = carve(dom.y["train"], dom.groups["train"], fraction, seed)
            if not held.any() or held.all():
                raise DataError(
                    f"domain {dom.name!r}: its {len(held)} training rows are too few (or in too "
                    "few groups) to carve a validation split for tuning"
                )
            X, y, groups, inputs = (
                {"train": a["train"][~held], "test": a["train"][held], "unlabeled": a["unlabeled"]}
                if a
                else {}
                for a in (dom.X, dom.y, dom.groups, dom.inputs)
            )
            classes = np.unique(y["train"])
            feats[k].append(DomainFeatures(dom.name, X, y, groups, classes, inputs))
            if k == min(prepared.features):
                sizes.append(f"{dom.name} {int((~held).sum())}/{int(held.sum())}")
    note = (
        f"tuning on a validation split of the training rows ({fraction:.0%}, stratified, by "
        f"group where groups exist; train/validation: {', '.join(sizes)}); test rows unused"
    )
    return dataclasses.replace(prepared, features=feats, notes=[*prepared.notes, note])
