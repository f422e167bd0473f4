"""A model a robot can use: pre-trained extractors, preprocessing and a strategy, as one object.

:meth:`Model.fit` pre-trains each domain's extractor on its pre-training rows (as ``bench``
does) and learns every row whose split is ``train`` or empty. The estimator verbs take
decoded samples as arrays (:mod:`clfusion.model.arrays`), in scikit-learn's manners:
:meth:`Model.predict` (with ``return_unknown`` the unknown flags beside the names),
:meth:`Model.decision_function`, :meth:`Model.score`, :attr:`Model.classes_`, and
:meth:`Model.learn` / :meth:`Model.partial_fit` for more rows, a new class or a new domain;
``predict`` and ``learn`` also take a manifest folder, the CLI's way in (dispatched on type).
:meth:`Model.merge` adds other models' statistics (:mod:`clfusion.model.merging`).
:meth:`Model.save` writes a bundle (:mod:`clfusion.core.bundle`, layout in ``docs/bundle.md``)
and :meth:`Model.load` reads one with every check first.

Unknown objects: per domain and class, the class's own out-of-sample scores over its
training rows are kept (``calibration``); a row's conformal p-value to a class is the share of
them at least as far, and a row whose best p-value is below ``1 - unknown_quantile`` is
flagged unknown (:func:`clfusion.experiment.fusion.unknown_rows`); a group's or window's
domains are judged together (:func:`clfusion.experiment.fusion.combine_pvalues`). A group's
rows are fused by :meth:`Model.fuse`, the rule of ``bench``'s fused accuracy and of ROS: each
domain's class log-posteriors at the temperature its calibration folds gave it, summed.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.bundle import BundleReader, BundleWriter, read_consistently
from clfusion.core.errors import DataError, UsageError
from clfusion.core.strategy import Strategy, flatten_state
from clfusion.experiment import fusion
from clfusion.model.calibration import (
    calibration_state,
    choose_scale,
    recalibrate,
    temperature,
)
from clfusion.model.domain import DomainPart, fit_domain, held_classes, weights_digest
from clfusion.model.merging import extend_classes
from clfusion.model.reading import (
    STRATEGY_FILE,
    UNKNOWN_QUANTILE,
    check_cost,
    check_description,
    json_object,
    load_part,
    make_strategy,
    probe,
    read_calibration,
    read_scales,
    restore_strategy,
)
from clfusion.model.rows import predict_folder

BATCH = 32


@dataclass
class Model:
    """A fitted strategy with what it needs to read raw files: see the module docstring."""

    strategy: Strategy
    classes: list[str]
    domains: dict[str, DomainPart]
    #: per domain and class: the class's own out-of-sample scores, sorted (the unknown test)
    calibration: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    #: classes that only pre-trained the extractors (``disjoint``), never learned
    pretrain_classes: list[str] = field(default_factory=list)
    #: share of a class's (out-of-sample) training rows inside its unknown cut
    unknown_quantile: float = UNKNOWN_QUANTILE
    #: how the extractors were pre-trained (:data:`clfusion.experiment.stream.PRETRAIN_PROTOCOLS`);
    #: a domain that :meth:`learn` adds pre-trains the same way
    pretrain_protocol: str = "disjoint"
    #: what the last fit or learn learned: per domain its rows and classes (not saved)
    learned: dict[str, Any] = field(default_factory=dict)
    #: per domain what picks its p-values' scale (:func:`clfusion.model.calibration.choose_scale`)
    scale_evidence: dict[str, np.ndarray] = field(default_factory=dict)

    # -- fitting ----------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        strategy: Any = None,
        *,
        benchmark: str | None = None,
        data: str | Path | None = None,
        X: Any = None,
        y: Any = None,
        domain: str | None = None,
        modalities: dict[str, str] | None = None,
        splits: Any = None,
        groups: Any = None,
        sample_rate: Any = None,
        base: Model | None = None,
        **options: Any,
    ) -> Model:
        """Pre-train and learn (module docstring); ``data`` is a manifest folder or .npz,
        ``benchmark`` a registered benchmark, or ``X, y`` decoded samples and their class
        names with ``modalities`` (domain to modality, default the domain's name), ``splits``,
        ``groups`` and waveforms' ``sample_rate``, as :meth:`learn` takes them. The other
        keywords are :meth:`fit_source`'s (``params``, ``pretrain_protocol``, ``progress``,
        ``cache``, ``unknown_quantile``, ``checkpoint``); ``base``: :mod:`clfusion.model.base`."""
        from clfusion.model.arrays import fit_source_of

        source = fit_source_of(
            base, benchmark, data, X, y, domain, splits=splits, groups=groups,
            modalities=modalities, sample_rate=sample_rate,
        )  # fmt: skip
        if base is not None:
            from clfusion.model.base import fit_on_base

            return fit_on_base(base, source, strategy=strategy, **options)
        if strategy is None:
            raise UsageError("fit needs a strategy (a registered name, a class or an instance)")
        return cls.fit_source(strategy, source, **options)

    @classmethod
    def fit_source(
        cls,
        strategy: Any,
        source: Any,
        *,
        params: dict[str, Any] | None = None,
        pretrain_protocol: str = "shared",
        progress: bool = False,
        cache: Path | None = None,
        unknown_quantile: float = UNKNOWN_QUANTILE,
        checkpoint: Any = None,
    ) -> Model:
        """:meth:`fit` on a :class:`~clfusion.core.source.Source` already built. ``checkpoint`` (a
        :class:`clfusion.experiment.resume.Checkpoint`) is written after each domain is learned and,
        where it exists, continued from (see :meth:`_learn`); it is bound to ``source``, so one
        of other data is refused before any pre-training, however the caller made it."""
        from clfusion.experiment.prepare import source_pretrain_plan

        if not 0.0 < unknown_quantile <= 1.0:
            raise UsageError(f"unknown quantile must be in (0, 1], got {unknown_quantile!r}")
        if checkpoint is not None and checkpoint.source is not source:
            checkpoint.bind(source)  # the data learned from, fingerprinted and checked
            checkpoint.load()  # other settings or data: one line now, not after pre-training
        learner = _strategy(strategy, params or {})
        modalities = [registry.lookup("modalities", d.modality) for d in source.domains]
        trainable = [capabilities.has(m, "trainable") for m in modalities]
        plan = source_pretrain_plan(source, pretrain_protocol, any(trainable))
        held = plan.classes if plan.protocol == "disjoint" else None
        model = cls(learner, list(source.classes), {}, unknown_quantile=unknown_quantile)
        model.pretrain_protocol = plan.protocol
        learned = []
        for dom, modality, can in zip(source.domains, modalities, trainable, strict=True):
            part, X, y = fit_domain(dom, modality, can, held, progress, cache)
            model.domains[dom.name] = part
            learned.append((dom.name, model._features(dom.name, X), y))
        model.learned = model._learn(learned, checkpoint)
        model.history.append({"fit": source.name, "pretrain": plan.protocol})
        model.pretrain_classes = [source.classes[c] for c in plan.classes]
        return model

    def learn(
        self,
        X: Any,
        y: Any = None,
        *,
        domain: str | None = None,
        splits: Any = None,
        groups: Any = None,
        modalities: dict[str, str] | None = None,
        sample_rate: Any = None,
        progress: bool = False,
        cache: Path | None = None,
    ) -> dict[str, Any]:
        """Continue learning: more rows of known classes, new classes, new domains. ``X`` is a
        manifest folder (``y`` then unused), or decoded samples with their class names ``y``
        (:mod:`clfusion.model.arrays`: a mapping of domain to samples, or one domain's with
        ``domain=``; ``splits``, ``groups``, a new domain's ``modalities`` as a manifest's
        columns; waveforms' ``sample_rate``). A domain the model lacks is pre-trained first,
        by the model's protocol (:meth:`_new_domain`); rows marked ``test`` or ``pretrain``
        are not learned. Returns what was learned (:attr:`learned`); a refused learn changes
        nothing."""
        from clfusion.experiment.plan import resolve_source
        from clfusion.model.arrays import as_source

        if isinstance(X, (str, os.PathLike)):
            if y is not None:
                raise UsageError("a folder's labels are its manifest's: leave out y")
            source, what = resolve_source(None, X)[1], str(X)
        else:
            source = as_source(
                self, X, y, domain, splits=splits, groups=groups, modalities=modalities,
                sample_rate=sample_rate,
            )  # fmt: skip
            what = "arrays"
        kept = (list(self.classes), list(self.pretrain_classes), dict(self.domains))
        try:
            learned, added = self._prepare_learning(source, what, progress, cache)
        except BaseException:
            self.classes, self.pretrain_classes, self.domains = kept
            raise
        self.learned = self._learn(learned)
        self.history.append({"learn": what, **({"new_domains": added} if added else {})})
        return self.learned

    def partial_fit(self, X: Any, y: Any, domain: str | None = None, **options: Any) -> Model:
        """:meth:`learn` in scikit-learn's name for an online learner: returns the model."""
        self.learn(X, y, domain=domain, **options)
        return self

    def learn_features(
        self, rows: dict[str, np.ndarray], label: str, note: dict[str, Any]
    ) -> dict[str, Any]:
        """Learn feature rows of one class, per known domain (already through its frozen
        extractor): ``ros learn``, whose windows hold features, not raw samples. ``note`` goes
        to the history."""
        for name in rows:
            self._check_domain(name)
        if not any(len(F) for F in rows.values()):
            raise DataError(f"no rows of {label!r} to learn")
        if label not in self.classes:
            self.classes.append(label)
        c = self.classes.index(label)
        learned = [(n, F, np.full(len(F), c, dtype=np.int64)) for n, F in rows.items() if len(F)]
        self.learned = self._learn(learned)
        self.history.append(note)
        return self.learned

    def _prepare_learning(
        self, source: Any, what: str, progress: bool, cache: Path | None
    ) -> tuple[list[tuple[str, np.ndarray, np.ndarray]], list[str]]:
        """Each domain's features and labels (this model's class indices) to learn from
        ``source``, new classes and domains added; nothing is learned yet."""
        from clfusion.experiment.decode import load_domain

        for dom in source.domains:
            if dom.name in self.domains:
                self._check_domain(dom.name, dom.modality)
        held = {d.name: held_classes(self, d, source) for d in source.domains}
        index = np.array(extend_classes(self.classes, source.classes), dtype=np.int64)
        learned, added = [], []
        for dom in source.domains:
            modality = registry.lookup("modalities", dom.modality)
            if dom.name not in self.domains:
                X, y = self._new_domain(dom, modality, held[dom.name], source, progress, cache)
                learned.append((dom.name, self._features(dom.name, X), index[y]))
                added.append(dom.name)
                continue
            keep = np.flatnonzero(np.isin(dom.splits, ["train", ""]) & (dom.labels >= 0))
            if not len(keep):
                continue
            raws = load_domain(dom, modality, progress)
            part = self.domains[dom.name]
            X = part.features([raws[i] for i in keep], self.layers, [dom.origins[i] for i in keep])
            learned.append((dom.name, X, index[dom.labels[keep]]))
        if not learned:
            raise DataError(f"{what}: no train or empty-split labelled rows to learn")
        return learned, added

    def _new_domain(
        self,
        dom: Any,
        modality: Any,
        held: tuple[int, ...] | None,
        source: Any,
        progress: bool,
        cache: Path | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pre-train a domain the model lacks (as :meth:`fit` does, held classes from
        :meth:`_held_classes`) and add it; return its prepared rows to learn, their labels."""
        trainable = capabilities.has(modality, "trainable")
        part, X, y = fit_domain(dom, modality, trainable, held, progress, cache)
        self.domains[dom.name] = part
        for c in held or ():
            if source.classes[c] not in self.pretrain_classes:
                self.pretrain_classes.append(source.classes[c])
        return X, y

    @property
    def layers(self) -> int:
        return int(self.strategy.layers)

    def _features(self, domain: str, X: np.ndarray) -> np.ndarray:
        part = self.domains[domain]
        width = self.layers if part.extractor.blocks is not None else 1
        return part.extractor.features(X, width)

    def _learn(
        self, learned: list[tuple[str, np.ndarray, np.ndarray]], checkpoint: Any = None
    ) -> dict[str, Any]:
        """Learn each domain's rows class by class (the stream's order: domains, then
        classes), then calibrate the unknown cut of every class that got rows.

        Each domain is one experience: with a ``checkpoint``, the strategy's state is saved
        after each, and the domains a saved checkpoint holds are restored, not relearned (the
        extractors come from the cache, the calibration is recomputed: both are deterministic)."""
        done = self._resume(checkpoint)
        for i, (name, F, y) in enumerate(learned):
            if i < done:
                continue
            for c in np.unique(y):
                rows = F[y == c]
                for b in range(0, len(rows), BATCH):
                    self.strategy.partial_fit(rows[b : b + BATCH], y[y == c][b : b + BATCH], name)
            self.strategy.end_experience(name)
            if checkpoint is not None:
                state = {"done": i + 1, "strategy": self.strategy.resume_state()}
                checkpoint.save(state, self.strategy.state_arrays())
        for name, F, y in learned:
            self.calibration.setdefault(name, {}).update(self._calibrate(name, F, y))
        return {
            "domains": {
                name: {"rows": int(len(y)), "classes": sorted({self.classes[c] for c in y})}
                for name, _, y in learned
            },
            "memory_bytes": int(self.strategy.memory_bytes()),
        }

    def _resume(self, checkpoint: Any) -> int:
        """How many domains ``checkpoint`` has learned; the strategy restored to them."""
        loaded = checkpoint.load() if checkpoint is not None else None
        if loaded is None:
            return 0
        state, arrays = loaded
        self.strategy.load_state_arrays(arrays)
        self.strategy.restore_resume_state(state.get("strategy") or {})
        return int(state["done"])

    def _calibrate(self, domain: str, F: np.ndarray, y: np.ndarray) -> dict[int, np.ndarray]:
        """Per class, its rows' out-of-sample own-class scores, sorted,
        and the domain's p-value scale evidence (:func:`clfusion.model.calibration.recalibrate`)."""
        return recalibrate(self, domain, F, y)

    def _check_domain(self, name: str, modality: str | None = None) -> None:
        if name not in self.domains:
            raise DataError(
                f"domain {name!r} is not in the model (it has {', '.join(self.domains)}); "
                "learn adds a domain with its pre-training rows"
            )
        if modality is not None and self.domains[name].modality != modality:
            raise DataError(
                f"domain {name!r} is {self.domains[name].modality} in the model, the data "
                f"says {modality}"
            )

    # -- merging ----------------------------------------------------------------------------
    def merge(self, *others: Model) -> Model:
        """Add the other models' learned statistics to this one's
        (:func:`clfusion.model.merging.merge_models`: shared domains need the same
        extractors, class lists may differ or overlap); refused in one line before anything of
        this model changes where a strategy cannot merge exactly."""
        from clfusion.model.merging import merge_models

        merged = merge_models([self, *others])
        vars(self).update(vars(merged))
        return self

    # -- prediction -------------------------------------------------------------------------
    @property
    def classes_(self) -> np.ndarray:
        """The class names :meth:`predict` can return, in the column order of
        :meth:`decision_function` (scikit-learn's ``classes_``): the learned classes."""
        return np.array(self.learned_classes, dtype=object)

    def decision_function(
        self, X: Any, domain: str | None = None, *, sample_rate: Any = None
    ) -> np.ndarray:
        """Class scores ``(n, len(classes_))``, higher is closer. One domain's samples: the
        strategy's raw scores (exfecam: minus the Mahalanobis distance); a mapping of several
        domains, whose sample ``i`` is one observation: the fused posterior in [0, 1] (rows sum
        to 1; :meth:`fuse`, the rule of ``bench``'s fused accuracy and of ROS). Waveforms
        need their ``sample_rate`` (Hz: :func:`clfusion.model.arrays.at_rates`)."""
        return self._decide(X, domain, sample_rate)[0]

    def predict(
        self,
        X: Any,
        domain: str | None = None,
        *,
        return_unknown: bool = False,
        sample_rate: Any = None,
    ) -> Any:
        """Class names of decoded samples (``X`` as :meth:`decision_function`): an array of
        ``n`` names, and with ``return_unknown`` also a boolean array, True for a sample far
        from every class (:meth:`classify`; an observation of several domains is judged on all
        of them at once, :meth:`observation_unknown`). A folder (``str`` or ``Path``) is the
        CLI's way in: one record per row (:func:`clfusion.model.rows.predict_folder`)."""
        if isinstance(X, (str, os.PathLike)):
            if return_unknown:
                raise UsageError(
                    "a folder's records carry an unknown column: leave out return_unknown"
                )
            return predict_folder(self, Path(X), domain)
        scores, unknown = self._decide(X, domain, sample_rate)
        best = np.argmax(scores, axis=1)
        names = np.array([self.learned_classes[b] for b in best], dtype=object)
        return (names, unknown) if return_unknown else names

    def score(self, X: Any, y: Any, domain: str | None = None, *, sample_rate: Any = None) -> float:
        """Mean accuracy of :meth:`predict` against the class names ``y`` (a fraction, as
        scikit-learn's ``score``); an unknown flag does not count against it."""
        from clfusion.model.arrays import class_names

        names, truth = self.predict(X, domain, sample_rate=sample_rate), np.asarray(y)
        if truth.shape != names.shape:
            raise DataError(
                f"expected {len(names)} labels (one per observation), got {truth.shape}"
            )
        return float(np.mean(names.astype(str) == class_names(truth.tolist(), "y")))

    def _decide(self, X: Any, domain: str | None, rate: Any) -> tuple[np.ndarray, np.ndarray]:
        """Scores and unknown flags of ``X``, fused over the domains of a mapping."""
        from clfusion.model.arrays import at_rates, paired_length, samples_of

        samples = samples_of(self, X, domain)
        samples = at_rates(samples, {n: self.domains[n].modality for n in samples}, rate)
        if len(samples) > 1:
            paired_length(samples)
        per = [self.classify(name, raws) for name, raws in samples.items()]
        if len(per) == 1:
            return per[0][3], per[0][2]
        fused = self.fuse({name: p[3] for name, p in zip(samples, per, strict=True)})
        parts = [self.class_pvalues(name, p[3]) for name, p in zip(samples, per, strict=True)]
        known = fusion.known_pvalue(fusion.combine_pvalues(parts))
        return fused, fusion.unknown(known, self.alpha)

    def fuse(self, per_domain: dict[str, np.ndarray], one: bool = False) -> np.ndarray:
        """The fused posterior of observations from their scores ``(rows, C)`` per domain
        (:func:`clfusion.experiment.fusion.fuse` with each domain's fusion temperature, the rule
        of ``bench``'s fused accuracy): row ``r`` of every domain is observation ``r``, or with
        ``one`` every row is of one observation (a group's or a window's samples)."""
        temps = [temperature(self.scale_evidence.get(name)) for name in per_domain]
        parts = list(per_domain.values())
        members = [np.zeros(len(p), dtype=np.int64) for p in parts] if one else None
        return fusion.posterior(fusion.fuse(parts, temps, members))

    def classify(
        self, domain: str, raws: list[np.ndarray], origins: list[str] | None = None
    ) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
        """One domain's decoded samples to class names, best scores, unknown flags (p-value
        to every class below ``1 - unknown_quantile``) and every class's scores
        (:attr:`classes_` order): the per-domain call under :meth:`predict`, which ROS and the
        tools use; ``origins`` name each sample in an error."""
        self._check_domain(domain)
        origins = origins or [f"{domain} sample {i}" for i in range(len(raws))]
        F = self.domains[domain].features(raws, self.layers, origins)
        scores = self.strategy.decision_function(F, domain)
        classes = self.strategy.classes_
        best = np.argmax(scores, axis=1)
        names = [self.classes[int(classes[b])] for b in best]
        unknown = fusion.unknown(self.known_pvalue(domain, scores), self.alpha)
        return names, scores[np.arange(len(best)), best], unknown, scores

    @property
    def alpha(self) -> float:
        """The p-value below which a row is unknown: ``1 - unknown_quantile``."""
        return 1.0 - self.unknown_quantile

    def class_pvalues(self, domain: str, scores: np.ndarray) -> np.ndarray:
        """Per row and learned class (``strategy.classes_`` order) of ``domain``, the conformal
        p-value of the row's scores (:func:`clfusion.experiment.fusion.class_pvalues`)."""
        table = self.calibration.get(domain, {})
        cal = [table.get(int(c)) for c in self.strategy.classes_]
        return fusion.class_pvalues(scores, cal, choose_scale(self.scale_evidence.get(domain)))

    def known_pvalue(self, domain: str, scores: np.ndarray) -> np.ndarray:
        """Per row, its best class p-value (:func:`clfusion.experiment.fusion.known_pvalue`)."""
        return fusion.known_pvalue(self.class_pvalues(domain, scores))

    def observation_unknown(self, per_domain: dict[str, np.ndarray]) -> tuple[float, bool]:
        """One observation's p-value and unknown flag from every domain that saw it (its rows'
        scores ``(rows, C)`` per domain): each domain's rows' mean scores to class p-values,
        combined per class over the domains (:func:`clfusion.experiment.fusion.combine_pvalues`),
        the best class's against ``alpha``. ``predict``'s groups and ROS windows alike."""
        parts = [self.class_pvalues(d, np.mean(s, axis=0)[None]) for d, s in per_domain.items()]
        p = float(fusion.known_pvalue(fusion.combine_pvalues(parts))[0])
        return p, bool(fusion.unknown(p, self.alpha))

    # -- saving and loading -----------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the bundle atomically (:class:`~clfusion.core.bundle.BundleWriter`)."""
        self.strategy.check_finalised("saving")
        writer = BundleWriter(path)
        try:
            digests = {}
            described = []
            for i, (name, part) in enumerate(self.domains.items()):
                weights = part.weights()
                digests[name] = weights_digest(weights)
                entry = {
                    "name": name,
                    "modality": part.modality,
                    "config": part.config,
                    "input_shape": list(part.input_shape),
                    "n_pretrain_classes": part.n_pretrain_classes,
                    "layers": self.layers,
                    "extractor": f"domains/{i}/extractor.safetensors" if weights else None,
                    "prepare": f"domains/{i}/prepare.safetensors" if part.prep_state else None,
                    "extractor_sha256": digests[name],
                }
                if weights:
                    writer.arrays(entry["extractor"], weights)
                if part.prep_state:
                    writer.arrays(entry["prepare"], dict(part.prep_state))
                described.append(entry)
            meta = {"extractors": json.dumps(digests, sort_keys=True)}
            writer.arrays("strategy.safetensors", self.strategy.state_arrays(), meta)
            writer.arrays("unknown.safetensors", flatten_state(calibration_state(self)))
            writer.json(
                "model.json",
                {
                    "classes": self.classes,
                    "strategy": {
                        "name": registry.name_of("strategies", type(self.strategy)),
                        "params": self.strategy.get_params(),
                    },
                    "domains": described,
                    "unknown_quantile": self.unknown_quantile,
                    "history": self.history,
                    "pretrain_classes": self.pretrain_classes,
                    "pretrain_protocol": self.pretrain_protocol,
                },
            )
            return writer.commit()
        except BaseException:
            writer.abort()
            raise

    @classmethod
    def load(cls, path: str | Path, *, memory_budget: int | str | None = None) -> Model:
        """Read a bundle, every file checked (:mod:`clfusion.core.bundle`), its memory cost first
        (:mod:`clfusion.model.cost`), again if a writer swapped it meanwhile."""
        return read_consistently(path, lambda: cls._read(path, memory_budget))

    @classmethod
    def _read(cls, path: str | Path, memory_budget: int | str | None) -> Model:
        bundle = BundleReader(path)
        where = bundle.path / "model.json"
        info = check_description(bundle.json("model.json"), where)
        classes, strategy_info, entries, history = (
            info["classes"], info["strategy"], info["domains"], info["history"]
        )  # fmt: skip
        check_cost(bundle, entries, memory_budget)
        strategy = make_strategy(strategy_info, where)
        meta = restore_strategy(bundle, strategy, classes)
        learned_with = json_object(meta.get("extractors", "{}"), bundle.path / STRATEGY_FILE)
        domains = {}
        for entry in entries:
            part = load_part(bundle, entry)
            if learned_with.get(part.name) != part.digest():
                raise DataError(
                    f"{bundle.path / (entry.get('extractor') or 'model.json')}: the extractor of "
                    f"domain {part.name!r} is not the one strategy.safetensors' prototypes were "
                    "learned with"
                )
            domains[part.name] = part
        model = cls(strategy, classes, domains, history=history)
        model.pretrain_classes = info["pretrain_classes"]
        model.unknown_quantile = info["unknown_quantile"]
        model.calibration = read_calibration(bundle, model.alpha)
        model.scale_evidence = read_scales(bundle)
        fitted = [h.get("pretrain") for h in history if isinstance(h, dict) and "fit" in h]
        model.pretrain_protocol = str(
            info.get("pretrain_protocol") or next(iter(fitted), None) or "disjoint"
        )
        probe(model, bundle.path)
        return model

    @property
    def learned_classes(self) -> list[str]:
        """The classes the strategy has prototypes of (in any domain): those it can predict."""
        return [self.classes[int(c)] for c in self.strategy.classes_]

    def describe(self) -> str:
        doms = ", ".join(f"{n} ({p.modality})" for n, p in self.domains.items())
        learned = self.learned_classes
        return (
            f"{self.strategy.name}: {len(learned)} classes learned ({', '.join(learned)}); "
            f"domains {doms}; memory {self.strategy.memory_bytes() / 1e6:.2f} MB"
        )


# -- helpers --------------------------------------------------------------------------------


def _strategy(spec: Any, params: dict[str, Any]) -> Strategy:
    """The strategy a model learns with, resolved as an experiment resolves it (a registered
    name, a class or an instance: nothing needs packaging), seeded by the one seed rule."""
    from clfusion.experiment.plan import resolve_strategy, strategy_name

    cls, params = resolve_strategy(spec, params)
    if capabilities.has(cls, "fuses_domains") or capabilities.has(cls, "uses_inputs"):
        raise UsageError(
            f"strategy {strategy_name(cls)!r} learns from paired or raw inputs; a saved model "
            "supports strategies over per-domain frozen features (exfecam, fecam, fetril)"
        )
    return cls.for_stream_seed(params, 0)
