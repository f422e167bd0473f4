"""Semi-supervised protocols: which training rows lose their labels.

The paper (after Smith et al. 2021) evaluates semi-supervised continual learning with 70% of
each class's training data labeled and 30% unlabeled, under two protocols:

* ``random``: in every class (and domain) a seeded random ``1 - labeled`` of the training rows
  lose their labels. The strategy has seen the objects of those rows in labeled form.
* ``unseen``: the unlabeled rows of a class are whole *groups* (objects, speakers) of that
  class, chosen so that about ``1 - labeled`` of the class's rows are unlabeled and no
  unlabeled group appears in any labeled training row of that class: the strategy must
  pseudo-label objects it has never seen. A domain without groups cannot do this.

How the unlabeled rows reach the experiences is a second, declared choice (``--unlabeled``,
:data:`ROUTINGS`), recorded in results.json:

* ``pool`` (default, the authors' code): every unlabeled row of the domain is offered at every
  experience of that domain, whatever its class. The pseudo-labeller must reject the rows of
  classes it is not learning now.
* ``experience``: an experience is offered exactly the unlabeled rows of its own classes. This
  routes rows by their hidden labels: an oracle assumption (unlabeled data perfectly correlated
  with the current experience), kept to compare with, never a default.
* ``mixed``: the experience's own rows plus rows of other classes making up
  :data:`MIXED_OTHER_SHARE` of what is offered, as a robot that mostly sees the object it is
  learning but also others would.

The protocol transforms the splits *after* :func:`clfusion.experiment.stream.assign_splits` and
after
feature extraction: selected ``train`` rows move to ``unlabeled``, keeping their labels hidden
in the returned features. Hidden labels are read in two places only: :func:`route` (to build
the ``experience`` and ``mixed`` streams; ``pool`` never reads them) and :func:`score` with
:func:`unknown_accepted` (to count how many pseudo-labels were right, and how many went to rows
of classes not learned yet). The strategy never receives them. The split is
redone for every stream seed (the seed picks which rows lose their labels), while the
extractor, the test set and the labeled/unlabeled sizes do not depend on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clfusion.core.errors import UsageError
from clfusion.experiment.stream import DomainFeatures

PROTOCOLS = ("none", "random", "unseen")
ROUTINGS = ("pool", "experience", "mixed")
#: the paper's labeled fraction (70% labeled, 30% unlabeled)
DEFAULT_LABELED = 0.7
#: under ``mixed``, the share of offered rows that come from classes outside the experience
MIXED_OTHER_SHARE = 0.25


@dataclass(frozen=True)
class SSLConfig:
    """A protocol, the fraction of each class's training rows that keeps its labels, the
    domains it applies to (``None``: every domain; the paper ran SSL on one modality) and how
    unlabeled rows are routed to experiences (:data:`ROUTINGS`)."""

    protocol: str = "none"
    labeled: float = DEFAULT_LABELED
    domains: tuple[str, ...] | None = None
    unlabeled: str = "pool"

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise UsageError(f"--ssl must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}")
        if self.unlabeled not in ROUTINGS:
            raise UsageError(
                f"--unlabeled must be one of {', '.join(ROUTINGS)}, got {self.unlabeled!r}"
            )
        if not 0.0 < float(self.labeled) < 1.0:
            raise UsageError(
                f"--labeled is the fraction of training rows that keep their labels and must "
                f"be between 0 and 1 (exclusive), got {self.labeled!r}"
            )

    @property
    def active(self) -> bool:
        return self.protocol != "none"

    def selected(self, names: list[str]) -> list[str]:
        """The domains the protocol applies to, checked against the benchmark's domains."""
        if self.domains is None:
            return list(names)
        unknown = [d for d in self.domains if d not in names]
        if unknown:
            raise UsageError(
                f"--ssl-domains names unknown domain {unknown[0]!r} (domains: {', '.join(names)})"
            )
        return [d for d in names if d in self.domains]

    def as_dict(self, names: list[str]) -> dict:
        return {
            "protocol": self.protocol,
            "labeled": float(self.labeled),
            "domains": self.selected(names) if self.active else [],
            "unlabeled": self.unlabeled,
        }


