"""How sure a comparison is: a paired bootstrap over test rows and seeds.

Each seed of a results.json (schema 3) keeps, per domain, which of its test rows the final
predictions got right (:func:`correct_record`: a bit per row, packed as hex, with the row
count and a digest of the rows' labels). The statistic is the run's *final accuracy*: per
seed the mean over domains of the share of a domain's test rows predicted right, averaged over
seeds (percent; the mean over domains of results.json's ``final``).

One bootstrap replicate draws the seeds with replacement (the training randomness: class
order, and whatever else a seed draws) and, per domain, the test rows with replacement (the
sampling of the test set; one draw for every seed, since every seed is scored on the same
rows), and computes the statistic on the drawn rows of the drawn seeds. :data:`RESAMPLES`
replicates from a generator seeded with :data:`SEED` give the percentile interval
(:data:`LEVEL`). Two runs are compared on the *same* replicates (paired: the same seeds and
rows drawn for both), so what they share (a hard row, an easy seed) cancels; a row of a table
*differs* from the first row when the interval of the difference excludes 0. Runs scored on
other rows (another stream, a strategy that pairs domains into fused observations per seed)
or other seeds cannot be paired: they are drawn independently and said to be unpaired.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

#: bootstrap replicates per interval
RESAMPLES = 2000
#: the interval's coverage
LEVEL = 0.95
#: the bootstrap generator's seed: the same table every time it is made
SEED = 0
#: what a cell says for a run stored before per-row correctness was recorded
NO_INTERVAL = "no interval (re-run)"


def correct_record(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    """``{"n", "bits", "labels"}`` of one domain's final predictions: the row count, a bit
    per test row (1: right; ``numpy.packbits`` order, as hex) and the first 16 hex digits of
    the SHA-256 of the rows' labels (two runs pair only on the same rows)."""
    y_true = np.asarray(y_true, dtype=np.int64)
    right = np.asarray(y_pred).reshape(-1) == y_true
    return {
        "n": int(len(y_true)),
        "bits": np.packbits(right).tobytes().hex(),
        "labels": hashlib.sha256(y_true.tobytes()).hexdigest()[:16],
    }


def decode(record: dict[str, Any]) -> np.ndarray:
    """The boolean per-row correctness of a :func:`correct_record`."""
    raw = np.frombuffer(bytes.fromhex(record["bits"]), dtype=np.uint8)
    return np.unpackbits(raw)[: int(record["n"])].astype(bool)


@dataclass(frozen=True)
class Rows:
    """One run's per-row correctness: per domain ``(seeds, rows)`` booleans, the seeds and
    per seed and domain the rows' label digest (what pairing checks)."""

    seeds: tuple[int, ...]
    correct: dict[str, np.ndarray]
    labels: tuple[tuple[str, ...], ...]

    def statistic(self) -> float:
        """The final accuracy itself (percent), no resampling."""
        per_domain = [c.mean(axis=1) for c in self.correct.values()]
        return float(100.0 * np.mean(per_domain))


def rows_of(result: dict[str, Any]) -> Rows | None:
    """The per-row correctness of a results.json, ``None`` where a seed lacks it (a file
    written before it was recorded) or a domain has seeds with different row counts."""
    seeds = result.get("per_seed") or []
    records = [s.get("correct") for s in seeds]
    domains = list(result.get("domains") or [])
    if not seeds or any(not isinstance(r, dict) or set(domains) - set(r) for r in records):
        return None
    correct = {}
    for d in domains:
        counts = {int(r[d]["n"]) for r in records}
        if len(counts) != 1 or counts == {0}:
            return None
        correct[d] = np.stack([decode(r[d]) for r in records])
    labels = tuple(tuple(r[d]["labels"] for d in domains) for r in records)
    return Rows(tuple(int(s["seed"]) for s in seeds), correct, labels)


def paired(a: Rows, b: Rows) -> bool:
    """Whether two runs were scored on the same seeds, domains and test rows."""
    return (
        a.seeds == b.seeds
        and list(a.correct) == list(b.correct)
        and a.labels == b.labels
        and all(a.correct[d].shape == b.correct[d].shape for d in a.correct)
    )


