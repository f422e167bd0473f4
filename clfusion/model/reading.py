"""Reading a model bundle back: ``model.json`` and every domain entry checked for the types
:meth:`clfusion.model.model.Model.load` relies on, so a damaged or hand-edited bundle is one
``DataError``, never a ``TypeError`` deep inside loading."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import registry
from clfusion.core.bundle import BundleReader
from clfusion.core.errors import ClfusionError, DataError
from clfusion.core.strategy import Strategy, parse_state
from clfusion.experiment.extractor import Extractor
from clfusion.experiment.stream import PRETRAIN_PROTOCOLS
from clfusion.model.cost import Cost, budget, check_budget, network_cost, state_bytes
from clfusion.model.domain import DomainPart

#: default share of a class's training rows inside its unknown cut (the model's docstring)
UNKNOWN_QUANTILE = 0.95
STRATEGY_FILE = "strategy.safetensors"
#: bounds of what a bundle's domain entry may declare (far above any real sensor's input)
MAX_INPUT_VALUES = 1 << 26
MAX_PRETRAIN_CLASSES = 100_000


def check_description(info: Any, where: Path) -> dict[str, Any]:
    """``model.json`` checked for the types :meth:`Model.load` relies on (a damaged or
    hand-edited file is one ``DataError``, never a ``TypeError`` deep inside loading)."""

    def bad(what: str) -> DataError:
        return DataError(f"{where}: not a clfusion model description ({what})")

    if not isinstance(info, dict):
        raise bad("not a JSON object")
    for key, kind in (("classes", list), ("strategy", dict), ("domains", list)):
        if not isinstance(info.get(key), kind):
            raise bad(f"{key!r} must be a {kind.__name__}")
    strategy = info["strategy"]
    if not isinstance(strategy.get("name"), str) or not isinstance(
        strategy.get("params", {}), dict
    ):
        raise bad("'strategy' must hold a name and a params object")
    if not all(isinstance(e, dict) for e in info["domains"]):
        raise bad("every entry of 'domains' must be an object")
    _check_names(info, bad)
    history, pretrain = info.get("history", []), info.get("pretrain_classes", [])
    if not isinstance(history, list) or not isinstance(pretrain, list):
        raise bad("'history' and 'pretrain_classes' must be lists")
    quantile = info.get("unknown_quantile", UNKNOWN_QUANTILE)
    if isinstance(quantile, bool) or not isinstance(quantile, (int, float)):
        raise bad("'unknown_quantile' must be a number")
    if not 0.0 < quantile <= 1.0:
        raise bad(f"'unknown_quantile' must be in (0, 1], got {quantile!r}")
    return {
        **info,
        "classes": list(info["classes"]),
        "strategy": {"name": strategy["name"], "params": strategy.get("params", {})},
        "history": history,
        "pretrain_classes": [str(c) for c in pretrain],
        "unknown_quantile": float(quantile),
    }


def _check_names(info: dict[str, Any], bad: Any) -> None:
    """Class names unique strings; the pre-training protocol one this clfusion knows."""
    classes = info["classes"]
    if not all(isinstance(c, str) for c in classes):
        raise bad("every class name must be a string")
    if len(set(classes)) != len(classes):  # counted once, linear: 40,001 names took 29 s
        twice = sorted(c for c, n in Counter(classes).items() if n > 1)
        raise bad(f"class names must be unique, {twice[:3]} appear twice")
    protocol = info.get("pretrain_protocol")
    if protocol is not None and protocol not in PRETRAIN_PROTOCOLS:
        shown = protocol if isinstance(protocol, str) else type(protocol).__name__
        raise bad(
            f"'pretrain_protocol' must be one of {', '.join(PRETRAIN_PROTOCOLS)}, got {shown!r}"
        )


def make_strategy(info: dict[str, Any], where: Path) -> Strategy:
    """The strategy ``model.json`` names, made from its parameters (one ``DataError`` where it
    is not installed or its parameters do not fit)."""
    strategy_cls = registry.strategies().get(info["name"])
    if strategy_cls is None:
        raise DataError(f"{where}: strategy {info['name']!r} is not installed here")
    try:
        return strategy_cls.from_params(info["params"])
    except ClfusionError as exc:
        raise DataError(f"{where}: {exc}") from None
    except TypeError as exc:  # a parameter value of a type the strategy cannot take
        raise DataError(f"{where}: strategy parameters do not fit ({exc})") from None


def restore_strategy(bundle: BundleReader, strategy: Strategy, classes: list[str]) -> dict:
    """Load ``strategy.safetensors`` into ``strategy``; every class index it learned must name
    one of ``classes``. Returns the file's metadata."""
    where = bundle.path / STRATEGY_FILE
    arrays, meta = bundle.arrays(STRATEGY_FILE)
    try:
        strategy.load_state_arrays(arrays)
        learned = np.asarray(strategy.classes_, dtype=np.int64)
    except Exception as exc:  # a state the strategy cannot read is damaged, not a bug
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"{where}: cannot restore ({first})") from None
    outside = learned[(learned < 0) | (learned >= len(classes))]
    if outside.size:
        raise DataError(
            f"{where}: learned class index {int(outside[0])}, but model.json names "
            f"{len(classes)} classes"
        )
    return meta