def ignores_unlabeled_note(strategy_cls: type, config: SSLConfig) -> str | None:
    """A line for ``--ssl`` with a strategy that keeps :class:`~clfusion.core.strategy.Strategy`'s
    default ``partial_fit_unlabeled`` (reject every row): its summary says "accepted 0 of N"
    and the user should know that is the strategy, not the data."""
    from clfusion.core.strategy import Strategy

    own = getattr(strategy_cls, "partial_fit_unlabeled", None)
    if not config.active or own is not Strategy.partial_fit_unlabeled:
        return None
    name = getattr(strategy_cls, "name", strategy_cls.__name__)
    return (
        f"--ssl {config.protocol}: strategy {name!r} learns nothing from unlabeled rows (it "
        "keeps the default partial_fit_unlabeled, which rejects every row): it learns from "
        "the labeled rows only"
    )


def parse_domains(text: str | None) -> tuple[str, ...] | None:
    """``--ssl-domains a,b`` as a tuple (``None`` when the option is not given)."""
    if text is None:
        return None
    names = tuple(d.strip() for d in text.split(",") if d.strip())
    if not names:
        raise UsageError("--ssl-domains needs at least one domain name")
    return names


def check_groups(config: SSLConfig, names: list[str], has_groups: dict[str, bool]) -> None:
    """Refuse ``unseen`` on a domain without groups, with a line that says what to do.

    Called before any work (the groups are known as soon as the benchmark is loaded) and again
    when the split is made.
    """
    if config.protocol != "unseen":
        return
    lacking = [d for d in config.selected(names) if not has_groups[d]]
    if lacking:
        grouped = [d for d in names if has_groups[d]]
        hint = (
            f"choose domains with groups, e.g. --ssl-domains {','.join(grouped)}"
            if grouped
            else "no domain of this benchmark has groups; use --ssl random"
        )
        raise UsageError(
            f"--ssl unseen needs groups (objects/speakers) but domain {lacking[0]!r} has none, "
            f"so its unlabeled rows cannot come from unseen objects; {hint}"
        )


def unlabeled_mask(
    labels: np.ndarray,
    groups: np.ndarray,
    protocol: str,
    labeled: float,
    seed: int | list[int],
) -> np.ndarray:
    """Which training rows of one domain lose their labels (boolean mask).

    Per class: ``random`` takes ``round((1 - labeled) * n)`` rows (at least one row of the
    class stays labeled); ``unseen`` takes whole groups (a row without a group is its own
    group) in a seeded order, adding a group only while that brings the count closer to the
    target and at least one group stays labeled. A class with a single group keeps all its
    rows labeled, since no group of it can be unseen.
    """
    rng = np.random.default_rng(seed)
    mask = np.zeros(len(labels), dtype=bool)
    grp = np.where(groups == "", np.char.add("\x00row", np.arange(len(labels)).astype(str)), groups)
    for cls in np.unique(labels):
        rows = np.flatnonzero(labels == cls)
        target = (1.0 - labeled) * len(rows)
        if protocol == "random":
            k = min(int(round(target)), len(rows) - 1)
            mask[rng.choice(rows, size=k, replace=False)] = True
            continue
        names, sizes = np.unique(grp[rows], return_counts=True)
        order = rng.permutation(len(names))
        taken, count = [], 0
        for i in order:
            if len(taken) == len(names) - 1:
                break
            if abs(count + sizes[i] - target) < abs(count - target):
                taken.append(names[i])
                count += int(sizes[i])
        mask[rows[np.isin(grp[rows], taken)]] = True
    return mask


