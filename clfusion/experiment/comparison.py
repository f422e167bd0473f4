"""Several runs on one benchmark: what ``bench`` runs, and the paper-style comparison table.

:func:`plan_runs` turns ``--strategy all`` / a comma-separated list / ``--ablate-layers`` into
the list of runs. The table (rows: runs, columns: the metrics) is printed and written as
``comparison.md`` by ``clfusion bench`` and as part of ``report.md`` by ``clfusion report``,
so both show the same numbers the same way (:func:`clfusion.core.formatting.mean_std`):
mean ± std over seeds, in percent, memory in MB, stream seconds per seed; and each run's final
accuracy with its 95% interval and whether it differs from the first row's, by a paired
bootstrap over test rows and seeds (:mod:`clfusion.experiment.uncertainty`). :func:`measured_line`
says when the runs compared used different extractors or differently prepared data.
"""

from __future__ import annotations

from typing import Any

from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.core.formatting import mean_std
from clfusion.experiment import uncertainty


def strategy_names(spec: str) -> list[str]:
    """``all``, one name or a comma-separated list, each checked against the registry.
    ``all`` is every listed strategy whose packages are installed (:func:`skipped_by_all`
    names the others), each class once: the bare-named ones and those reachable only as
    ``DISTRIBUTION:NAME`` (a clash's other side)."""
    installed = registry.strategies()
    if spec.strip() == "all":
        usable = [n for n, cls in installed.items() if registry.install_hint(cls) is None]
        if not usable:
            raise UsageError("no strategies are installed")
        return usable
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise UsageError("--strategy needs a name, a comma-separated list or 'all'")
    chosen: dict[type, str] = {}
    for name in names:  # fecam,clfusion:fecam is one class: run once
        chosen.setdefault(registry.lookup("strategies", name), name)
    return list(chosen.values())


def skipped_by_all() -> str | None:
    """The line ``bench --strategy all`` prints for the strategies it leaves out because a
    package they need is missing, with the extra that adds them; ``None`` where none is."""
    missing: dict[str, list[str]] = {}
    for name, cls in registry.strategies().items():
        hint = registry.install_hint(cls)
        if hint is not None:
            missing.setdefault(hint, []).append(name)
    if not missing:
        return None
    parts = [f"{', '.join(names)} ({hint})" for hint, names in missing.items()]
    return f"--strategy all skips what is not installed: {'; '.join(parts)}"


def folder_label(name: str) -> str:
    """A run's label, also its folder's name: the strategy's name, ``mydist-fecam`` for the
    qualified ``mydist:fecam`` (a colon is not allowed in a file name everywhere)."""
    return name.replace(":", "-")


def ablation_values(text: str | None) -> list[int] | None:
    """``--ablate-layers 1,2,3`` as a list of distinct layer counts (``None``: no ablation)."""
    if text is None:
        return None
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--ablate-layers takes integers like 1,2,3, got {text!r}") from None
    if not values or min(values) < 1:
        raise UsageError(f"--ablate-layers takes integers >= 1, got {text!r}")
    return list(dict.fromkeys(values))


def plan_runs(
    spec: str, ablate_layers: str | None, given: dict[str, Any]
) -> list[tuple[str, type, dict, dict | None]]:
    """What ``bench`` runs: (label, strategy class, parameters, ablation) per run, from
    ``--strategy``, ``--ablate-layers`` and the ``--param`` values. Parameters are checked
    here, before any work. With several strategies a ``--param`` goes to every strategy that
    has it (and must fit at least one)."""
    names = strategy_names(spec)
    ablate = ablation_values(ablate_layers)
    classes = {n: registry.lookup("strategies", n) for n in names}
    if len(names) > 1:
        for pname in given:
            if not any(pname in cls.param_names() for cls in classes.values()):
                raise UsageError(f"no strategy of {', '.join(names)} has a parameter {pname!r}")
    jobs = []
    for name, cls in classes.items():
        params = (
            given if len(names) == 1 else {k: v for k, v in given.items() if k in cls.param_names()}
        )
        label = folder_label(name)
        if ablate is None:
            jobs.append((label, cls, params, None))
            continue
        if "layers" not in cls.param_names():
            raise UsageError(f"--ablate-layers: strategy {name!r} has no parameter 'layers'")
        if "layers" in params:
            raise UsageError("--ablate-layers sets 'layers'; do not also pass --param layers=")
        for k in ablate:
            jobs.append(
                (f"{label}-k{k}", cls, {**params, "layers": k}, {"param": "layers", "value": k})
            )
    for _, cls, params, _ in jobs:
        cls.from_params(params)  # reject bad parameters before any work
    return jobs