def json_object(text: Any, where: Path) -> dict[str, Any]:
    """A JSON object stored as a string (safetensors metadata), or a ``DataError``."""
    try:
        value = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{where}: damaged metadata ({exc})") from None
    if not isinstance(value, dict):
        raise DataError(f"{where}: damaged metadata (not a JSON object)")
    return value


def read_calibration(bundle: BundleReader, alpha: float) -> dict[str, dict[int, np.ndarray]]:
    """Per domain and class the sorted calibration scores of the unknown test, from
    ``unknown.safetensors``. A bundle saved before the p-values holds one cut per class
    instead; it becomes ``ceil(1 / alpha)`` copies of the cut, whose p-value is below
    ``alpha`` exactly where a score is below the cut: the flags it was saved with."""
    where = bundle.path / "unknown.safetensors"
    try:
        domains, _ = parse_state(bundle.arrays("unknown.safetensors")[0])
        out: dict[str, dict[int, np.ndarray]] = {}
        for name, a in domains.items():
            classes = a["classes"].ravel().astype(np.int64)
            if "cuts" in a:  # the old form: one cut per class
                copies = int(np.ceil(1.0 / alpha)) if alpha > 0 else 1
                cuts = a["cuts"].ravel().astype(np.float64)
                out[name] = {
                    int(c): np.full(copies if np.isfinite(v) else 0, v)
                    for c, v in zip(classes, cuts, strict=True)
                }
                continue
            counts = a["counts"].ravel().astype(np.int64)
            scores = a["scores"].ravel().astype(np.float64)
            if len(counts) != len(classes) or (counts < 0).any() or counts.sum() != len(scores):
                raise ValueError("counts do not match the classes and scores")
            if not np.isfinite(scores).all():
                raise ValueError("a calibration score is not finite")
            ends = np.cumsum(counts)
            out[name] = {
                int(c): np.sort(scores[e - n : e])
                for c, n, e in zip(classes, counts, ends, strict=True)
            }
        return out
    except (KeyError, ValueError, TypeError) as exc:
        raise DataError(f"{where}: not the model's unknown calibration ({exc})") from None


def read_scales(bundle: BundleReader) -> dict[str, np.ndarray]:
    """Per domain the p-value scale evidence in ``unknown.safetensors``
    (:func:`clfusion.model.calibration.read_scale_evidence`); none in an older bundle."""
    from clfusion.model.calibration import read_scale_evidence

    where = bundle.path / "unknown.safetensors"
    try:
        return read_scale_evidence(parse_state(bundle.arrays("unknown.safetensors")[0])[0])
    except (KeyError, ValueError, TypeError) as exc:
        raise DataError(f"{where}: not the model's unknown calibration ({exc})") from None


