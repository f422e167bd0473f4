"""From a benchmark's samples to a class- and domain-incremental stream.

Splitting rules (documented in docs/stream.md). Which rows pre-train the extractors is a
declared protocol (:data:`PRETRAIN_PROTOCOLS`), recorded in results.json:

* ``disjoint`` (default, the paper's): whole classes serve only to pre-train and never appear in
  the stream. They are the classes of the data's declared ``pretrain`` rows when those leave at
  least two classes for the stream; otherwise :data:`PRETRAIN_CLASS_FRACTION` of the classes
  (at least two, leaving at least two) drawn with the split seed. Every row of a pre-training
  class pre-trains, whatever its declared split; declared ``pretrain`` rows of a stream class
  are left unused, so no stream class is ever pre-trained on.
* ``shared`` (pre-training and stream share classes): a domain without ``pretrain`` rows gets
  :data:`PRETRAIN_FRACTION` of its undeclared (empty-split) rows carved out for pre-training,
  stratified by class and by group where groups exist, so no object is on both sides.
* Remaining undeclared rows are split into train and test (:data:`TEST_FRACTION` test), again
  stratified and group-aware.
* Every carving uses a fixed split seed, not the stream seed: the extractor and the test set are
  the same for every seed, which varies the class order, the batch order and the fusion pairing.

Each domain's classes, in a seeded order (the same order in every domain), are divided into
experiences; the domains follow one another. :func:`experiences` replays that plan as plain numpy
arrays (``clfusion.interop.avalanche`` turns it into an Avalanche scenario).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

PRETRAIN_PROTOCOLS = ("disjoint", "shared")
#: share of the classes held out for pre-training under ``disjoint`` (4 of 10)
PRETRAIN_CLASS_FRACTION = 0.4
PRETRAIN_FRACTION = 0.2
TEST_FRACTION = 0.25
SPLIT_SEED = 0
#: split of a row that neither pre-trains nor enters the stream (see :func:`assign_splits`)
UNUSED = "unused"


def carve(labels: np.ndarray, groups: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Boolean mask of about ``fraction`` of the rows, stratified by label, whole groups only
    (each row is its own group where ``groups`` is empty)."""
    from sklearn.model_selection import StratifiedGroupKFold

    n = len(labels)
    if n == 0:
        return np.zeros(0, dtype=bool)
    grp = np.where(groups == "", np.char.add("row", np.arange(n).astype(str)), groups)
    n_splits = max(2, int(round(1.0 / fraction)))
    _, counts = np.unique(labels, return_counts=True)
    n_groups = len(np.unique(grp))
    # sklearn refuses more folds than the largest class has rows: fewer, larger folds then
    n_splits = min(n_splits, n_groups, int(counts.max()))
    if n_splits < 2:
        return np.zeros(n, dtype=bool)
    import warnings

    splitter = StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)
    with warnings.catch_warnings():  # few members in a class: sklearn warns, we accept
        warnings.simplefilter("ignore")
        _, held = next(splitter.split(np.zeros(n), labels, grp))
    mask = np.zeros(n, dtype=bool)
    mask[held] = True
    return mask


@dataclass(frozen=True)
class PretrainPlan:
    """The pre-training protocol of one run: its name, the classes held out for pre-training
    (``disjoint``; empty for ``shared``) and a line that says how they were chosen."""

    protocol: str
    classes: tuple[int, ...] = ()
    note: str = ""


def _held_out_count(n_classes: int) -> int:
    """How many classes ``disjoint`` draws: the fraction, at least two, leaving two."""
    from clfusion.core.errors import DataError

    if n_classes < 4:
        raise DataError(
            f"--pretrain disjoint holds whole classes out for pre-training and needs at least 4 "
            f"classes (2 to pre-train, 2 for the stream), this data has {n_classes}; use "
            "--pretrain shared, or declare pretrain rows of classes the stream does not have"
        )
    return min(max(2, int(round(PRETRAIN_CLASS_FRACTION * n_classes))), n_classes - 2)


