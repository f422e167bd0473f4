"""``clfusion bench``: the parser, then a thin caller of :class:`clfusion.Experiment` for each
planned run (one strategy, a list, ``all`` or an ablation), sharing one preparation, and the
table or comparison it prints."""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from clfusion.cli import runfolder
from clfusion.cli.parsing import (
    add_config_option,
    add_param_options,
    add_stream_options,
    noise,
    param,
    ssl_config,
)
from clfusion.core import capabilities
from clfusion.core.device import DEFAULT_DEVICE, use_device
from clfusion.core.errors import UsageError
from clfusion.core.files import atomic_write
from clfusion.core.formatting import mean_std
from clfusion.core.threads import limit_threads

if TYPE_CHECKING:
    from clfusion.experiment.experiment import Experiment


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """``bench`` and its options."""
    bench = sub.add_parser("bench", help="run strategies over a benchmark stream")
    _what_options(bench)
    _how_options(bench)
    return bench


def _what_options(bench: argparse.ArgumentParser) -> None:
    """What runs: strategies, parameters, the stream, its seeds and noise."""
    bench.add_argument(
        "--strategy",
        default=None,
        help="a registered strategy, a comma-separated list of them, or 'all' (required, "
        "here or in --config)",
    )
    add_config_option(bench)
    bench.add_argument(
        "--logger",
        action="append",
        default=[],
        metavar="NAME[,NAME]",
        help="also log to these loggers (repeatable; tensorboard, mlflow, or a plugin's: "
        "clfusion list); experiences.csv is written beside results.json whatever this says",
    )
    add_stream_options(bench)
    bench.add_argument(
        "--seeds",
        type=int,
        default=3,
        help="number of seeds (0, 1, ...); each draws its own stream and extractor",
    )
    bench.add_argument(
        "--one-extractor",
        action="store_true",
        help="one extractor for every seed (pre-trained with seed 0): the seeds then vary only "
        "the stream",
    )
    add_param_options(bench, param, "NAME=VALUE")
    bench.add_argument(
        "--noise",
        type=noise,
        action="append",
        default=[],
        metavar="DOMAIN=SIGMA",
        help="add Gaussian noise of std SIGMA (units of the prepared input, 0-1 for tactile) to "
        "DOMAIN's train and test inputs, not its pre-training inputs",
    )
    bench.add_argument(
        "--noise-on",
        choices=("both", "train"),  # clfusion.experiment.prepare.NOISE_ON
        default="both",
        help="with --noise: both (train, unlabeled and test rows, default) or train (train and "
        "unlabeled rows only, test rows clean: the authors' code)",
    )


def _how_options(bench: argparse.ArgumentParser) -> None:
    """How it runs and where it goes: device, jobs, output folder, resume, saving."""
    bench.add_argument(
        "--device",
        default=DEFAULT_DEVICE,
        help="torch device of pre-training, extraction and the network baselines: cpu "
        f"(default {DEFAULT_DEVICE}) or cuda[:N]; part of the extractor cache key (for a GPU) "
        "and of results.json",
    )
    bench.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="with several strategies: run that many of them at once, each in a process of its "
        "own with --threads threads, costliest first, after one shared preparation; results "
        "are identical to --jobs 1 (keep jobs x threads within the cores)",
    )
    bench.add_argument("--out", type=Path, default=None, help="output folder (default runs/...)")
    bench.add_argument(
        "--force",
        action="store_true",
        help="replace the results of an earlier run in --out (refused otherwise)",
    )
    bench.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last finished experience (after a crash or "
        "kill; same arguments as the run it continues; a checkpoint is written after every "
        "experience)",
    )
    bench.add_argument(
        "--save-model",
        action="store_true",
        help="also write the last seed's strategy state as model.safetensors and a model "
        "bundle (extractors, preprocessing, strategy: clfusion predict --model) as model/",
    )
    bench.add_argument(
        "--ablate-layers",
        default=None,
        metavar="K1,K2,...",
        help="run each strategy once per 'layers' value (writes OUT/<strategy>-k<K>/)",
    )


