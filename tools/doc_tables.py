"""Regenerate the tables of README.md and docs/*.md from stored results files.

A table is never typed by hand: a page holds a marked block

    <!-- results-table: docs/results/av-digits-disjoint rows=exfecam,fecam columns=strategy,A_D -->
    ...generated...
    <!-- /results-table -->

and this script replaces what lies between the markers with ``clfusion bench``'s own
comparison table (:func:`clfusion.experiment.comparison.markdown`) of the results files in the
folder: one row per ``LABEL.json`` (a copy of a run's results.json, validated against the shipped
schema), labelled by the file's stem. ``rows=`` picks and orders the rows (default: every file,
sorted by name); ``columns=`` picks and orders the columns by their header (default: all).
Besides the comparison table's columns, ``columns=`` may name the semi-supervised counts of
``results.json``'s ``ssl`` (:data:`EXTRA`): ``accepted`` (pseudo-labels kept a seed, mean ±
std), ``right%`` (pooled over seeds) and ``unknown`` (accepted rows of classes not learned
yet, a seed); a run without SSL shows ``—``. With ``base=LABEL`` the column ``dA_D`` is each
row's A_D minus that row's (means over seeds), the change a setting makes. The columns
``final_95%_CI`` and ``vs_first`` are the bootstrap's (:mod:`clfusion.experiment.uncertainty`;
a results file stored before per-row correctness was recorded says ``no interval (re-run)``),
and a table that shows them is followed by how they are made; one whose runs used different
extractors or differently prepared data says so under it
(:func:`clfusion.experiment.comparison.measured_line`).

The measurements of ``perf/`` have their own blocks (:data:`PERF`), one per table, between
``<!-- NAME -->`` and ``<!-- /NAME -->``: ``model-table`` (docs/model.md, the unknown-object
table, from ``perf/model-av-digits.json``, ``perf/model-icub-grasp.json`` and
``perf/model-icub-grasp-objects.json``, which ``tools/measure_model.py`` writes) and
``ros-latency-table`` and ``ros-latency-backbone-table`` (docs/ros.md, from
``perf/ros-latency.json`` and ``perf/ros-latency-backbone.json``, which
``perf/ros_latency.py`` writes) and ``extractor-study-table`` (docs/model.md, from
``perf/extractor-study.json``, which ``tools/extractor_study.py`` writes) and
``unknown-score-vision-table`` / ``unknown-score-audio-table`` (docs/model.md, from
``perf/unknown-score-study.json``, which ``tools/unknown_score_study.py`` writes) and
``backbone-cost-table`` (docs/backbone.md, from ``perf/backbone-cost.json``, which
``tools/backbone_study.py cost`` writes). Every table is
written by
:func:`clfusion.experiment.comparison.markdown_rows`.

    python tools/doc_tables.py            # rewrite the blocks in place
    python tools/doc_tables.py --check    # exit 1 naming every block that is out of date

tests/test_doc_tables.py runs the check, so a results file and its table cannot drift apart.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from clfusion.core.formatting import mean_std
from clfusion.experiment import comparison, results

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(
    r"(?P<open><!-- results-table: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)"
    r"(?P<close><!-- /results-table -->)",
    re.S,
)


def _options(spec: str) -> tuple[str, dict[str, list[str]]]:
    """The folder and the ``key=a,b`` options of a block's marker."""
    folder, *rest = spec.split()
    options = {}
    for item in rest:
        key, sep, value = item.partition("=")
        if not sep or key not in ("rows", "columns", "base"):
            raise ValueError(
                f"results-table option {item!r}: expected rows=..., columns=... or base=..."
            )
        options[key] = [v for v in value.split(",") if v]
    return folder, options


def _ssl_count(name: str):
    """A cell of ``ssl[name]`` (mean ± std over seeds), ``—`` without it."""

    def cell(result: dict) -> str:
        value = result.get("ssl", {}).get(name)
        return mean_std(value, count=True) if isinstance(value, dict) else "—"

    return cell


