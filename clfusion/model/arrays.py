"""Arrays in, for :class:`clfusion.model.model.Model`'s estimator verbs (``predict``,
``decision_function``, ``score``, ``learn`` / ``partial_fit``): what a caller may pass as
``X`` and ``y``, checked once at the edge, each wrong shape, dtype or length one
``DataError`` that names the domain, what was expected and what came.

``X`` is a mapping of domain name to that domain's decoded samples, or one domain's samples
with ``domain=`` (which may be left out when the model has one domain). A domain's samples
are an array whose first axis runs over samples (``(n, features)``, ``(n, H, W, C)`` images,
``(n, steps, channels)`` series of one length) or a list of arrays, one per sample, for
series, waveforms and videos of varying length. A sample is what the domain's modality
decodes from one file (``Modality.load``): its ``prepare`` checks the rest (channel counts
against what the model learned, image sizes), and the prepared sample must have the
extractor's input shape."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import DataError, UsageError
from clfusion.core.source import SPLITS, DomainData, Source

if TYPE_CHECKING:
    from clfusion.model.model import Model

#: dtype kinds a decoded sample may have: booleans, integers, floats
REAL_KINDS = "biuf"


def samples_of(model: Model | None, X: Any, domain: str | None, *, known: bool = True) -> dict:
    """``X`` (module docstring) as ``{domain: [sample, ...]}``; with ``known`` every domain
    must be one the model has (prediction; learning may add one, fitting has no model)."""
    if isinstance(X, Mapping):
        if domain is not None:
            raise UsageError(
                "X is a mapping of domain to samples: leave out domain= (or pass one "
                "domain's samples with it)"
            )
        items = dict(X)
        if not items:
            raise DataError("X is an empty mapping: give at least one domain's samples")
    else:
        if domain is None:
            if model is None or len(model.domains) != 1:
                has = f" (the model has {', '.join(model.domains)})" if model is not None else ""
                raise UsageError(
                    f"X is one domain's samples: name the domain with domain={has}, or pass a "
                    "mapping of domain to samples"
                )
            domain = next(iter(model.domains))
        items = {domain: X}
    out = {}
    for name, value in items.items():
        if not isinstance(name, str):
            raise UsageError(f"X's keys must be domain names, got {name!r}")
        if known and model is not None:
            model._check_domain(name)
        out[name] = sample_list(name, value)
    return out


def sample_list(domain: str, value: Any) -> list[np.ndarray]:
    """One domain's samples as a list of real-valued arrays (first axis of an array, or the
    items of a list); the rest of each sample's checks are the modality's."""
    if isinstance(value, np.ndarray) and value.dtype == object and value.ndim == 1:
        value = list(value)  # an object array of samples of varying shapes: a list
    if isinstance(value, np.ndarray):
        if value.ndim < 2:
            raise DataError(
                f"domain {domain!r}: expected a batch of samples (an array whose first axis "
                f"runs over samples, or a list of arrays), got an array of shape {value.shape}"
                " (one sample: X[None])"
            )
        samples = list(value)
    elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        samples = [np.asarray(s) if not isinstance(s, np.ndarray) else s for s in value]
    else:
        raise DataError(
            f"domain {domain!r}: expected an array of samples or a list of arrays, got "
            f"{type(value).__name__}"
        )
    if not samples:
        raise DataError(f"domain {domain!r}: no samples (expected at least one)")
    for i, s in enumerate(samples):
        if s.dtype.kind not in REAL_KINDS:
            raise DataError(
                f"domain {domain!r}: sample {i}: expected real numbers (bool, int or float), "
                f"got dtype {s.dtype}"
            )
        if s.ndim == 0 or s.size == 0:
            raise DataError(
                f"domain {domain!r}: sample {i}: expected a non-empty array, got shape {s.shape}"
            )
    return samples


def labels_of(y: Any, samples: dict[str, list[np.ndarray]]) -> dict[str, list[str]]:
    """``y`` per domain, as class names: a mapping of domain to labels, or one sequence of
    labels that every domain's samples share (paired observations: the same length)."""
    per = dict(y) if isinstance(y, Mapping) else dict.fromkeys(samples, y)
    out = {}
    for name, rows in samples.items():
        if name not in per:
            raise DataError(f"domain {name!r}: y gives no labels for it")
        labels = np.asarray(per[name])
        if labels.ndim != 1:
            raise DataError(
                f"domain {name!r}: expected y as one label per sample (1-D), got shape "
                f"{labels.shape}"
            )
        if len(labels) != len(rows):
            raise DataError(
                f"domain {name!r}: expected {len(rows)} labels (one per sample), got {len(labels)}"
            )
        names = class_names(labels.tolist(), f"domain {name!r}")
        if any(not n.strip() for n in names):
            raise DataError(f"domain {name!r}: a label is empty (every sample learned needs one)")
        out[name] = names
    return out