def cmd_bench(args: argparse.Namespace, options: dict[str, Any], argv: list[str] | None) -> int:
    """Plan the runs, build one :class:`Experiment` each (every option checked before any
    work), prepare the benchmark once, run them (``--jobs`` at a time), then print."""
    from clfusion.experiment import comparison, parallel

    if args.strategy is None:
        raise UsageError("bench needs --strategy (or 'strategy' in --config)")
    _check_bench_args(args)
    use_device(args.device)
    limit_threads(args.threads)
    jobs = comparison.plan_runs(args.strategy, args.ablate_layers, _bench_params(args))
    skipped = comparison.skipped_by_all() if args.strategy.strip() == "all" else None
    if skipped:
        print(f"clfusion: note: {skipped}", file=sys.stderr)
    single = len(jobs) == 1 and args.ablate_layers is None
    if args.jobs > 1 and len(jobs) == 1:
        print(f"--jobs {args.jobs}: one run planned, so it runs in this process", file=sys.stderr)
    out = _bench_out(args, jobs, single)
    stage = runfolder.stage(out, resume=args.resume, force=args.force)
    experiments: list[Experiment] = []
    done: list[bool] = []  # runs a killed bench had finished: read back, not run again
    for label, cls, params, _ in jobs:  # the first builds the source, the others share it
        shared = experiments[0].source if experiments else None
        folder = stage if single else stage / label
        ended = not single and args.resume and _ended(folder)
        done.append(ended and _saved(folder, args.save_model, cls))
        experiments.append(
            _experiment(args, cls, params, folder, argv, options, shared, again=ended)
        )
    for exp, (*_, ablation) in zip(experiments, jobs, strict=True):
        if ablation is not None:
            exp.extra["ablation"] = ablation
    _ssl_notes(experiments)
    prepared = _prepare_once(args, experiments)
    _write_config(stage / "config.json", options)
    tasks = [
        functools.partial(_stored, exp)
        if finished
        else functools.partial(
            _run_one, exp, prepared, args.save_model, out / exp.out.relative_to(stage)
        )
        for exp, finished in zip(experiments, done, strict=True)
    ]
    costs = [cls.relative_cost for _, cls, _, _ in jobs]
    results = parallel.run_all(tasks, costs, args.jobs)
    if not single:
        _write_comparison(stage, results[0]["benchmark"], args.seeds, results, _labels(jobs))
    runfolder.finish(stage, out)  # config, results, tables, model: swapped in together
    _show(args, out, jobs, results, single)
    return 0


def _experiment(
    args: argparse.Namespace,
    cls: type,
    params: dict[str, Any],
    folder: Path,
    argv: list[str] | None,
    options: dict[str, Any],
    source: Any = None,
    again: bool = False,
) -> Experiment:
    """The experiment of one planned run, its provenance the command line and options;
    ``source`` the benchmark as an earlier run of the bench built it; ``again``: a run that
    a resumed bench had finished (:func:`_ended`), whose folder it may write again."""
    from clfusion.experiment.experiment import Experiment

    exp = Experiment(
        cls,
        args.benchmark,
        data=args.data,
        params=params,
        seeds=args.seeds,
        experiences=args.experiences,
        classes_per_experience=args.classes_per_experience,
        domain_order=args.domain_order,
        batch_size=args.batch_size,
        ssl=ssl_config(args),
        pretrain=args.pretrain,
        noise=(*args.noise[0], args.noise_on) if args.noise else None,
        loggers=args.logger,
        out=folder,
        resume=args.resume and not again,
        force=args.force or again,
        progress=not args.quiet,
        threads=args.threads,
        source=source,
        extractor="one" if args.one_extractor else "per-seed",
    )
    exp.command, exp.options = list(argv) if argv is not None else None, options
    return exp


def _ssl_notes(experiments: list[Experiment]) -> None:
    """One line per strategy that ``--ssl`` offers unlabeled rows to and that learns none."""
    from clfusion.experiment.ssl import ignores_unlabeled_note

    for cls in dict.fromkeys(e.strategy_cls for e in experiments):
        note = ignores_unlabeled_note(cls, experiments[0].ssl)
        if note:
            print(f"clfusion: note: {note}", file=sys.stderr)


def _prepare_once(args: argparse.Namespace, experiments: list[Experiment]) -> Any:
    """One preparation for every run: every layer count any of them needs."""
    from clfusion.experiment import comparison
    from clfusion.experiment.prepare import check_ablation

    first = experiments[0]
    keep = any(capabilities.has(e.strategy_cls, "uses_inputs") for e in experiments)
    draws = first.prepare(layers={e.layers for e in experiments}, keep_inputs=keep)
    for note in draws.notes:
        print(note, file=sys.stderr)
    if args.ablate_layers is not None:
        check_ablation(draws.first, comparison.ablation_values(args.ablate_layers))
    return draws


def _ended(folder: Path) -> bool:
    """Whether the run in ``folder`` of a killed bench had ended: its results.json is written
    and its checkpoint removed (``--resume`` continues the others)."""
    return (folder / "results.json").is_file() and not (folder / runfolder.CHECKPOINT).exists()