def pretrain_plan(
    labels: list[np.ndarray],
    splits: list[np.ndarray],
    n_classes: int,
    protocol: str,
    *,
    trainable: bool = True,
    seed: int = SPLIT_SEED,
) -> PretrainPlan:
    """Choose the pre-training classes of ``disjoint`` from every domain's labels and declared
    splits (rules in the module docstring). ``trainable=False`` (no domain pre-trains an
    extractor) holds nothing out: there is nothing to keep apart."""
    from clfusion.core.errors import UsageError

    if protocol not in PRETRAIN_PROTOCOLS:
        raise UsageError(
            f"--pretrain must be one of {', '.join(PRETRAIN_PROTOCOLS)}, got {protocol!r}"
        )
    if protocol == "shared":
        return PretrainPlan("shared", (), "pre-training rows share the stream's classes")
    if not trainable:
        return PretrainPlan(protocol, (), "no domain pre-trains an extractor")
    lab, spl = np.concatenate(labels), np.concatenate(splits)
    declared = sorted(int(c) for c in np.unique(lab[(spl == "pretrain") & (lab >= 0)]))
    if declared and n_classes - len(declared) >= 2:
        return PretrainPlan(protocol, tuple(declared), "the classes of the declared pretrain rows")
    held = np.random.default_rng(seed).choice(n_classes, _held_out_count(n_classes), replace=False)
    why = "declared pretrain rows cover the stream's classes; " if declared else ""
    return PretrainPlan(
        protocol,
        tuple(sorted(int(c) for c in held)),
        f"{why}{len(held)} of {n_classes} classes drawn with split seed {seed}",
    )


def _hold_out(
    labels: np.ndarray, splits: np.ndarray, classes: tuple[int, ...], needs_pretrain: bool
) -> list[str]:
    """``disjoint``: every row of a held-out class pre-trains (or is unused in a domain
    without an extractor); a declared pretrain row of a stream class is left unused."""
    held = np.isin(labels, classes)
    splits[held] = "pretrain" if needs_pretrain else UNUSED
    stale = ~held & (splits == "pretrain")
    splits[stale] = UNUSED
    notes = []
    if needs_pretrain:
        notes.append(f"{int(held.sum())} rows of the {len(classes)} held-out classes pre-train")
    if stale.any():
        notes.append(
            f"{int(stale.sum())} declared pretrain rows of stream classes left unused "
            "(--pretrain disjoint: no stream class is pre-trained on)"
        )
    return notes


