"""A model a robot can use: pre-trained extractors, preprocessing and a strategy, as one object.

:meth:`Model.fit` pre-trains each domain's extractor on its pre-training rows (as ``bench``
does) and learns every row whose split is ``train`` or empty; :meth:`Model.predict` classifies
raw files of a manifest folder, flags rows far from every class as unknown and fuses the rows
of a group; :meth:`Model.learn` continues from a saved model (a new domain pre-trained first,
by the model's protocol); :meth:`Model.merge` adds two models' statistics. :meth:`Model.save`
writes a bundle (:mod:`clfusion.core.bundle`, layout in ``docs/model.md``) and :meth:`Model.load`
reads one with every check first.

Unknown objects: per domain and class, the class's own out-of-sample scores over its
training rows are kept (``calibration``); a row's conformal p-value to a class is the share of
them at least as far, and a row whose best p-value is below ``1 - unknown_quantile`` is
flagged unknown (:func:`clfusion.experiment.fusion.unknown_rows`); a group's or window's
domains are judged together (:func:`clfusion.experiment.fusion.combine_pvalues`). A group's
rows are fused by :func:`clfusion.experiment.fusion.fuse`, the rule of ``bench``'s fused
accuracy and of ROS: each domain's scores rescaled per row to [0, 1] and averaged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.bundle import BundleReader, BundleWriter
from clfusion.core.errors import ClfusionError, DataError, UsageError
from clfusion.core.strategy import Strategy, flatten_state
from clfusion.experiment import fusion
from clfusion.model.domain import DomainPart, fit_domain, weights_digest
from clfusion.model.reading import (
    STRATEGY_FILE,
    UNKNOWN_QUANTILE,
    check_description,
    json_object,
    load_part,
    read_calibration,
    restore_strategy,
)
from clfusion.model.rows import load_row, read_files, read_rows

BATCH = 32
#: folds of the unknown calibration: each scored by a learner of the other folds' rows (4/5 of
#: them: scores close to the full model's; with 2 folds half-data learners scored far looser)
CALIBRATION_FOLDS = 5
PREDICT_COLUMNS = (
    "path", "domain", "group", "label", "prediction", "score", "unknown", "p_known", "fused",
    "fused_unknown",
)  # fmt: skip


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
    # a
    #: domain that :meth:`learn` adds pre-trains the same way
    pretrain_protocol: str = "disjoint"
    #: what the last fit or learn learned: per domain its rows and classes (not saved)
    learned: dict[str, Any] = field(default_factory=dict)

    # -- fitting ----------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        strategy: Any,
        *,
        benchmark: str | None = None,
        data: str | Path | None = None,
        **options: Any,
    ) -> Model:
        """Pre-train and learn (module docstring); ``data`` is a manifest folder or .npz,
        ``benchmark`` a registered benchmark. The other keywords are :meth:`fit_source`'s
        (``params``, ``pretrain_protocol``, ``progress``, ``cache``, ``unknown_quantile``,
        ``checkpoint``)."""
        from clfusion.experiment.plan import resolve_source

        return cls.fit_source(strategy, resolve_source(benchmark, data)[1], **options)

    @classmethod
    def fit_source(
        cls,
        strategy: Any,
        source: Any,
        *,
        params: dict[str, Any] | None = None,
        pretrain_protocol: str = "disjoint",
        progress: bool = False,
        cache: Path | None = None,
        unknown_quantile: float = UNKNOWN_QUANTILE,
        checkpoint: Any = None,
    ) -> Model:
        """:meth:`fit` on a :class:`~clfusion.core.source.Source` already built. ``checkpoint`` (a
        :class:`clfusion.experiment.resume.Checkpoint`) is written after each domain is learned and,
        where it exists, continued from (see :meth:`_learn`)."""
        from clfusion.experiment.prepare import source_pretrain_plan

        if not 0.0 < unknown_quantile <= 1.0:
            raise UsageError(f"unknown quantile must be in (0, 1], got {unknown_quantile!r}")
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
        self, data: str | Path, *, progress: bool = False, cache: Path | None = None
    ) -> dict[str, Any]:
        """Continue learning from a manifest folder: more rows of known classes, new classes,
        new domains. A domain the model lacks is pre-trained first, by the model's protocol
        (:meth:`_new_domain`); rows marked ``test`` or ``pretrain`` are not learned."""
        from clfusion.experiment.decode import load_domain
        from clfusion.experiment.plan import resolve_source

        source = resolve_source(None, data)[1]
        for dom in source.domains:
            if dom.name in self.domains:
                self._check_domain(dom.name, dom.modality)
        held = {d.name: self._held_classes(d, source) for d in source.domains}
        for name in source.classes:
            if name not in self.classes:
                self.classes.append(name)
        index = np.array([self.classes.index(n) for n in source.classes], dtype=np.int64)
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
            raise DataError(f"{data}: no train or empty-split labelled rows to learn")
        self.learned = self._learn(learned)
        self.history.append({"learn": str(data), **({"new_domains": added} if added else {})})
        return self.learned

    def _held_classes(self, dom: Any, source: Any) -> tuple[int, ...] | None:
        """For a domain the model lacks, the classes (the data's indices) whose rows pre-train
        its extractor under ``disjoint``: the model's pre-training classes and the classes of
        the domain's declared ``pretrain`` rows; ``None`` under ``shared`` (pre-training rows
        are declared or carved from undeclared ones, as ``fit`` does) and for a known domain.
        A modality without an extractor pre-trains nothing; under ``disjoint`` the model's
        pre-training classes are still not learned. Checked before any file is read."""
        if dom.name in self.domains:
            return None
        modality = registry.lookup("modalities", dom.modality)
        trainable = capabilities.has(modality, "trainable")
        labelled = dom.labels >= 0
        pre = labelled & (np.asarray(dom.splits) == "pretrain")
        names = set(self.pretrain_classes)
        if not trainable:  # no extractor to pre-train; disjoint still never learns its classes
            if self.pretrain_protocol == "shared":
                return None
            return tuple(
                int(c) for c in np.unique(dom.labels[labelled]) if source.classes[c] in names
            )
        if self.pretrain_protocol == "shared":
            pool = pre if pre.any() else labelled & (np.asarray(dom.splits) == "")
            if len(np.unique(dom.labels[pool])) < 2:
                raise DataError(
                    f"domain {dom.name!r} is new to the model: its extractor pre-trains (shared "
                    "protocol) on rows split=pretrain, or carved from rows with an empty split; "
                    "add such labelled rows of at least two classes"
                )
            return None
        held = {int(c) for c in np.unique(dom.labels[pre])}
        held |= {int(c) for c in np.unique(dom.labels[labelled]) if source.classes[c] in names}
        learned = set(self.learned_classes)
        overlap = sorted(source.classes[c] for c in held if source.classes[c] in learned)
        if overlap:
            raise DataError(
                f"domain {dom.name!r} is new to the model: under disjoint pre-training its "
                f"extractor may not pre-train on {', '.join(overlap)}, classes the model has "
                "learned (mark rows of other classes split=pretrain)"
            )
        if len(held) < 2:
            have = ", ".join(self.pretrain_classes) or "none"
            raise DataError(
                f"domain {dom.name!r} is new to the model: under disjoint pre-training its "
                f"extractor needs rows of at least two classes the model has not learned (its "
                f"pre-training classes: {have}); add such labelled rows, or mark rows "
                "split=pretrain"
            )
        return tuple(sorted(held))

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
        """Per class, its rows' out-of-sample own-class scores, sorted: :data:`CALIBRATION_FOLDS`
        folds (every fifth row of each class), each scored by a fresh learner of the same
        parameters fitted on the other folds. In-sample scores would be optimistic (a
        prototype is closest to its own rows)."""
        fold = np.zeros(len(y), dtype=np.int64)
        for c in np.unique(y):
            mine = np.flatnonzero(y == c)
            fold[mine] = np.arange(len(mine)) % CALIBRATION_FOLDS
        own = np.full(len(y), np.nan)
        for f in range(CALIBRATION_FOLDS):
            held = fold == f
            fitted = ~held
            if not held.any() or not fitted.any():
                continue
            helper = type(self.strategy).from_params(self.strategy.get_params())
            for c in np.unique(y[fitted]):
                helper.partial_fit(F[fitted & (y == c)], y[fitted & (y == c)], domain)
            helper.end_experience(domain)
            scores = helper.decision_function(F[held], domain)
            cols = np.searchsorted(helper.classes_, y[held])
            ok = cols < len(helper.classes_)
            ok[ok] &= helper.classes_[cols[ok]] == y[held][ok]
            rows = np.flatnonzero(held)
            own[rows[ok]] = scores[np.flatnonzero(ok), cols[ok]]
        return {int(c): np.sort(own[(y == c) & np.isfinite(own)]) for c in np.unique(y)}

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
    def merge(self, other: Model) -> Model:
        """Add ``other``'s learned statistics to this model's (same classes and extractors;
        :meth:`Strategy.merge` says what the strategy can merge exactly, and refuses the rest
        before anything of this model changes)."""
        if other.classes != self.classes:
            raise UsageError(
                "cannot merge: the models know different class lists "
                f"({', '.join(self.classes)} / {', '.join(other.classes)})"
            )
        for name, part in other.domains.items():
            mine = self.domains.get(name)
            if mine is not None and mine.digest() != part.digest():
                raise UsageError(
                    f"cannot merge: domain {name!r} has different extractors in the two models "
                    "(prototypes over different features do not add up)"
                )
        self.strategy.merge(other.strategy)
        for name, part in other.domains.items():
            self.domains.setdefault(name, part)
        for name, table in other.calibration.items():
            mine = self.calibration.setdefault(name, {})
            for c, cal in table.items():  # both models' out-of-sample scores of the class
                mine[c] = np.sort(np.concatenate([mine.get(c, np.zeros(0)), cal]))
        self.history.append({"merge": len(other.history)})
        return self

    # -- prediction -------------------------------------------------------------------------
    def predict(self, data: str | Path, domain: str | None = None) -> list[dict[str, Any]]:
        """One record per sample of ``data/manifest.csv`` (labels optional), or with
        ``domain`` per file of that domain's modality in the folder ``data`` (no manifest, no
        labels), with the columns of :data:`PREDICT_COLUMNS`."""
        rows = (
            read_rows(Path(data), self) if domain is None else read_files(Path(data), self, domain)
        )
        out: list[dict[str, Any]] = [{} for _ in rows]
        scores_of: dict[int, np.ndarray] = {}
        for name in dict.fromkeys(r["domain"] for r in rows):
            mine = [i for i, r in enumerate(rows) if r["domain"] == name]
            modality = registry.lookup("modalities", self.domains[name].modality)
            raws = [load_row(modality, rows[i]) for i in mine]
            found = self.classify(name, raws, [rows[i]["origin"] for i in mine])
            for i, (label, score, unknown, scores) in zip(
                mine, zip(*found, strict=True), strict=True
            ):
                scores_of[i] = scores
                r = rows[i]
                out[i] = {k: r[k] for k in ("path", "domain", "group", "label")}
                out[i].update(prediction=label, score=float(score), unknown=int(unknown))
                out[i]["p_known"] = float(self.known_pvalue(name, scores[None])[0])
        self._fuse(out, scores_of)
        return out

    def classify(
        self, domain: str, raws: list[np.ndarray], origins: list[str] | None = None
    ) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
        """Decoded samples of ``domain`` to class names, best scores, unknown flags (p-value
        to every class below ``1 - unknown_quantile``) and every class's scores."""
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
        return fusion.class_pvalues(scores, cal)

    def known_pvalue(self, domain: str, scores: np.ndarray) -> np.ndarray:
        """Per row, its best class p-value (:func:`clfusion.experiment.fusion.known_pvalue`)."""
        return fusion.known_pvalue(self.class_pvalues(domain, scores))

    def _fuse(self, out: list[dict[str, Any]], scores_of: dict[int, np.ndarray]) -> None:
        """``fused``: per group with rows in several domains, the domains' scores of its rows
        fused by :func:`clfusion.experiment.fusion.fuse` (the rule of ``bench``'s fused
        accuracy, over the domains the group has rows in), and ``fused_unknown`` by
        :meth:`observation_unknown`; a row without such a group keeps its own prediction and
        flag."""
        groups: dict[str, list[int]] = {}
        for i, r in enumerate(out):
            r["fused"], r["fused_unknown"] = r["prediction"], r["unknown"]
            if r["group"]:
                groups.setdefault(r["group"], []).append(i)
        for members in groups.values():
            per_domain: dict[str, list[np.ndarray]] = {}
            for i in members:
                per_domain.setdefault(out[i]["domain"], []).append(scores_of[i])
            if len(per_domain) < 2:  # one sensor's rows of a group: not a fused observation
                continue
            parts = [np.stack(v) for v in per_domain.values()]
            fused = fusion.fuse(parts, [np.zeros(len(p), dtype=np.int64) for p in parts])[0]
            name = self.classes[int(self.strategy.classes_[int(np.argmax(fused))])]
            _, flag = self.observation_unknown({d: np.stack(v) for d, v in per_domain.items()})
            for i in members:
                out[i]["fused"], out[i]["fused_unknown"] = name, int(flag)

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
    def load(cls, path: str | Path) -> Model:
        """Read a bundle; every file is checked before any is used
        (:mod:`clfusion.core.bundle`)."""
        bundle = BundleReader(path)
        where = bundle.path / "model.json"
        info = check_description(bundle.json("model.json"), where)
        classes, strategy_info, entries, history = (
            info["classes"], info["strategy"], info["domains"], info["history"]
        )  # fmt: skip
        strategy_cls = registry.strategies().get(strategy_info["name"])
        if strategy_cls is None:
            raise DataError(f"{where}: strategy {strategy_info['name']!r} is not installed here")
        try:
            strategy = strategy_cls.from_params(strategy_info["params"])
        except ClfusionError as exc:
            raise DataError(f"{where}: {exc}") from None
        except TypeError as exc:  # a parameter value of a type the strategy cannot take
            raise DataError(f"{where}: strategy parameters do not fit ({exc})") from None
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
        model = cls(strategy, classes, domains, {}, history)
        model.pretrain_classes = info["pretrain_classes"]
        model.unknown_quantile = info["unknown_quantile"]
        model.calibration = read_calibration(bundle, model.alpha)
        fitted = [h.get("pretrain") for h in history if isinstance(h, dict) and "fit" in h]
        model.pretrain_protocol = str(
            info.get("pretrain_protocol") or next(iter(fitted), None) or "disjoint"
        )
        model._probe(bundle.path)
        return model

    def _probe(self, where: Path) -> None:
        """Each extractor's features must have the width the strategy learned."""
        for name, part in self.domains.items():
            X = np.zeros((1, *part.input_shape), dtype=np.float32)
            try:
                self.strategy.decision_function(self._features(name, X), name)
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

    @property
    def learned_classes(self) -> list[str]:
        """Names of the classes the strategy has prototypes of (in any domain): the classes it
        can predict. A class that only pre-trained the extractors is not among them."""
        return [self.classes[int(c)] for c in self.strategy.classes_]

    def describe(self) -> str:
        doms = ", ".join(f"{n} ({p.modality})" for n, p in self.domains.items())
        learned = self.learned_classes
        return (
            f"{self.strategy.name}: {len(learned)} classes learned ({', '.join(learned)}); "
            f"domains {doms}; memory {self.strategy.memory_bytes() / 1e6:.2f} MB"
        )


# -- helpers --------------------------------------------------------------------------------


def calibration_state(model: Model) -> dict[str, dict[str, np.ndarray]]:
    """Per domain ``classes``, ``counts`` and ``scores`` (every class's calibration scores,
    concatenated in class order) for ``unknown.safetensors``."""
    out = {}
    for name, table in model.calibration.items():
        keys = sorted(table)
        out[name] = {
            "classes": np.array(keys, dtype=np.int64),
            "counts": np.array([len(table[k]) for k in keys], dtype=np.int64),
            "scores": np.concatenate([np.zeros(0)] + [table[k] for k in keys]).astype(np.float64),
        }
    return out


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