def pretrain_line(result: dict[str, Any]) -> str:
    """How the run's extractors were pre-trained, in one line of the table."""
    classes = ", ".join(result.get("pretrain_classes") or [])
    held = f"classes {classes} pre-train only" if classes else "no class held out"
    overlap = (
        "pre-training shares classes with the stream"
        if result.get("pretrain_overlap")
        else "no stream class was pre-trained on"
    )
    return f"{result.get('pretrain_protocol')} ({held}; {overlap})"


def domains_of(results: list[dict[str, Any]]) -> list[str]:
    """Every domain of the runs, in the order they first appear."""
    return list(dict.fromkeys(d for r in results for d in r.get("domains", [])))


def rows(results: list[dict[str, Any]], labels: list[str]) -> tuple[list[str], list[list[str]]]:
    """Header and one row of cells per run."""
    doms = domains_of(results)
    header = (
        ["strategy"]
        + [f"A_T {d}" for d in doms]
        + ["A_D", AD_INTERVAL]
        + [f"final {d}" for d in doms]
        + ["fused", "forgetting", "BWT", "rehearsal", "memory MB", "s/seed"]
        + [INTERVAL, VERSUS]
    )
    out = []
    for i, (label, r) in enumerate(zip(labels, results, strict=True)):
        cells = [label]
        cells += [mean_std(r.get("A_T", {}).get(d)) for d in doms]
        cells.append(mean_std(r.get("A_D")))
        cells.append(uncertainty.seed_interval_cell(r, "A_D"))
        cells += [mean_std(r.get("final", {}).get(d)) for d in doms]
        cells.append(mean_std(r.get("fused")))
        cells.append(mean_std(r.get("forgetting")))
        cells.append(mean_std(bwt_of(r)))
        cells.append(rehearsal_cell(r))
        cells.append(f"{r.get('memory_bytes', 0) / 1e6:.3f}")
        cells.append(mean_std(r.get("seconds")))
        cells.append(uncertainty.interval_cell(r))
        cells.append(uncertainty.versus_cell(results[0], r, i == 0))
        out.append(cells)
    return header, out


#: the columns of the bootstrap (:mod:`clfusion.experiment.uncertainty`): the final accuracy
#: (mean over domains) with its 95% interval, and the difference from the first row
INTERVAL = "final 95% CI"
#: A_D's 95% interval over seeds (Student's t: A_D has no per-row record to resample)
AD_INTERVAL = "A_D 95% CI"
VERSUS = "vs first"
#: how the two columns are computed, in one line under every table that shows them
INTERVAL_NOTE = (
    f"{INTERVAL}: final accuracy (mean over domains and seeds) and its 95% interval; "
    f"{VERSUS}: the difference from the first row, *differs* where its 95% interval excludes "
    "0 (paired bootstrap over test rows and seeds, docs/results.md); "
    f"{AD_INTERVAL}: Student's t interval over the seeds' A_D, cut to 0-100"
)


def measured_line(results: list[dict[str, Any]]) -> str | None:
    """One line when the runs compared used different extractors (weight digests, else
    extractor cache keys for files before digests were recorded) or differently prepared
    data (digests of the prepared inputs), naming the domains; ``None`` when they agree or
    nothing says otherwise."""
    parts = []
    for what, found in (
        ("different extractors", _differing(results, "extractors")),
        ("differently prepared data", _differing(results, "data")),
    ):
        if found:
            parts.append(f"{what} ({', '.join(f'{d}: {n} of them' for d, n in found.items())})")
    if not parts:
        return None
    return "note: the runs compared used " + " and ".join(parts) + "; their gaps mix both"


def _extractor_of(result: dict[str, Any], domain: str) -> tuple[str | None, str | None]:
    """The run's extractor of ``domain``: its weight digest and its cache key (either
    ``None`` where not recorded)."""
    prov = result.get("provenance") or {}
    digest = _hashable((prov.get("extractors") or {}).get(domain))
    return digest, _hashable((prov.get("extractor_cache") or {}).get(domain))


