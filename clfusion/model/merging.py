"""A fleet's models merged into one (:meth:`clfusion.model.model.Model.merge`,
``clfusion merge A B C --out M``).

Models merge when every domain they share has the same extractor: the same pre-trained
weights and preprocessing state (:func:`extractor_digest`), so their prototypes are over the
same features. Their class lists may differ or overlap: the merged model's classes are the
first model's, then each other model's new ones in its order, and each other model's class
indices are mapped onto that list before its strategy's state is added
(:meth:`clfusion.core.strategy.Strategy.merge` with ``classes``). exfecam (``mode=exact``)
adds counts, means and scatter matrices exactly (Chan et al.), so the merged model equals the
model fitted on the union of the rows; a strategy whose state cannot be added exactly refuses
in one line, before anything changes.

Unknown calibration: a class only one model learned keeps that model's out-of-sample scores
(calibrated on that class's rows alone, as a fit on the union computes them); a class several
models learned pools theirs (each scored by a learner of its own model's other folds, not of
the union's: the rows are not kept, so the union's calibration cannot be recomputed). Each
domain's p-value scale evidence is the models' pooled, weighted by their rows
(:func:`clfusion.model.calibration.pool_evidence`): a fit on the union would rerun the
class-held-out check over every class at once, so the merged model's scale can differ from
the union's where the two AUROCs are close."""

from __future__ import annotations

import copy
import hashlib
from typing import TYPE_CHECKING

import numpy as np

from clfusion.core.errors import UsageError
from clfusion.model.calibration import pool_evidence

if TYPE_CHECKING:
    from clfusion.model.domain import DomainPart
    from clfusion.model.model import Model


def extractor_digest(part: DomainPart) -> str:
    """SHA-256 of what turns a domain's decoded sample into features: the extractor's weights
    and the preprocessing state fitted on pre-training rows (both must match to merge)."""
    h = hashlib.sha256(part.digest().encode())
    for name in sorted(part.prep_state or {}):
        arr = np.ascontiguousarray(part.prep_state[name])
        h.update(f"{name}|{arr.dtype}|{arr.shape}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def check_mergeable(models: list[Model]) -> None:
    """Refuse, before anything changes, models whose shared domains differ in modality or
    extractor (one line naming the digests), and a strategy of another kind."""
    first = models[0]
    seen: dict[str, tuple[str, str, int, tuple[int, ...]]] = {}
    for k, model in enumerate(models):
        if type(model.strategy) is not type(first.strategy):
            raise UsageError(
                f"cannot merge: model {k + 1} learned with {model.strategy.name}, model 1 with "
                f"{first.strategy.name}"
            )
        for name, part in model.domains.items():
            digest = extractor_digest(part)
            if name not in seen:
                seen[name] = (part.modality, digest, k, part.input_shape)
                continue
            modality, other, j, shape = seen[name]
            if modality != part.modality:
                raise UsageError(
                    f"cannot merge: domain {name!r} is {modality} in model {j + 1} and "
                    f"{part.modality} in model {k + 1}"
                )
            if shape != part.input_shape:  # an identity extractor's digest ignores its width
                raise UsageError(
                    f"cannot merge: domain {name!r} takes inputs {_width(shape)} in model "
                    f"{j + 1} and {_width(part.input_shape)} in model {k + 1}: prototypes of "
                    "different widths do not add up"
                )
            if digest != other:
                raise UsageError(
                    f"cannot merge: domain {name!r} has other extractors in model {j + 1} "
                    f"(sha256 {other[:12]}) and model {k + 1} (sha256 {digest[:12]}): "
                    "prototypes over different features do not add up (fit the fleet's models "
                    "from the same pre-trained extractors)"
                )


def _width(shape: tuple[int, ...]) -> str:
    """``5 wide`` for a flat input, ``(3, 32, 32), 3072 wide`` for any other."""
    wide = int(np.prod(shape, dtype=np.int64))
    return f"{wide} wide" if len(shape) == 1 else f"{tuple(shape)}, {wide} wide"


def merge_models(models: list[Model]) -> Model:
    """The first of ``models`` with every other's learned state added (module docstring);
    every other model is left as it was, and the first too where the merge is refused."""
    if len(models) < 2:
        raise UsageError("merge takes at least two models")
    for model in models[1:]:
        if not isinstance(model, type(models[0])):
            raise UsageError(
                f"merge takes models (Model.load(path) reads one), got {type(model).__name__} "
                f"{model!r:.60}"
            )
    check_mergeable(models)
    merged = copy.deepcopy(models[0])
    for other in models[1:]:
        index = _union_classes(merged, other)
        if all(k == v for k, v in index.items()):  # a plugin's merge(other) of old works
            merged.strategy.merge(other.strategy)
        else:
            merged.strategy.merge(other.strategy, classes=index)
        for name, part in other.domains.items():
            merged.domains.setdefault(name, part)
        for name, table in other.calibration.items():
            mine = merged.calibration.setdefault(name, {})
            for c, cal in table.items():  # both models' out-of-sample scores of the class
                have = mine.get(index[c], np.zeros(0))
                mine[index[c]] = np.sort(np.concatenate([have, cal]))
        for name, evidence in other.scale_evidence.items():
            merged.scale_evidence[name] = pool_evidence(merged.scale_evidence.get(name), evidence)
        for name in other.pretrain_classes:
            if name not in merged.pretrain_classes and name not in merged.learned_classes:
                merged.pretrain_classes.append(name)
    # a class one model learned is not a pre-training class of the merged model
    learned = set(merged.learned_classes)
    merged.pretrain_classes = [c for c in merged.pretrain_classes if c not in learned]
    merged.history.append({"merge": [len(m.history) for m in models]})
    merged.learned = {}
    return merged


def _union_classes(merged: Model, other: Model) -> dict[int, int]:
    """``other``'s class indices onto ``merged``'s class list, extended with its new names."""
    return dict(enumerate(extend_classes(merged.classes, other.classes)))


def extend_classes(classes: list[str], names: list[str]) -> list[int]:
    """Each of ``names``' index in ``classes``, appending the new ones (in place, in their
    order): linear in both lists, where ``list.index`` per name was quadratic. A new name that
    is a known class's number spelled otherwise (``3.0`` beside ``3``) is refused in one line:
    float labels once made ten digits twenty classes."""
    from clfusion.core.errors import DataError
    from clfusion.experiment.data import class_sort_key

    position = {name: i for i, name in enumerate(classes)}
    numbers = {k[1]: c for c in classes if (k := class_sort_key(c))[0] == 0}
    for name in names:
        if name in position:
            continue
        key = class_sort_key(name)
        if key[0] == 0 and key[1] in numbers:
            raise DataError(
                f"label {name!r} is class {numbers[key[1]]!r} spelled otherwise (one number "
                "written two ways); give labels as the model names its classes"
            )
        if key[0] == 0:
            numbers[key[1]] = name
        position[name] = len(classes)
        classes.append(name)
    return [position[name] for name in names]