def _saved(folder: Path, save_model: bool, cls: type) -> bool:
    """Whether an ended run wrote all it writes: with ``--save-model`` its strategy's state and
    the bundle beside it where the strategy has one (a kill between its results and those
    runs it again)."""
    if not save_model:
        return True
    from clfusion.cli.model import bundles

    bundle = not bundles(cls) or (folder / "model").is_dir()
    return (folder / "model.safetensors").is_file() and bundle


def _stored(exp: Experiment) -> dict[str, Any]:
    """The results of a run a resumed bench had finished, as it wrote them; refused when they
    are not this run's (another strategy, parameters or number of seeds)."""
    import json

    from clfusion.experiment import results

    data = results.validate(exp.out / "results.json")
    now = json.loads(json.dumps(exp.recorded_params()))
    if (data.get("strategy"), data.get("params"), len(data.get("seeds", []))) != (
        exp.name,
        now,
        exp.seeds,
    ):
        raise UsageError(
            f"--resume: {exp.out / 'results.json'} is a finished run of other settings than "
            "this bench's; rerun without --resume"
        )
    print(f"resuming {exp.name}: finished before; its results are kept", file=sys.stderr)
    return data


def _run_one(exp: Experiment, prepared: Any, save_model: bool, shown: Path) -> dict[str, Any]:
    """One experiment (in this process or a ``--jobs`` worker); with ``--save-model`` the
    last seed's strategy and a model bundle beside its results (``shown``: the folder they
    will be in once the run's folder is swapped in)."""
    results = exp.run(prepared)
    if save_model:
        from clfusion.cli.model import save_bench_bundle

        results.strategy.save(exp.out / "model.safetensors")
        bundle = save_bench_bundle(exp.strategy_cls, exp.params, exp.source, exp.pretrain, exp.out)
        if bundle is not None:
            print(f"wrote the model bundle {shown / bundle.name}", file=sys.stderr)
    return results.data


def _show(
    args: argparse.Namespace, out: Path, jobs: list, results: list[dict], single: bool
) -> None:
    labels = _labels(jobs)
    if single:
        print_table(results[0])
        print(f"\nwrote {out / 'results.json'}")
        return
    for label, result in zip(labels, results, strict=True):
        print(f"{label}: A_D {result['A_D']['mean']:.2f}", file=sys.stderr)
    _print_comparison(out, results[0]["benchmark"], args.seeds, results, labels)


def _labels(jobs: list) -> list[str]:
    return [label for label, *_ in jobs]


def _write_config(path: Path, options: dict[str, Any]) -> None:
    """config.json: the resolved options as strict JSON, readable again by ``--config``."""
    import json

    from clfusion.experiment import results

    atomic_write(path, json.dumps(results.strict(options), indent=2, allow_nan=False) + "\n")


def _bench_params(args: argparse.Namespace) -> dict[str, Any]:
    """``--params FILE`` (one strategy only) overlaid by each ``--param``."""
    params = dict(args.param)
    if args.params is None:
        return params
    from clfusion.tune.study import load_params_file

    if "," in args.strategy or args.strategy.strip() == "all":
        raise UsageError("--params FILE takes a single --strategy")
    return {**load_params_file(args.params, args.strategy), **params}


def _check_bench_args(args: argparse.Namespace) -> None:
    """What the experiment cannot check: the process-wide settings and repeated options."""
    if args.threads < 1:
        raise UsageError(f"--threads must be an integer of at least 1, got {args.threads!r}")
    if args.jobs < 1:
        raise UsageError(f"--jobs must be an integer of at least 1, got {args.jobs!r}")
    if len(args.noise) > 1:
        raise UsageError("--noise may be given once (one noisy domain per run)")
    if args.noise_on != "both" and not args.noise:
        raise UsageError("--noise-on needs --noise DOMAIN=SIGMA")


def _bench_out(args: argparse.Namespace, jobs: list, single: bool) -> Path:
    """The bench's folder: ``--out`` or a new one under ``runs/``. With several runs, an
    earlier comparison there is refused without ``--force`` or ``--resume`` (each run's own
    folder is checked by its experiment)."""
    if args.resume and args.out is None:
        raise UsageError("--resume needs --out: the folder of the run to continue")
    from clfusion.experiment.plan import default_benchmark

    tag = jobs[0][0] if single else ("all" if args.strategy.strip() == "all" else "compare")
    name = args.benchmark or ("folder" if args.data is not None else default_benchmark())
    out = args.out or Path("runs") / f"{name}-{tag}-{time.strftime('%Y%m%d-%H%M%S')}"
    return out