def _hashable(value: Any) -> Any:
    """A per-seed list of digests or keys (schema 4) as a tuple, so runs compare by it."""
    return tuple(value) if isinstance(value, list) else value


def _extractors_differ(results: list[dict[str, Any]], domain: str) -> int:
    """How many extractors of ``domain`` the runs used: by weight digest where every run
    recorded one, else by cache key (files before digests were recorded); 0 when they do not
    say."""
    found = [_extractor_of(r, domain) for r in results]
    digests = {d for d, _ in found}
    if None not in digests:
        return len(digests)
    keys = {k for _, k in found if k is not None}
    return len(keys)


def _prepared_of(result: dict[str, Any], domain: str) -> str | None:
    entry = ((result.get("provenance") or {}).get("data") or {}).get(domain) or {}
    return entry.get("prepared")


def _differing(results: list[dict[str, Any]], what: str) -> dict[str, int]:
    """Per domain where the runs used more than one extractor (``what="extractors"``) or
    prepared inputs (``"data"``, over the runs that recorded them): how many."""
    out = {}
    for d in domains_of(results):
        if what == "extractors":
            count = _extractors_differ(results, d)
        else:
            count = len({v for r in results if (v := _prepared_of(r, d)) is not None})
        if count > 1:
            out[d] = count
    return out


def bwt_of(result: dict[str, Any]) -> dict[str, Any] | None:
    """Backward transfer over seeds: the ``bwt`` metric's value where results.json has it
    (schema 2), else computed the same way from each seed's stored accuracy matrix and plan
    (a schema-1 file): per domain over its own experiences, averaged over domains
    (:func:`clfusion.experiment.metrics.backward_transfer_by_domain`, on the same
    :func:`~clfusion.experiment.metrics.domain_blocks` as the metric)."""
    import numpy as np

    from clfusion.experiment import metrics

    stored = (result.get("metrics") or {}).get("bwt")
    if stored is not None:
        return stored.get("value")
    values = []
    for seed in result.get("per_seed", []):
        R = np.array([[np.nan if v is None else v for v in row] for row in seed["matrix"]])
        domains = [e["domain"] for e in seed["plan"]][: len(R)]
        per = metrics.backward_transfer_by_domain(R, domains)
        values.append(metrics.finite_mean(np.array(list(per.values()))))
    defined = [v for v in values if np.isfinite(v)]
    return metrics.mean_std(defined) if defined else None


def rehearsal_cell(result: dict[str, Any]) -> str:
    """``none`` for a rehearsal-free run, else the rows its buffer keeps; ``—`` for a file
    written before ``rehearsal_buffer`` was recorded (unknown, not rehearsal-free)."""
    if "rehearsal_buffer" not in result:
        return "—"
    rows = result["rehearsal_buffer"]
    return "none" if rows is None else f"{int(rows)} rows"


def markdown(results: list[dict[str, Any]], labels: list[str]) -> str:
    """The table as GitHub markdown, then how its intervals are made and, where the runs
    used different extractors or data, :func:`measured_line`."""
    return markdown_rows(*rows(results, labels)) + footer(results)


def footer(results: list[dict[str, Any]], intervals: bool = True) -> str:
    """The lines under a table: :data:`INTERVAL_NOTE` (when it shows the intervals) and
    :func:`measured_line` (when it has something to say), each its own paragraph."""
    found = [measured_line(results), one_extractor_line(results)]
    lines = ([INTERVAL_NOTE] if intervals else []) + [line for line in found if line]
    return "".join(f"\n{line}\n" for line in lines)


def one_extractor_line(results: list[dict[str, Any]]) -> str | None:
    """One line when some runs of several seeds pre-trained one extractor for all of them
    (``--one-extractor``, or a file stored before seeds drew their own: schema 3 and older):
    their spread over seeds leaves out the extractor's draw, which on av-digits moved exFeCAM
    more than the class order (docs/results.md, "Seeds and extractors")."""
    count = sum(1 for r in results if _one_extractor_of_several(r))
    if not count:
        return None
    return (
        f"note: {count} of these {len(results)} runs pre-trained one extractor for all their "
        "seeds (--one-extractor, or stored before each seed drew its own); their ± and "
        "intervals leave the extractor's draw out"
    )