def _ssl_right(result: dict) -> str:
    ssl = result.get("ssl", {})
    value = ssl.get("pooled_pseudo_label_accuracy")
    return (
        "—" if value is None or ssl.get("protocol") == "none" or value != value else f"{value:.1f}"
    )


#: the columns a block may ask for beyond the comparison table's, and how each cell is made
EXTRA = {
    "accepted": _ssl_count("accepted"),
    "right%": _ssl_right,
    "unknown": _ssl_count("unknown"),
}


def _select(header: list[str], body: list[list[str]], columns: list[str] | None) -> str:
    """The markdown of the chosen columns, in the chosen order (a marker names a header with
    spaces by ``_`` in their place: ``final_vision`` for ``final vision``)."""
    if columns:
        names = [h.replace(" ", "_") for h in header]
        missing = [c for c in columns if c.replace(" ", "_") not in names]
        if missing:
            raise ValueError(f"no column {missing} in a table with columns {header}")
        index = [names.index(c.replace(" ", "_")) for c in columns]
        header = [header[i] for i in index]
        body = [[row[i] for i in index] for row in body]
    return comparison.markdown_rows(header, body)


def render(spec: str, root: Path = ROOT) -> str:
    """The table a block's marker asks for, from the results files it names."""
    folder, options = _options(spec)
    files = {p.stem: p for p in sorted((root / folder).glob("*.json"))}
    if not files:
        raise ValueError(f"{folder}: no results files (*.json)")
    labels = options.get("rows") or list(files)
    unknown = [label for label in labels if label not in files]
    if unknown:
        raise ValueError(f"{folder}: no results file for rows {unknown}")
    runs = [results.validate(files[label]) for label in labels]
    header, body = comparison.rows(runs, labels)
    extra = [c for c in options.get("columns") or [] if c in EXTRA and c not in header]
    header = header + extra
    body = [cells + [EXTRA[c](run) for c in extra] for cells, run in zip(body, runs, strict=True)]
    if "dA_D" in (options.get("columns") or []):
        base = (options.get("base") or [""])[0]
        if base not in files:
            raise ValueError(f"{folder}: column dA_D needs base=LABEL of a stored row")
        ref = results.validate(files[base])["A_D"]["mean"]
        header = header + ["dA_D"]
        body = [
            cells + [f"{run['A_D']['mean'] - ref:+.2f}"]
            for cells, run in zip(body, runs, strict=True)
        ]
    shown = options.get("columns") or header
    intervals = any(c.replace("_", " ") in (comparison.INTERVAL, comparison.VERSUS) for c in shown)
    return _select(header, body, options.get("columns")) + comparison.footer(runs, intervals)


#: the perf results of the model table, by file name ``perf/model-NAME.json``;
#: ``icub-grasp-objects`` holds out two other objects (``--unknown-classes book,med_coke``),
#: the held-out check for icub-grasp
MODEL_SOURCES = ("av-digits", "icub-grasp", "icub-grasp-objects")
MODEL_HEADER = [
    "benchmark, rows", "domain", "accuracy known", "AUROC (p-value)", "AUROC (best score)",
    "known rows flagged", "never-seen rows flagged", "rows known / never-seen", "p-value scale",
]  # fmt: skip


def _pct(value: float | None) -> str:
    return "" if value is None else f"{100.0 * value:.1f}%"


def _auc(value: float | None) -> str:
    return "" if value is None else f"{value:.3f}"


def _model_cells(where: str, domain: str, entry: dict) -> list[str]:
    """One row of the model table: a domain's (or the fused) unknown-object measurement."""
    acc = entry.get("accuracy_known")
    return [
        where, domain, "" if acc is None else f"{acc:.1f}%", _auc(entry["auroc"]),
        _auc(entry.get("auroc_best_score")), _pct(entry["unknown_rate_known"]),
        _pct(entry["unknown_rate_unknown"]), f"{entry['known_rows']} / {entry['unknown_rows']}",
        _scale(entry),
    ]  # fmt: skip