def apply(
    domains: list[DomainFeatures], config: SSLConfig, seed: int
) -> tuple[list[DomainFeatures], list[np.ndarray]]:
    """The features with the protocol applied, and per domain the hidden label of every
    ``unlabeled`` row (-1 for rows the data declared unlabeled, which belong to no class).

    Rows declared ``unlabeled`` by the data stay where they are, in front of the moved rows.
    The domain's ``classes`` do not change: a class whose rows all stayed labeled is still
    learned, and every class keeps at least one labeled row.
    """
    names = [d.name for d in domains]
    chosen = set(config.selected(names)) if config.active else set()
    check_groups(config, names, {d.name: bool(np.any(d.groups["train"] != "")) for d in domains})
    out: list[DomainFeatures] = []
    hidden: list[np.ndarray] = []
    for j, dom in enumerate(domains):
        declared = dom.y["unlabeled"]
        if dom.name not in chosen:
            out.append(dom)
            hidden.append(np.full(len(declared), -1, dtype=np.int64))
            continue
        move = unlabeled_mask(
            dom.y["train"], dom.groups["train"], config.protocol, config.labeled, [seed, j]
        )
        X_un = dom.X["train"][move]
        if len(declared):
            X_un = np.concatenate([dom.X["unlabeled"], X_un])
        X = {"train": dom.X["train"][~move], "test": dom.X["test"], "unlabeled": X_un}
        y = {
            "train": dom.y["train"][~move],
            "test": dom.y["test"],
            "unlabeled": np.concatenate([declared, dom.y["train"][move]]),
        }
        groups = {
            "train": dom.groups["train"][~move],
            "test": dom.groups["test"],
            "unlabeled": np.concatenate([dom.groups["unlabeled"], dom.groups["train"][move]]),
        }
        out.append(DomainFeatures(dom.name, X, y, groups, dom.classes))
        hidden.append(
            np.concatenate([np.full(len(declared), -1, dtype=np.int64), dom.y["train"][move]])
        )
    return out, hidden


def route(
    hidden: np.ndarray, classes: list[int], routing: str, rng: np.random.Generator
) -> np.ndarray:
    """The unlabeled rows (indices into the domain's pool) offered to one experience of
    ``classes``, in a seeded order, by the ``routing`` of the module docstring. The router of
    these streams is one of the two readers of the hidden labels; ``pool`` does not read them.
    """
    if routing == "pool":
        rows = np.arange(len(hidden))
    else:
        own = np.isin(hidden, classes)
        rows = np.flatnonzero(own)
        if routing == "mixed":
            others = np.flatnonzero(~own)
            want = int(round(len(rows) * MIXED_OTHER_SHARE / (1.0 - MIXED_OTHER_SHARE)))
            take = rng.choice(others, size=min(want, len(others)), replace=False)
            rows = np.concatenate([rows, np.sort(take)])
    return rows[rng.permutation(len(rows))]


def score(pseudo: np.ndarray, hidden: np.ndarray) -> tuple[int, int]:
    """How many rows were accepted (pseudo-label >= 0) and how many of those are right: the
    other reader of the hidden labels, for the report only."""
    taken = pseudo >= 0
    return int(taken.sum()), int((pseudo[taken] == hidden[taken]).sum())


def unknown_accepted(pseudo: np.ndarray, hidden: np.ndarray, known: set[int]) -> int:
    """How many accepted rows are of no class learned so far in the domain (``known``; a row
    the data declares unlabeled, hidden -1, counts too): part of :func:`score`'s reading of
    the hidden labels, for the report only."""
    taken = pseudo >= 0
    return int((~np.isin(hidden[taken], sorted(known))).sum())


def rescore(kept: np.ndarray, hidden: np.ndarray, known: set[int]) -> dict[str, int]:
    """The counts of :func:`offer_unlabeled` for what a strategy finally learned (its
    ``kept_pseudo_labels``, one per offered row in offer order): read from the hidden labels
    by :func:`score` and :func:`unknown_accepted`, for the report only."""
    if kept.shape != hidden.shape:
        from clfusion.core.errors import ClfusionError

        raise ClfusionError(
            f"kept_pseudo_labels must give one label per offered row ({len(hidden)}), "
            f"got shape {kept.shape}"
        )
    accepted, correct = score(kept, hidden)
    unknown = unknown_accepted(kept, hidden, known)
    return {"accepted": accepted, "correct": correct, "unknown": unknown}