def entry_sizes(bundle: BundleReader, entry: Any) -> tuple[str, str, tuple[int, ...], int, Any]:
    """A domain entry's name, modality name, input shape, pre-training class count and
    installed modality, each checked (sizes a damaged file could make absurd included)."""
    where = bundle.path / "model.json"
    try:
        name, modality_name = str(entry["name"]), str(entry["modality"])
        shape = tuple(int(s) for s in entry["input_shape"])
        n_pre = int(entry["n_pretrain_classes"])
    except (KeyError, TypeError, ValueError, OverflowError) as exc:  # a size of inf
        raise DataError(f"{where}: a domain entry is incomplete ({exc})") from None
    if not shape or min(shape) < 1 or int(np.prod(shape, dtype=object)) > MAX_INPUT_VALUES:
        raise DataError(f"{where}: domain {name!r}: input_shape {list(shape)} is not usable")
    if not 0 <= n_pre <= MAX_PRETRAIN_CLASSES:
        raise DataError(f"{where}: domain {name!r}: n_pretrain_classes {n_pre} is not usable")
    modality = registry.modalities().get(modality_name)
    if modality is None:
        raise DataError(f"{where}: domain {name!r} needs modality {modality_name!r}, not installed")
    return name, modality_name, shape, n_pre, modality


def check_cost(bundle: BundleReader, entries: list[Any], limit: int | str | None) -> Cost:
    """What loading the bundle will hold in memory (:mod:`clfusion.model.cost`), refused in
    one line over ``limit`` (bytes, a size like ``"4G"``, or ``None``: ``CLFUSION_MODEL_BUDGET``
    or 2 GiB), before any network or state is built."""
    cost = Cost(state_bytes=state_bytes(bundle, STRATEGY_FILE))
    for entry in entries:
        name, modality_name, shape, n_pre, modality = entry_sizes(bundle, entry)
        try:
            counted = network_cost(modality, shape, n_pre)
        except (ValueError, TypeError, IndexError) as exc:
            raise _shape_refused(bundle, name, modality_name, shape, exc) from None
        if counted is not None:
            cost.parameters += counted[0]
            cost.activations += counted[1]
    check_budget(cost, budget(limit), bundle.path)
    return cost


def _shape_refused(
    bundle: BundleReader, name: str, modality: str, shape: tuple[int, ...], exc: Exception
) -> DataError:
    first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return DataError(
        f"{bundle.path / 'model.json'}: domain {name!r}: input_shape {list(shape)} does not fit "
        f"the {modality} network ({first})"
    )


def load_part(bundle: BundleReader, entry: dict[str, Any]) -> DomainPart:
    import torch

    where = bundle.path / "model.json"
    name, modality_name, shape, n_pre, modality = entry_sizes(bundle, entry)
    if json.loads(json.dumps(modality.config(), default=str)) != entry.get("config"):
        raise DataError(
            f"{where}: domain {name!r}: the installed {modality_name} modality is configured "
            f"differently from the one the model was made with ({entry.get('config')})"
        )
    state = bundle.arrays(entry["prepare"])[0] if entry.get("prepare") else None
    blocks = None
    if entry.get("extractor"):
        weights, _ = bundle.arrays(entry["extractor"])
        torch.manual_seed(0)
        try:
            built = modality.build_network(shape, max(n_pre, 1))
        except (ValueError, TypeError, IndexError) as exc:  # the wrong rank: damaged
            raise _shape_refused(bundle, name, modality_name, shape, exc) from None
        if built is None:
            raise DataError(f"{where}: domain {name!r} has weights but {modality_name} no network")
        blocks = built[0]
        try:
            blocks.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0]
            raise DataError(
                f"{bundle.path / entry['extractor']}: weights do not fit the {modality_name} "
                f"network ({first})"
            ) from None
        blocks.eval()
    extractor = Extractor(modality_name, blocks)
    return DomainPart(
        name, modality_name, entry.get("config") or {}, shape, n_pre, state, extractor
    )


def probe(model: Any, where: Path) -> None:
    """Each extractor's features must have the width the strategy learned: a bundle whose
    extractor and prototypes disagree is refused at load, not at the first prediction."""
    for name, part in model.domains.items():
        X = np.zeros((1, *part.input_shape), dtype=np.float32)
        try:
            model.strategy.decision_function(model._features(name, X), name)
        except ClfusionError as exc:
            raise DataError(
                f"{where}: domain {name!r}: extractor does not match the prototypes ({exc})"
            ) from None
        except (TypeError, ValueError, IndexError, KeyError) as exc:
            # a strategy's own state checks (load_state_arrays) are the first line; a
            # state they let through that still cannot score is damaged, not a bug here
            raise DataError(
                f"{where / STRATEGY_FILE}: domain {name!r}: the state cannot score "
                f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
            ) from None