def _draws(rows: Rows, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """One set of replicates' draws: seed indices ``(RESAMPLES, seeds)`` and per domain the
    times each test row is drawn ``(RESAMPLES, rows)``."""
    n_seeds = len(rows.seeds)
    seeds = rng.integers(0, n_seeds, size=(RESAMPLES, n_seeds))
    weights = {}
    for d, c in rows.correct.items():
        n = c.shape[1]
        weights[d] = rng.multinomial(n, np.full(n, 1.0 / n), size=RESAMPLES)
    return seeds, weights


def _replicates(rows: Rows, draws: tuple[np.ndarray, dict[str, np.ndarray]]) -> np.ndarray:
    """The statistic on each replicate of ``draws`` (percent, ``(RESAMPLES,)``)."""
    seeds, weights = draws
    per_domain = []
    for d, c in rows.correct.items():
        acc = (c.astype(np.float64) @ weights[d].T.astype(np.float64)) / c.shape[1]  # (S, B)
        per_domain.append(np.take_along_axis(acc.T, seeds, axis=1).mean(axis=1))
    return 100.0 * np.mean(per_domain, axis=0)


def _bounds(values: np.ndarray) -> tuple[float, float]:
    tail = 100.0 * (1.0 - LEVEL) / 2.0
    low, high = np.percentile(values, [tail, 100.0 - tail])
    return float(low), float(high)


@dataclass(frozen=True)
class Interval:
    """A statistic (or a difference) and its bootstrap interval, percent."""

    value: float
    low: float
    high: float

    def excludes_zero(self) -> bool:
        return self.low > 0.0 or self.high < 0.0


def interval(rows: Rows) -> Interval:
    """The run's final accuracy and its :data:`LEVEL` interval (module docstring)."""
    rng = np.random.default_rng(SEED)
    return Interval(rows.statistic(), *_bounds(_replicates(rows, _draws(rows, rng))))


@dataclass(frozen=True)
class Difference:
    """``other`` minus ``first`` in final accuracy, its interval and whether the runs could
    be paired."""

    interval: Interval
    paired: bool

    @property
    def differs(self) -> bool:
        """Whether the difference is significant at :data:`LEVEL` (its interval excludes 0)."""
        return self.interval.excludes_zero()


def difference(first: Rows, other: Rows) -> Difference:
    """``other - first`` (module docstring): the same draws for both where they pair,
    independent draws otherwise."""
    rng = np.random.default_rng(SEED)
    together = paired(first, other)
    draws = _draws(first, rng)
    base = _replicates(first, draws)
    mine = _replicates(other, draws if together else _draws(other, rng))
    value = other.statistic() - first.statistic()
    return Difference(Interval(value, *_bounds(mine - base)), together)


def interval_cell(result: dict[str, Any]) -> str:
    """A table cell: ``97.50 [96.11, 98.75]``, or :data:`NO_INTERVAL`."""
    rows = rows_of(result)
    if rows is None:
        return NO_INTERVAL
    found = interval(rows)
    return f"{found.value:.2f} [{found.low:.2f}, {found.high:.2f}]"


def versus_cell(first: dict[str, Any], result: dict[str, Any], is_first: bool) -> str:
    """A table cell: how ``result`` compares with the table's first row, ``differs`` or
    ``same`` at :data:`LEVEL` and the difference's interval; ``(first row)`` for the first
    itself; :data:`NO_INTERVAL` where either lacks per-row correctness."""
    if is_first:
        return "(first row)"
    a, b = rows_of(first), rows_of(result)
    if a is None or b is None:
        return NO_INTERVAL
    found = difference(a, b)
    i = found.interval
    word = "differs" if found.differs else "same"
    how = "" if found.paired else ", unpaired"
    return f"{word}: {i.value:+.2f} [{i.low:+.2f}, {i.high:+.2f}]{how}"


def seed_interval(
    values: list[float], bounds: tuple[float, float] = (0.0, 100.0)
) -> Interval | None:
    """The mean of per-seed values and its :data:`LEVEL` Student's t interval over the seeds,
    cut to ``bounds`` (an accuracy is a percent: a t interval knows no ceiling) (``None``
    with fewer than two seeds). For a number such as A_D, which averages every
    experience's accuracy and keeps no per-row record to resample, the seeds are the
    replicates: with per-seed extractors (the default) they cover the extractor's
    pre-training, the class order and every other random choice of a run, not the test rows."""
    from scipy import stats

    x = np.asarray(values, dtype=np.float64)
    if len(x) < 2:
        return None
    mean = float(x.mean())
    half = float(stats.t.ppf(0.5 + LEVEL / 2.0, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))
    return Interval(mean, max(bounds[0], mean - half), min(bounds[1], mean + half))


def seed_values(result: dict[str, Any], key: str = "A_D") -> list[float]:
    """Each seed's ``key`` where its per-seed record holds a number."""
    found = [s.get(key) for s in result.get("per_seed") or []]
    return [float(v) for v in found if isinstance(v, (int, float))]


def seed_interval_cell(result: dict[str, Any], key: str = "A_D") -> str:
    """A table cell: the seeds' ``key`` (a per-seed number) as ``97.50 [96.11, 98.75]``, or
    ``one seed`` where there is nothing to spread."""
    found = seed_interval(seed_values(result, key))
    if found is None:
        return "one seed"
    return f"{found.value:.2f} [{found.low:.2f}, {found.high:.2f}]"