def _one_extractor_of_several(result: dict[str, Any]) -> bool:
    """Whether a run of two seeds or more with a trained extractor drew only one."""
    digests = (result.get("provenance") or {}).get("extractors") or {}
    trained = any(v is not None for v in digests.values())
    several = len(result.get("seeds") or []) > 1
    return trained and several and result.get("extractor_draws", "one") == "one"


def markdown_rows(header: list[str], body: list[list[str]], rule: str = "---") -> str:
    """A GitHub markdown table of ``header`` and the rows of cells ``body``; ``rule`` is each
    cell of the line under the header (``" --- "`` for ``| --- | --- |``). The one writer of
    markdown tables: the comparison's and every generated table of the docs
    (``tools/doc_tables.py``)."""
    lines = ["| " + " | ".join(header) + " |", "|" + f"{rule}|" * len(header)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def text(results: list[dict[str, Any]], labels: list[str]) -> str:
    """The table aligned for a terminal."""
    header, body = rows(results, labels)
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row) for row in [header, *body]) + "\n" + footer(results)


def csv_text(results: list[dict[str, Any]], labels: list[str]) -> str:
    """The comparison as CSV, numbers rather than ``mean ± std`` text (empty where a run has
    no value): one row per run, ``<metric>_mean`` and ``<metric>_std`` columns."""
    import csv
    import io

    doms = domains_of(results)
    metrics = [("A_D", lambda r: r.get("A_D"))]
    metrics += [(f"A_T_{d}", lambda r, d=d: r.get("A_T", {}).get(d)) for d in doms]
    metrics += [(f"final_{d}", lambda r, d=d: r.get("final", {}).get(d)) for d in doms]
    metrics += [(k, lambda r, k=k: r.get(k)) for k in ("fused", "forgetting", "seconds")]
    header = ["benchmark", "run", "strategy", "seeds"]
    header += [f"{name}_{part}" for name, _ in metrics for part in ("mean", "std")]
    header += ["memory_bytes", *BOOTSTRAP_COLUMNS, "A_D_ci_low", "A_D_ci_high"]
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(header)
    for i, (label, r) in enumerate(zip(labels, results, strict=True)):
        row = [r.get("benchmark"), label, r.get("strategy"), len(r.get("seeds", []))]
        for _, get in metrics:
            ms = get(r) or {}
            row += [_number(ms.get("mean")), _number(ms.get("std"))]
        ad = uncertainty.seed_interval(uncertainty.seed_values(r, "A_D"))
        bounds = [_number(ad.low), _number(ad.high)] if ad is not None else ["", ""]
        writer.writerow(
            [*row, r.get("memory_bytes", ""), *_bootstrap_cells(results[0], r, i), *bounds]
        )
    return text.getvalue()


#: the CSV's bootstrap columns (:mod:`clfusion.experiment.uncertainty`; empty without per-row
#: correctness): the final accuracy's interval, the difference from the first row, its
#: interval, whether it differs at 95% and whether the two could be paired
BOOTSTRAP_COLUMNS = (
    "final_ci_value", "final_ci_low", "final_ci_high", "vs_first_value", "vs_first_low",
    "vs_first_high", "vs_first_differs", "vs_first_paired",
)  # fmt: skip


def _bootstrap_cells(first: dict[str, Any], result: dict[str, Any], index: int) -> list[str]:
    rows, base = uncertainty.rows_of(result), uncertainty.rows_of(first)
    if rows is None:
        return [""] * len(BOOTSTRAP_COLUMNS)
    found = uncertainty.interval(rows)
    cells = [_number(found.value), _number(found.low), _number(found.high)]
    if index == 0 or base is None:
        return cells + [""] * 5
    diff = uncertainty.difference(base, rows)
    i = diff.interval
    return cells + [_number(i.value), _number(i.low), _number(i.high), str(diff.differs),
                    str(diff.paired)]  # fmt: skip


def _number(value: Any) -> str:
    """A CSV cell: empty for a missing or NaN value."""
    return "" if value is None or value != value else repr(float(value))