def _scale(entry: dict) -> str:
    """The domain's chosen p-value scale and its class-held-out AUROCs (class / pooled)."""
    evidence = entry.get("scale_evidence")
    if not entry.get("scale"):
        return ""
    if not evidence:
        return entry["scale"]
    return f"{entry['scale']} ({evidence[0]:.3f} / {evidence[1]:.3f})"


def model_table(root: Path = ROOT) -> str:
    """docs/model.md's unknown-object table, from ``perf/model-*.json``."""
    body = []
    for name in MODEL_SOURCES:
        result = json.loads((root / "perf" / f"model-{name}.json").read_text())
        where = (
            f"{result['benchmark']} test rows (never seen: {', '.join(result['unknown_classes'])})"
        )
        body += [_model_cells(where, d, entry) for d, entry in result["domains"].items()]
        body.append(_model_cells(where, "**fused**", result["fused"]))
        held = result.get("held_out")
        if held:
            where = f"{name} real rows outside the repository (never seen: same)"
            body += [_model_cells(where, d, entry) for d, entry in held["domains"].items()]
            body.append(_model_cells(where, "**fused**", held["fused"]))
            pre = ", ".join(result["pretrain_only_classes"])
            where = f"{name} outside, pre-training-only classes ({pre})"
            body += [
                _model_cells(where, d, entry["pretrain_only"])
                for d, entry in held["domains"].items()
            ]
    return comparison.markdown_rows(MODEL_HEADER, body, rule=" --- ")


ROS_HEADER = [
    "load (1 min, before / after)", "windows replayed / predicted", "sent / received (dropped)",
    "latency at the listener, median / p99", "node's `latency_ms`, median / p99",
    "of which waiting for frames in flight, median", "the close without ROS: everything "
    "extracted at the close / the series at the close / frames and series extracted ahead",
]  # fmt: skip


#: the baseline's closes without ROS, in the table's order (files before the series was
#: extracted ahead have no ``series_at_close_ms``)
CLOSES = ("at_close_ms", "series_at_close_ms", "incremental_ms")


def _ms(value: float) -> str:
    """A stored time in milliseconds as the file holds it (rounded to 0.01 ms)."""
    return repr(round(float(value), 2))


def ros_latency_table(root: Path = ROOT, name: str = "ros-latency.json") -> str:
    """docs/ros.md's latency table, from ``perf/ros-latency.json`` (one run, one row)."""
    run = json.loads((root / "perf" / name).read_text())
    load = run["load_average_1_5_15"]
    streams = ", ".join(
        f"{d} {sent:,} / {run['received'][d]:,} ({run['dropped'][d]:,})"
        for d, sent in run["sent"].items()
    )
    listener, node, base = run["latency_listener_ms"], run["latency_node_ms"], run["baseline"]
    row = [
        f"{load['before'][0]:.2f} / {load['after'][0]:.2f}",
        f"{run['windows_replayed']} / {run['windows_predicted']}",
        streams,
        f"{_ms(listener['median'])} / {_ms(listener['p99'])} ms",
        f"{_ms(node['median'])} / {_ms(node['p99'])} ms",
        f"{_ms(run['waited_node_ms']['median'])} ms" if "waited_node_ms" in run else "",
        " / ".join(_ms(base[k]) for k in CLOSES if k in base) + " ms",
    ]
    return comparison.markdown_rows(ROS_HEADER, [row], rule=" --- ")


#: the pre-training objectives of ``tools/extractor_study.py``, as the study table names them
OBJECTIVES = {
    "ce": "cross-entropy (the library's before the study)",
    "ce_rotation": "cross-entropy + rotation head",
    "ce_augment": "cross-entropy, augmentation, label smoothing 0.1",
    "ce_augment_rotation": "cross-entropy, augmentation + rotation head",
    "supcon": "supervised contrastive (2 augmented views)",
    "library": "**the library's now** (its own random draws)",
    "ce_flip": "cross-entropy + flip head",
    "ce_augment_flip": "cross-entropy, augmentation + flip head",
    "ce_augment_reverse": "cross-entropy, augmentation + time-reversal head",
    "ce_augment_warp": "cross-entropy, augmentation + time/mel warp",
    "ce_augment_warp_flip": "cross-entropy, augmentation + warp + flip head",
}
STUDY_HEADER = [
    "pre-training objective (3 digits)", "epochs", "accuracy known", "AUROC (best score)",
    "range over seeds", "AUROC, rows outside the repository", "class-held-out AUROC",
    "pre-training s",
]  # fmt: skip