def class_names(values: Sequence[Any], where: str) -> list[str]:
    """Labels as class names, one spelling per number: a float that is a whole number is
    that integer (``3.0`` is ``"3"``, as a folder's ``3`` is), so float and int labels of
    ten digits stay ten classes; a fractional or non-finite float and ``None`` are refused
    in one line (``str`` made them classes ``'0.5'``, ``'nan'``, ``'None'``)."""
    out = []
    for i, v in enumerate(values):
        if v is None:
            raise DataError(f"{where}: label {i} is None (every sample learned needs a class)")
        if isinstance(v, (float, np.floating)):
            if not np.isfinite(v) or v != int(v):
                raise DataError(
                    f"{where}: label {i} is {v!r}, not a class name (a float label must be a "
                    "whole number, or give names as strings)"
                )
            v = int(v)
        out.append(str(v))
    return out


def at_rates(
    samples: dict[str, list[np.ndarray]], kinds: Mapping[str, str], sample_rate: Any
) -> dict[str, list[np.ndarray]]:
    """Each waveform domain's samples (a ``takes_waveform`` modality: audio) brought from
    their ``sample_rate`` (Hz: one number, or a mapping of domain to rate) to the modality's
    own rate, as a file's are when it is loaded. Without a rate they are refused: a 16 kHz
    waveform read as 8 kHz is an octave low and was silently misclassified."""
    out = dict(samples)
    for name, rows in samples.items():
        modality = registry.lookup("modalities", kinds[name])
        rate = sample_rate.get(name) if isinstance(sample_rate, Mapping) else sample_rate
        if not capabilities.has(modality, "takes_waveform"):
            if isinstance(sample_rate, Mapping) and rate is not None:
                raise UsageError(f"domain {name!r} is {kinds[name]}: it takes no sample rate")
            continue
        if rate is None:
            raise UsageError(
                f"domain {name!r}: {kinds[name]} waveforms need their sample rate: pass "
                f"sample_rate=HZ (or {{{name!r}: HZ}}); they are resampled to the modality's "
                f"{modality.sample_rate} Hz"
            )
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0:
            raise UsageError(
                f"domain {name!r}: sample_rate must be a number of Hz > 0, got {rate!r}"
            )
        out[name] = [modality.resample(w, float(rate)) if w.ndim == 1 else w for w in rows]
    return out


def paired_length(samples: dict[str, list[np.ndarray]]) -> int:
    """The number of observations of a multi-domain ``X``: sample ``i`` of every domain is
    observation ``i``, so every domain must have as many."""
    counts = {name: len(rows) for name, rows in samples.items()}
    if len(set(counts.values())) > 1:
        shown = ", ".join(f"{n} {c}" for n, c in counts.items())
        raise DataError(
            f"X pairs the domains' samples (sample i of each is one observation): expected "
            f"as many in every domain, got {shown}; predict unpaired domains one at a time"
        )
    return next(iter(counts.values()))


