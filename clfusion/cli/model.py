"""``clfusion fit``, ``predict``, ``learn`` and ``merge``: the commands over a saved model
(:mod:`clfusion.model.model`)."""

from __future__ import annotations

import argparse
import csv
import io
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from clfusion.core.errors import UsageError
from clfusion.core.files import atomic_write
from clfusion.model.reading import UNKNOWN_QUANTILE

COMMANDS = ("fit", "predict", "learn", "merge")
PREDICT_OUT = "CSV file (default or '-': stdout; a device or FIFO is written into, not replaced)"


def add_commands(sub: Any, param_type: Any) -> None:
    """The four subcommands on ``sub`` (the main parser's subparsers)."""
    _fit_parser(sub, param_type)
    _other_parsers(sub)


def _fit_parser(sub: Any, param_type: Any) -> None:
    """``fit`` and its options: what to learn from, how, and where the model goes."""
    from clfusion.cli.parsing import add_config_option, add_param_options
    from clfusion.experiment.stream import PRETRAIN_PROTOCOLS

    fit = sub.add_parser("fit", help="pre-train and learn a model a robot can use")
    fit.add_argument("--strategy", default=None, help="a registered strategy (or in --config)")
    add_config_option(fit)
    fit.add_argument("--benchmark", default=None, help="a registered benchmark")
    fit.add_argument("--data", type=Path, default=None, help="a manifest folder or .npz file")
    add_param_options(fit, param_type, "N=V")
    fit.add_argument(
        "--pretrain",
        choices=PRETRAIN_PROTOCOLS,
        default="shared",
        help="pre-training protocol (default shared: the extractors pre-train on a share of "
        "every class's rows and every label is learned; disjoint, bench's protocol for "
        "measuring a method, is refused where it would draw labels to pre-train only)",
    )
    fit.add_argument(
        "--base",
        type=Path,
        default=None,
        metavar="MODEL",
        help="fit on this model's extractors and preprocessing (nothing pre-trained again; "
        "strategy and parameters the base's unless given): models fitted on one base merge",
    )
    fit.add_argument("--out", type=Path, required=True, help="the model folder to write")
    fit.add_argument(
        "--unknown-quantile",
        type=float,
        default=UNKNOWN_QUANTILE,
        help="share of each class's held-out training rows not flagged unknown (default "
        f"{UNKNOWN_QUANTILE}; lower flags more rows, of known classes too)",
    )
    fit.add_argument(
        "--resume",
        action="store_true",
        help="continue a fit of --out that was killed, from its last learned domain (same "
        "arguments; a checkpoint .OUT.checkpoint beside --out is written after each domain)",
    )
    fit.add_argument(
        "--force", action="store_true", help="replace --out where a model bundle is there already"
    )
    fit.add_argument("--quiet", action="store_true", help="no progress bars")


def _other_parsers(sub: Any) -> None:
    """``predict``, ``learn`` and ``merge``: the commands over saved models."""
    predict = sub.add_parser("predict", help="classify the files of a manifest folder")
    predict.add_argument("--model", type=Path, required=True)
    predict.add_argument(
        "--data",
        type=Path,
        required=True,
        help="a manifest folder or .npz file, as fit takes (or, with --domain, a folder of files)",
    )
    predict.add_argument(
        "--domain",
        default=None,
        help="DATA holds no manifest: predict every file of this domain's modality in it",
    )
    predict.add_argument("--out", type=Path, default=None, help=PREDICT_OUT)
    _budget(predict)
    learn = sub.add_parser(
        "learn", help="continue learning a saved model (new rows, classes or domains)"
    )
    learn.add_argument("--model", type=Path, required=True)
    learn.add_argument("--data", type=Path, required=True, help="a manifest folder")
    learn.add_argument("--out", type=Path, default=None, help="model folder (default --model)")
    learn.add_argument("--quiet", action="store_true", help="no progress bars")
    _no_wait(learn)
    _budget(learn)
    merge = sub.add_parser(
        "merge", help="merge a fleet's models (same extractors, any class lists) into one"
    )
    merge.add_argument("models", type=Path, nargs="+", metavar="MODEL", help="two or more")
    merge.add_argument("--out", type=Path, required=True)
    _no_wait(merge)
    _budget(merge)


def _budget(parser: Any) -> None:
    from clfusion.model.cost import BUDGET_ENV, DEFAULT_BUDGET

    parser.add_argument(
        "--memory-budget",
        default=None,
        metavar="SIZE",
        help="most memory a model may need to be loaded (parameters, one window's activations, "
        f"strategy state), as bytes or 512M, 4G (default ${BUDGET_ENV} or "
        f"{DEFAULT_BUDGET >> 30}G): a bundle declaring more is refused before anything is built",
    )