def assign_splits(
    labels: np.ndarray,
    groups: np.ndarray,
    splits: np.ndarray,
    seed: int = SPLIT_SEED,
    *,
    needs_pretrain: bool = True,
    pretrain_classes: tuple[int, ...] | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Fill empty splits as the module docstring says; return the splits and notes to print.

    ``pretrain_classes`` (the ``disjoint`` protocol's held-out classes) moves those classes
    out of the stream; ``None`` is ``shared``, which carves pre-training rows from undeclared
    ones. A domain whose extractor is not trained (``needs_pretrain=False``) gets no pretrain
    rows."""
    splits = np.asarray(splits, dtype="<U16").copy()  # room for "pretrain" over ""
    notes: list[str] = []
    if pretrain_classes:
        notes += _hold_out(labels, splits, pretrain_classes, needs_pretrain)
    empty = np.flatnonzero(splits == "")
    if (
        pretrain_classes is None
        and needs_pretrain
        and len(empty)
        and not np.any(splits == "pretrain")
    ):
        mask = carve(labels[empty], groups[empty], PRETRAIN_FRACTION, seed)
        splits[empty[mask]] = "pretrain"
        notes.append(
            f"no pretrain rows: carved {int(mask.sum())} of {len(empty)} undeclared rows "
            f"({PRETRAIN_FRACTION:.0%}, by group where groups exist) for pre-training"
        )
        empty = empty[~mask]
    if len(empty):
        mask = carve(labels[empty], groups[empty], TEST_FRACTION, seed + 1)
        splits[empty[mask]] = "test"
        splits[empty[~mask]] = "train"
        notes.append(
            f"split {len(empty)} undeclared rows into {int((~mask).sum())} train and "
            f"{int(mask.sum())} test ({TEST_FRACTION:.0%} test, by group where groups exist)"
        )
    return splits, notes


def pretrain_overlap(labels: list[np.ndarray], splits: list[np.ndarray]) -> bool:
    """Whether any class pre-trains in some domain and is learned or tested in some domain."""
    lab, spl = np.concatenate(labels), np.concatenate(splits)
    pre = set(np.unique(lab[spl == "pretrain"]).tolist())
    stream = set(np.unique(lab[np.isin(spl, ["train", "test"])]).tolist())
    return bool(pre & stream)


@dataclass
class DomainFeatures:
    """Frozen features of one domain, per split, as the stream uses them; ``inputs`` holds the
    prepared modality inputs of the same rows, only when a strategy learns from them
    (``Strategy.uses_inputs``; empty otherwise, so features-only runs keep no second copy)."""

    name: str
    X: dict[str, np.ndarray]
    y: dict[str, np.ndarray]
    groups: dict[str, np.ndarray]
    classes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    inputs: dict[str, np.ndarray] = field(default_factory=dict)


def check_domain_order(order: Any, names: list[str]) -> tuple[str, ...] | None:
    """``order`` (``--domain-order``) as a tuple of the source's domain names, each once;
    ``None`` where not given (the source's own order). One line where it names a domain the
    source lacks, or one twice, or leaves one out."""
    from clfusion.core.errors import UsageError

    if order is None or order == "" or order == []:
        return None
    given = [s.strip() for s in order.split(",")] if isinstance(order, str) else list(order)
    if sorted(map(str, given)) != sorted(names):
        raise UsageError(
            f"domain order must name each of the data's domains once ({', '.join(names)}), "
            f"got {', '.join(map(str, given))}"
        )
    return tuple(given)


def ordered_domains(domains: list[DomainFeatures], order: tuple[str, ...] | None) -> list:
    """``domains`` in ``order`` (the stream learns them so); a view whose domains ``order``
    does not name (a fused view) keeps its own order."""
    if not order or sorted(d.name for d in domains) != sorted(order):
        return domains
    return sorted(domains, key=lambda d: order.index(d.name))


@dataclass
class ExperienceInfo:
    index: int
    domain: str
    domain_index: int
    classes: list[int]


#: with no ``--experiences``: about two classes per experience, at most this many experiences
MAX_AUTO_EXPERIENCES = 5


def experience_plan(
    domains: list[DomainFeatures],
    n_classes: int,
    n_experiences: int | None,
    seed: int,
    *,
    classes_per_experience: int | None = None,
) -> list[ExperienceInfo]:
    """Seeded class order, the same in every domain, split into ``n_experiences`` per domain
    (a domain lacking some classes gets smaller experiences). ``None`` gives two classes per
    experience, as the paper's streams have, and at most :data:`MAX_AUTO_EXPERIENCES`.
    ``classes_per_experience`` (``--classes-per-experience``, instead of ``n_experiences``)
    gives experiences of exactly that many classes in stream order, the last one smaller where
    the classes do not divide: the paper's shape (10 classes, 2 each, 5 experiences) with no
    cap on their number."""
    order = np.random.default_rng(seed).permutation(n_classes)
    plan: list[ExperienceInfo] = []
    for dom in domains:
        present = [int(c) for c in order if c in set(dom.classes.tolist())]
        if classes_per_experience:
            step = classes_per_experience
            chunks = [present[i : i + step] for i in range(0, len(present), step)]
            for j, chunk in enumerate(chunks):
                plan.append(ExperienceInfo(len(plan), dom.name, j, chunk))
            continue
        count = n_experiences or max(1, min(MAX_AUTO_EXPERIENCES, len(present) // 2))
        chunks = [list(map(int, c)) for c in np.array_split(present, min(count, len(present)))]
        for j, chunk in enumerate(chunks):
            plan.append(ExperienceInfo(len(plan), dom.name, j, chunk))
    return plan


@dataclass(frozen=True)
class TestRows:
    """One domain's test rows of the classes learned so far in it, and the experiences (of
    that domain, in stream order) that taught those classes."""

    X: np.ndarray
    y: np.ndarray
    experiences: list[ExperienceInfo]


@dataclass(frozen=True)
class Experience:
    """One experience of the stream as plain numpy arrays (what :func:`experiences` yields).

    ``X``/``y``: its training rows, in the seeded order they are learned; ``unlabeled``: the
    unlabeled rows routed to it (:func:`clfusion.experiment.ssl.route`), in the order they are
    offered, ``None`` without a semi-supervised protocol; ``unlabeled_hidden``: their hidden
    labels, for scoring pseudo-labels only (never handed to a strategy or an observer);
    ``test``: per domain seen so far, in stream order, its test rows of the classes learned so
    far.
    """

    info: ExperienceInfo
    X: np.ndarray
    y: np.ndarray
    test: dict[str, TestRows]
    unlabeled: np.ndarray | None = None
    unlabeled_hidden: np.ndarray | None = None

    @property
    def index(self) -> int:
        return self.info.index

    @property
    def domain(self) -> str:
        return self.info.domain

    @property
    def classes(self) -> list[int]:
        return self.info.classes

    def as_dict(self) -> dict:
        """``index``, ``domain``, ``domain_index``, ``classes``: the hooks' ``experience``."""
        return vars(self.info).copy()

    def observed(self) -> Experience:
        """The experience as an observer (a lifecycle hook's ``exp``) sees it: without the
        hidden labels of its unlabeled rows, which only the scoring of pseudo-labels reads."""
        return dataclasses.replace(self, unlabeled_hidden=None)


def _test_so_far(by_name: dict[str, DomainFeatures], seen: list[ExperienceInfo]) -> dict:
    """Per domain of ``seen`` (in stream order) its test rows of the classes learned so far."""
    out = {}
    for name in dict.fromkeys(e.domain for e in seen):
        dom = by_name[name]
        exps = [e for e in seen if e.domain == name]
        mask = np.isin(dom.y["test"], [c for e in exps for c in e.classes])
        out[name] = TestRows(dom.X["test"][mask], dom.y["test"][mask], exps)
    return out


def experiences(
    domains: list[DomainFeatures],
    plan: list[ExperienceInfo],
    seed: int,
    *,
    hidden: dict[str, np.ndarray] | None = None,
    routing: str = "pool",
):
    """The stream of ``plan`` over ``domains``, one :class:`Experience` at a time.

    Each experience's training rows (its classes' rows of its domain) come in an order drawn
    from ``default_rng(seed)``. With ``hidden`` (per domain, the hidden labels of its
    unlabeled pool, from :func:`clfusion.experiment.ssl.apply`), each experience also gets the pool
    rows
    ``routing`` sends it, drawn from a generator of their own (``default_rng([seed, 1])``), so
    the labeled order is the same with or without a semi-supervised protocol.
    """
    from clfusion.experiment.ssl import route

    by_name = {d.name: d for d in domains}
    rng = np.random.default_rng(seed)
    ssl_rng = np.random.default_rng([seed, 1])
    for info in plan:
        dom = by_name[info.domain]
        mask = np.isin(dom.y["train"], info.classes)
        X, y = dom.X["train"][mask], dom.y["train"][mask]
        order = rng.permutation(len(y))
        unlabeled = unlabeled_hidden = None
        if hidden:
            rows = route(hidden[info.domain], info.classes, routing, ssl_rng)
            unlabeled, unlabeled_hidden = dom.X["unlabeled"][rows], hidden[info.domain][rows]
        test = _test_so_far(by_name, plan[: info.index + 1])
        yield Experience(info, X[order], y[order], test, unlabeled, unlabeled_hidden)