def _study_row(key: str, run: dict) -> list[str]:
    """One candidate of a study: its objective, epochs and means over seeds (the outside
    rows' known-row flag rate beside their AUROC, where the study measured it)."""
    low, high = run["auroc_best_score_range"]
    name = key.split("-")[0]
    label = OBJECTIVES.get(name, name)
    seeds = ", ".join(str(r["seed"]) for r in run["per_seed"])
    outside = _auc(run.get("outside_auroc_best_score"))
    if run.get("outside_unknown_rate_known") is not None:
        outside += f" ({_pct(run['outside_unknown_rate_known'])} of known flagged)"
    return [
        label, str(run["epochs"]), f"{run['accuracy_known']:.1f}%",
        _auc(run["auroc_best_score"]),
        f"{_auc(low)}-{_auc(high)} (seeds {seeds})",
        outside, _auc(run["class_held_out_auroc_pooled"]), f"{run['pretrain_seconds']:.1f}",
    ]  # fmt: skip


def extractor_study_table(root: Path = ROOT, name: str = "extractor-study.json") -> str:
    """docs/model.md's study of an extractor's pre-training objective, from ``perf/NAME``
    (``tools/extractor_study.py``; means over its seeds)."""
    runs = json.loads((root / "perf" / name).read_text())
    body = [_study_row(key, run) for key, run in runs.items()]
    return comparison.markdown_rows(STUDY_HEADER, body, rule=" --- ")


def audio_study_table(root: Path = ROOT) -> str:
    """The same study of the audio extractor (``perf/extractor-study-audio.json``)."""
    return extractor_study_table(root, "extractor-study-audio.json")


#: the unknown scores of ``tools/unknown_score_study.py``, as its table names them
SCORES = {
    "exfecam": "exfecam's own best class score",
    "sum-z": "exfecam per block, standardised and summed",
    "exfecam-l2": "exfecam on L2-normalised features",
    "tied-l2": "one covariance shared by the classes, L2-normalised",
}
SCORE_HEADER = [
    "unknown score", "blocks", "accuracy known", "AUROC (best score)", "range over seeds",
    "AUROC, rows outside the repository", "class-held-out AUROC",
]  # fmt: skip


def _score_row(name: str, run: dict, library_blocks: int) -> list[str]:
    """One candidate of the score study: means over seeds, the range of the test AUROC."""
    kind, _, k = name.rpartition("-k")
    blocks = f"last {k}" + (" (the library's)" if kind == "exfecam" and k == str(library_blocks)
                            else "")  # fmt: skip
    low, high = run["auroc_best_score_range"]
    seeds = ", ".join(str(r["seed"]) for r in run["per_seed"])
    return [
        SCORES[kind], blocks, f"{run['accuracy_known']:.1f}%", _auc(run["auroc_best_score"]),
        f"{_auc(low)}-{_auc(high)} (seeds {seeds})", _auc(run.get("outside_auroc_best_score")),
        _auc(run["class_held_out_auroc"]),
    ]  # fmt: skip


def score_study_table(root: Path = ROOT, domain: str = "vision") -> str:
    """docs/model.md's study of the unknown score on one domain's features, from
    ``perf/unknown-score-study.json`` (``tools/unknown_score_study.py``; means over seeds)."""
    study = json.loads((root / "perf" / "unknown-score-study.json").read_text())
    runs = study["domains"][domain]
    body = [_score_row(name, run, study["library_blocks"]) for name, run in runs.items()]
    return comparison.markdown_rows(SCORE_HEADER, body, rule=" --- ")


def audio_score_table(root: Path = ROOT) -> str:
    """The score study on the audio domain's features."""
    return score_study_table(root, "audio")