def _no_wait(parser: Any) -> None:
    parser.add_argument(
        "--no-wait",
        action="store_true",
        help="refuse at once where another process holds the bundle's lock (default: wait)",
    )


def run(args: argparse.Namespace) -> int:
    from clfusion.model.locking import bundle_lock
    from clfusion.model.model import Model

    if args.command == "fit" and args.base is not None:
        return _fit_on_base(args)
    if args.command == "fit":
        from clfusion.experiment.plan import resolve_source

        params = _fit_params(args)
        _check_overwrite(args.out, args.force or args.resume)
        source = resolve_source(args.benchmark, args.data)[1]
        _check_every_label(source, args.pretrain)
        checkpoint = _fit_checkpoint(args, source, params)
        with _naming_out(args.out, checkpoint.path):
            model = Model.fit_source(
                args.strategy,
                source,
                params=params,
                pretrain_protocol=args.pretrain,
                progress=not args.quiet,
                unknown_quantile=args.unknown_quantile,
                checkpoint=checkpoint,
            )
        _report_learned(model, model.save(args.out))
        checkpoint.remove()
        return 0
    if args.command == "learn":
        # the lock spans read, learn and write: a learn that waited reads what the other wrote
        out = args.out or args.model
        _check_folder(out)
        with bundle_lock(out, wait=not args.no_wait):
            model = Model.load(args.model, memory_budget=args.memory_budget)
            model.learn(args.data, progress=not args.quiet)
            _report_learned(model, model.save(out))
        return 0
    if args.command == "merge":
        if len(args.models) < 2:
            raise UsageError("merge takes at least two models")
        _check_folder(args.out)
        with bundle_lock(args.out, wait=not args.no_wait):
            models = [Model.load(m, memory_budget=args.memory_budget) for m in args.models]
            model = models[0].merge(*models[1:])
            _report_learned(model, model.save(args.out))
        return 0
    model = Model.load(args.model, memory_budget=args.memory_budget)
    return _predict(model, args.data, args.out, args.domain)


@contextmanager
def _naming_out(out: Path, beside: Path) -> Iterator[None]:
    """An ``OSError`` naming ``beside`` (the checkpoint ``fit`` writes next to ``--out``, or
    its temporary folder) names ``--out``, what the user asked for: a read-only folder was
    reported as ``.OUT.checkpoint``'s."""
    try:
        yield
    except OSError as exc:
        if exc.errno is None or not str(exc.filename or "").startswith(str(beside)):
            raise
        raise OSError(exc.errno, exc.strerror, str(out)) from None


def _check_folder(out: Path) -> None:
    """A model is a folder: ``--out`` naming a file, a device or a FIFO is refused now, before
    any learning, and is never replaced (:func:`clfusion.core.bundle.BundleWriter`)."""
    if os.path.lexists(out) and not out.is_dir():
        raise UsageError(f"--out {out} is not a folder; a model is written as a folder")


def _check_overwrite(out: Path, force: bool) -> None:
    """``fit --out`` over an existing bundle (or anything else) replaces it only with
    ``--force``, as ``bench`` does: a model a robot learned for hours is not lost to a typo."""
    _check_folder(out)
    if out.exists() and not force:
        what = "a model bundle" if (out / "model.json").exists() else "something"
        raise UsageError(f"{out} holds {what} already: pass --force to replace it")


def _fit_on_base(args: argparse.Namespace) -> int:
    """``fit --base MODEL``: a new model on the base's extractors (no pre-training, so no
    protocol to choose and nothing to resume: a fit over frozen extractors is quick)."""
    from clfusion.experiment.plan import resolve_source
    from clfusion.model.base import fit_on_base
    from clfusion.model.model import Model

    if args.resume:
        raise UsageError("fit --base pre-trains nothing to resume: leave out --resume")
    if args.strategy is None and args.params is not None:
        raise UsageError("fit --base --params FILE needs --strategy (whose parameters they are)")
    params = _fit_params(args) if args.strategy is not None else dict(args.param)
    _check_overwrite(args.out, args.force)
    base = Model.load(args.base)
    source = resolve_source(args.benchmark, args.data)[1]
    model = fit_on_base(
        base,
        source,
        strategy=args.strategy,
        params=params,
        progress=not args.quiet,
        unknown_quantile=args.unknown_quantile,
    )
    _report_learned(model, model.save(args.out))
    return 0