def _fmt(ms: dict[str, float] | None, count: bool = False) -> str:
    """A summary figure as every printer writes it (:func:`clfusion.core.formatting.mean_std`),
    a percentage aligned for the summary's column (a count stands inside a sentence)."""
    return mean_std(ms, count=count, align=not count)


def print_table(result: dict[str, Any]) -> None:
    """The human-readable summary of one results.json."""
    from clfusion.experiment import comparison

    print(f"\n{result['strategy']} on {result['benchmark']}, seeds {result['seeds']}")
    for dom in result["domains"]:
        a_t = result["a_t"][dom]
        per_exp = " ".join(f"{sum(col) / len(col):5.1f}" for col in zip(*a_t, strict=True))
        print(f"  A_T[{dom:<10}] {_fmt(result['A_T'][dom])}   a_t: {per_exp}")
        print(f"  final[{dom:<8}] {_fmt(result['final'][dom])}")
    for dom, runs in result.get("fused_a_t", {}).items():
        per_exp = " ".join(f"{sum(col) / len(col):5.1f}" for col in zip(*runs, strict=True))
        print(f"  fused a_t[{dom}] {per_exp}")
    print(f"  A_D            {_fmt(result['A_D'])}")
    print(f"  final 95% CI   {_interval_line(result)}")
    print(f"  pre-training   {comparison.pretrain_line(result)}")
    print(f"  fused          {_fmt(result.get('fused'))}")
    print(f"  forgetting     {_fmt(result['forgetting'])}")
    print(
        f"  memory         {result['memory_bytes'] / 1e6:.2f} MB   "
        f"stream {result['seconds']['mean']:.2f} s/seed   prepare {result['prepare_seconds']:.1f} s"
    )
    ssl = result.get("ssl", {})
    if ssl.get("protocol", "none") != "none":
        print(
            f"  ssl            {ssl['protocol']}, {ssl['labeled']:.0%} labeled, "
            f"domains {','.join(ssl['domains'])}, unlabeled rows routed by "
            f"{ssl.get('unlabeled', 'pool')}"
        )
        print(
            f"  pseudo-labels  accepted {_fmt(ssl['accepted'], count=True)} of "
            f"{ssl['offered']['mean']:.0f} offered, correct {_fmt(ssl['pseudo_label_accuracy'])} %"
        )
        per_exp = [r["ssl"]["per_experience"] for r in result["per_seed"]]
        cells = []
        for col in zip(*per_exp, strict=True):
            acc = sum(e["accepted"] for e in col) / len(col)
            off = sum(e["offered"] for e in col) / len(col)
            if off:
                cells.append(f"{col[0]['domain']}:{acc:.0f}/{off:.0f}")
        print(f"  accepted/exp   {' '.join(cells)}")


def _interval_line(result: dict[str, Any]) -> str:
    """The run's final accuracy (mean over domains) with its bootstrap interval and the test
    rows it rests on (:mod:`clfusion.experiment.uncertainty`)."""
    from clfusion.experiment import uncertainty

    rows = result.get("test_rows") or {}
    counted = ", ".join(f"{d} {n}" for d, n in rows.items())
    on = f" over test rows and seeds (test rows: {counted})" if counted else ""
    return f"{uncertainty.interval_cell(result)}{on}"


def _write_comparison(
    out: Path, bench_name: str, n_seeds: int, results: list[dict], labels: list[str]
) -> None:
    """comparison.md of several runs (into the run's folder before it is swapped in)."""
    from clfusion.experiment import comparison

    seeds = ", ".join(str(s) for s in range(n_seeds))
    protocol = comparison.pretrain_line(results[0])
    md = (
        f"# {bench_name}: comparison over seeds {seeds}\n\nmean ± std over seeds, percent; "
        f"pre-training {protocol}\n\n"
    )
    atomic_write(out / "comparison.md", md + comparison.markdown(results, labels))


def _print_comparison(
    out: Path, bench_name: str, n_seeds: int, results: list[dict], labels: list[str]
) -> None:
    """The paper-style table of several runs."""
    from clfusion.experiment import comparison

    seeds = ", ".join(str(s) for s in range(n_seeds))
    protocol = comparison.pretrain_line(results[0])
    print(f"\n{bench_name}, seeds [{seeds}] (mean ± std over seeds, percent)")
    print(f"pre-training {protocol}")
    print(comparison.text(results, labels))
    print(
        f"wrote {out}/<strategy>/results.json for {len(results)} runs and {out / 'comparison.md'}"
    )