def offer_unlabeled(
    strategy: object,
    X: np.ndarray,
    rows: np.ndarray,
    hidden: np.ndarray,
    domain: str,
    batch_size: int,
    known: set[int] | None = None,
) -> dict[str, int]:
    """Give the routed unlabeled ``rows`` to the strategy in batches and count the outcome.

    The strategy receives features only and answers each batch with a pseudo-label per row, -1
    for a rejected row; :func:`score` compares them with the hidden labels afterwards.
    ``known``: the classes learned in the domain so far (this experience's included); with it
    the counts also hold ``unknown``, the accepted rows of any other class (under ``pool``
    the rows of classes still to come are offered too, and must be rejected).
    """
    from clfusion.core.errors import ClfusionError

    accepted = correct = unknown = 0
    for b in range(0, len(rows), batch_size):
        idx = rows[b : b + batch_size]
        pseudo = np.asarray(strategy.partial_fit_unlabeled(X[idx], domain))
        if pseudo.shape != (len(idx),) or not np.issubdtype(pseudo.dtype, np.integer):
            raise ClfusionError(
                f"strategy {getattr(strategy, 'name', '?')!r}: partial_fit_unlabeled must "
                f"return {len(idx)} integer pseudo-labels (-1 = rejected), got "
                f"{pseudo.dtype} array of shape {pseudo.shape}"
            )
        took, right = score(pseudo, hidden[idx])
        accepted += took
        correct += right
        unknown += unknown_accepted(pseudo, hidden[idx], known) if known is not None else 0
    counts = {"offered": int(len(rows)), "accepted": accepted, "correct": correct}
    return {**counts, "unknown": unknown} if known is not None else counts


def _percent(num: float, den: float) -> float:
    return float(100.0 * num / den) if den else float("nan")


def seed_record(config: SSLConfig, names: list[str], per_experience: list[dict]) -> dict:
    """One seed's ``ssl`` entry of results.json: the protocol, per experience what was
    offered, accepted and right, and the totals."""
    offered = sum(e["offered"] for e in per_experience)
    accepted = sum(e["accepted"] for e in per_experience)
    correct = sum(e["correct"] for e in per_experience)
    unknown = (
        {"unknown": sum(e["unknown"] for e in per_experience)}
        if per_experience and all("unknown" in e for e in per_experience)
        else {}
    )
    return {
        **unknown,
        **config.as_dict(names),
        "per_experience": per_experience,
        "offered": offered,
        "accepted": accepted,
        "correct": correct,
        "accepted_percent": _percent(accepted, offered),
        "pseudo_label_accuracy": _percent(correct, accepted),
    }


def summary(per_seed: list[dict]) -> dict:
    """The top-level ``ssl`` entry: mean and std over seeds of the counts and of the
    pseudo-label accuracy (over the seeds that accepted anything), and the accuracy pooled over
    all seeds' accepted rows. ``{"protocol": "none"}`` without SSL."""
    from clfusion.experiment.metrics import mean_std

    records = [r["ssl"] for r in per_seed if "ssl" in r]
    if not records:
        return {"protocol": "none"}
    acc = [r["pseudo_label_accuracy"] for r in records if r["accepted"]]
    first = records[0]
    return {
        "protocol": first["protocol"],
        "labeled": first["labeled"],
        "domains": first["domains"],
        "unlabeled": first.get("unlabeled", "pool"),
        "offered": mean_std([r["offered"] for r in records]),
        "accepted": mean_std([r["accepted"] for r in records]),
        "correct": mean_std([r["correct"] for r in records]),
        **(
            {"unknown": mean_std([r["unknown"] for r in records])}
            if all("unknown" in r for r in records)
            else {}
        ),
        "accepted_percent": mean_std([r["accepted_percent"] for r in records]),
        "pseudo_label_accuracy": (
            mean_std(acc) if acc else {"mean": float("nan"), "std": float("nan")}
        ),
        "pooled_pseudo_label_accuracy": _percent(
            sum(r["correct"] for r in records), sum(r["accepted"] for r in records)
        ),
    }