def _fit_params(args: argparse.Namespace) -> dict[str, Any]:
    """``--params FILE`` (``tune``'s best_params.json, refused if tuned for another strategy)
    overlaid by each ``--param``: tuned parameters reach the saved model as ``bench`` takes
    them."""
    if args.strategy is None:
        raise UsageError("fit needs --strategy (or 'strategy' in --config)")
    params = dict(args.param)
    if args.params is None:
        return params
    from clfusion.tune.study import load_params_file

    return {**load_params_file(args.params, args.strategy), **params}


def _check_every_label(source: Any, protocol: str) -> None:
    """A model a robot deploys learns every label it is given: ``disjoint`` drawing labels
    to pre-train only is refused in one line before any pre-training; labels the data itself
    declares ``pretrain`` or ``test`` only are named in a note, since the user chose them."""
    from clfusion.model.domain import labels_not_learned

    drawn, declared = labels_not_learned(source, protocol)
    if drawn:
        raise UsageError(
            f"fit --pretrain {protocol} would not learn {', '.join(drawn)}: drawn to pre-train "
            "the extractors only (bench's protocol for measuring a method); fit learns every "
            "label under --pretrain shared (the default), or declare split=pretrain rows of "
            "the labels to hold out"
        )
    if declared:
        print(
            f"clfusion: note: not learned: {', '.join(declared)} (every row of theirs is "
            "declared pretrain or test)",
            file=sys.stderr,
        )


def _fit_checkpoint(args: argparse.Namespace, source: Any, params: dict[str, Any]) -> Any:
    """``fit``'s checkpoint, beside the model folder (which is only swapped in at the end),
    bound to the data ``source`` it learns from; without ``--resume`` an old one is discarded
    and the fit starts afresh. With ``--resume``, a checkpoint of other arguments or other
    data is refused now, before any pre-training. The parameters are compared as resolved
    (``--params`` file and ``--param`` flags together), not by the file's name."""
    from clfusion.experiment.resume import Checkpoint, settings_of

    out = Path(args.out)
    settings = {**settings_of(args, "config", "params"), "param": params}
    checkpoint = Checkpoint(out.with_name(f".{out.name}.checkpoint"), settings, source)
    if not args.resume:
        checkpoint.remove()
    else:
        checkpoint.load()
    return checkpoint


def _report_learned(model: Any, path: Path) -> None:
    for name, info in model.learned.get("domains", {}).items():
        print(f"learned {name}: {info['rows']} rows of {', '.join(info['classes'])}")
    print(model.describe())
    print(f"wrote {path}")


def _predict(model: Any, data: Path, out: Path | None, domain: str | None = None) -> int:
    from clfusion.model.rows import PREDICT_COLUMNS, summarise_predictions

    records = model.predict(data, domain)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=PREDICT_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for r in records:
        writer.writerow({**r, "score": f"{r['score']:.6g}"})
    if out is None:
        sys.stdout.write(buf.getvalue())
    else:
        atomic_write(out, buf.getvalue())
        print(f"wrote {out} ({len(records)} rows)", file=sys.stderr)
    stats = summarise_predictions(records, model.learned_classes)
    for name, acc in stats["accuracy"].items():
        print(f"accuracy {name}: {acc:.2f}%", file=sys.stderr)
    if "fused" in stats:
        print(f"accuracy fused: {stats['fused']:.2f}%", file=sys.stderr)
        print(f"unknown rate, known classes: {stats['unknown_rate_known']:.3f}", file=sys.stderr)
    if "unknown_rate_unknown" in stats:
        rate = stats["unknown_rate_unknown"]
        print(f"unknown rate, unknown classes: {rate:.3f}", file=sys.stderr)
    return 0


def bundles(strategy: type) -> bool:
    """Whether ``bench --save-model`` writes a bundle of ``strategy`` (a bundle holds no
    strategy over paired or raw inputs)."""
    from clfusion.core import capabilities

    return not (
        capabilities.has(strategy, "fuses_domains") or capabilities.has(strategy, "uses_inputs")
    )


def save_bench_bundle(
    strategy: type, params: dict[str, Any], source: Any, pretrain: str, folder: Path
) -> Path | None:
    """``bench --save-model``: beside the last seed's strategy state, a bundle
    (``folder/model``) fitted on the same data, protocol and parameters from every train row
    (the extractors come from the cache ``bench`` filled). ``None`` for a strategy a bundle
    cannot hold (one over paired or raw inputs)."""
    from clfusion.model.model import Model

    if not bundles(strategy):
        return None
    model = Model.fit_source(strategy, source, params=params, pretrain_protocol=pretrain)
    return model.save(folder / "model")