BACKBONE_HEADER = [
    "extractor", "input side", "prepare, median", "features (last 2 blocks), median / p95",
    "frame, wall clock, median / p95", "frame, CPU time, median / p95",
    "keeps up with 20 Hz on one core",
]  # fmt: skip
#: how ``perf/backbone-cost.json`` labels each extractor
EXTRACTORS = {
    "cnn": "from-scratch CNN (`vision`)",
    "lite0": "EfficientNet-Lite0 (`vision-backbone`)",
}


def _spread(entry: dict) -> str:
    return f"{entry['median']:.1f} / {entry['p95']:.1f} ms"


def backbone_cost_table(root: Path = ROOT) -> str:
    """docs/backbone.md's per-frame cost, from ``perf/backbone-cost.json``
    (``tools/backbone_study.py cost``), with the load the machine was under."""
    run = json.loads((root / "perf" / "backbone-cost.json").read_text())
    body = [
        [
            EXTRACTORS[label.split("-")[0]], f"{row['side']}x{row['side']}",
            f"{row['prepare']['median']:.1f} ms", _spread(row["features"]),
            _spread(row["frame"]), _spread(row["frame_cpu"]),
            "yes" if row["keeps_up_20hz"] else "no",
        ]
        for label, row in run["extractors"].items()
    ]  # fmt: skip
    load = run["load_average_1_5_15"]
    note = (
        f"\n{run['frames']} frames each at {run['threads']} thread on {run['cpu']}, torch "
        f"{run['torch']}, load average {load[0]:.2f} (1 min) on the shared machine. Keeping up: "
        f"the frame's CPU time, 95th percentile, within {run['frame_budget_ms']:g} ms.\n"
    )
    return comparison.markdown_rows(BACKBONE_HEADER, body, rule=" --- ") + note


#: the blocks of perf tables: ``<!-- NAME -->`` ... ``<!-- /NAME -->``, and their writers
PERF = {
    "model-table": model_table,
    "ros-latency-table": ros_latency_table,
    "ros-latency-backbone-table": lambda root=ROOT: ros_latency_table(
        root, "ros-latency-backbone.json"
    ),
    "extractor-study-table": extractor_study_table,
    "extractor-study-audio-table": audio_study_table,
    "unknown-score-vision-table": score_study_table,
    "unknown-score-audio-table": audio_score_table,
    "backbone-cost-table": backbone_cost_table,
}
PERF_BLOCK = re.compile(
    r"(?P<open><!-- (?P<name>" + "|".join(map(re.escape, PERF)) + r") -->\n)(?P<body>.*?)"
    r"(?P<close><!-- /(?P=name) -->)",
    re.S,
)


def regenerate(text: str, root: Path = ROOT) -> str:
    """``text`` with every marked block's body replaced by its rendered table."""
    text = BLOCK.sub(lambda m: m["open"] + render(m["spec"], root) + m["close"], text)
    return PERF_BLOCK.sub(lambda m: m["open"] + PERF[m["name"]](root) + m["close"], text)


def pages(root: Path = ROOT) -> list[Path]:
    """The pages that may hold results tables."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def main(argv: list[str] | None = None, root: Path = ROOT) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--check", action="store_true", help="only say which blocks are stale")
    args = parser.parse_args(argv)
    stale = []
    for page in pages(root):
        text = page.read_text(encoding="utf-8")
        try:
            new = regenerate(text, root)
        except (ValueError, OSError) as err:
            print(f"{page.relative_to(root)}: {err}", file=sys.stderr)
            return 1
        except KeyError as err:  # a perf file without a value its table shows
            print(f"{page.relative_to(root)}: a stored file has no {err}", file=sys.stderr)
            return 1
        if new != text:
            stale.append(page)
            if not args.check:
                page.write_text(new, encoding="utf-8")
    for page in stale:
        verb = "is out of date" if args.check else "rewritten"
        print(f"{page.relative_to(root)}: {verb}", file=sys.stderr if args.check else sys.stdout)
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