def _per_domain(value: Any, samples: dict[str, list], what: str, default: str) -> dict:
    """An optional per-sample field (``splits``, ``groups``) as a list per domain: one
    string for every sample, a sequence per sample, or a mapping of domain to either."""
    out = {}
    for name, rows in samples.items():
        got = value.get(name) if isinstance(value, Mapping) else value
        if got is None or isinstance(got, str):  # one value for every sample
            cells = [default if got is None else got] * len(rows)
        else:
            cells = [str(v) for v in got]
        if len(cells) != len(rows):
            raise DataError(
                f"domain {name!r}: expected {len(rows)} {what} (one per sample), got {len(cells)}"
            )
        out[name] = cells
    return out


def as_source(
    model: Model | None,
    X: Any,
    y: Any,
    domain: str | None = None,
    *,
    splits: Any = None,
    groups: Any = None,
    modalities: Mapping[str, str] | None = None,
    sample_rate: Any = None,
) -> Source:
    """``X, y`` as the :class:`~clfusion.core.source.Source` a folder would give, so arrays
    are learned (``model``) or fitted (``None``) by the very path a manifest is. ``splits``
    (``train``, ``pretrain``, ``test``, ``''``: a manifest's column, default ``''``) and
    ``groups`` are per sample, one sequence or a mapping per domain; a domain the model lacks
    needs its modality in ``modalities`` unless its name is a modality's; waveforms are
    resampled from ``sample_rate`` (:func:`at_rates`)."""
    samples = samples_of(model, X, domain, known=False)
    kinds = {name: _modality(model, name, modalities) for name in samples}
    samples = at_rates(samples, kinds, sample_rate)
    if y is None:
        raise UsageError("learning from arrays needs y, one class name per sample")
    labels = labels_of(y, samples)
    split_of = _per_domain(splits, samples, "splits", "")
    group_of = _per_domain(groups, samples, "groups", "")
    for name, cells in split_of.items():
        bad = sorted(set(cells) - set(SPLITS))
        if bad:
            raise DataError(
                f"domain {name!r}: split {bad[0]!r} is not one of {', '.join(map(repr, SPLITS))}"
            )
    from clfusion.experiment.data import class_sort_key

    # the order a folder's classes get (natural: "2" before "10"), so arrays and folders agree
    classes = sorted({n for rows in labels.values() for n in rows}, key=class_sort_key)
    index = {n: i for i, n in enumerate(classes)}
    domains = [
        DomainData(
            name,
            kinds[name],
            rows,
            np.array([index[n] for n in labels[name]], dtype=np.int64),
            np.array(group_of[name], dtype=object),
            np.array(split_of[name], dtype=object),
            [f"{name} sample {i}" for i in range(len(rows))],
        )
        for name, rows in samples.items()
    ]
    return Source("arrays", classes, domains)


def fit_source_of(
    base: Model | None,
    benchmark: Any,
    data: Any,
    X: Any,
    y: Any,
    domain: str | None,
    **columns: Any,
) -> Source:
    """What ``Model.fit`` learns from: a benchmark, a folder or ``.npz``, or ``X, y`` with
    their per-sample ``columns`` (:func:`as_source`; checked against ``base``, if any)."""
    from clfusion.experiment.plan import resolve_source

    if X is None:
        if benchmark is None and data is None:  # was: av-digits, silently
            raise UsageError("fit needs data: data= (a folder or .npz), benchmark= or X, y")
        return resolve_source(benchmark, data)[1]
    if benchmark is not None or data is not None:
        raise UsageError("fit takes X, y or data= or benchmark=, not both")
    return as_source(base, X, y, domain, **columns)


def _modality(model: Model | None, name: str, modalities: Mapping[str, str] | None) -> str:
    """The modality of domain ``name``: the model's, or for a new domain the one given."""
    given = (modalities or {}).get(name)
    if model is not None and name in model.domains:
        model._check_domain(name, given)
        return model.domains[name].modality
    if given is None and name in registry.modalities():
        given = name
    if given is None:
        raise UsageError(
            f"domain {name!r} is new to the model: say its modality with "
            f"modalities={{{name!r}: ...}} (installed: {', '.join(registry.modalities())})"
        )
    registry.lookup("modalities", given)
    return given
