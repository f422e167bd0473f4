"""The ``clfusion`` command: ``list`` plugins, ``bench`` strategies, ``report`` saved results,
``tune`` a strategy's parameters on a validation split.

Every user error is one line on stderr and a non-zero exit (2 for bad arguments, 1 for bad
data); tracebacks are for bugs only.
"""

from __future__ import annotations

import argparse
import functools
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from clfusion.core import capabilities, registry
from clfusion.core.device import DEFAULT_DEVICE, current_device, use_device
from clfusion.core.errors import ClfusionError, UsageError
from clfusion.core.files import atomic_write
from clfusion.core.threads import DEFAULT_THREADS, limit_threads


class _Help(argparse.HelpFormatter):
    """Shows an option's default where it has one worth showing and its help names none."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or not action.option_strings
            or default is argparse.SUPPRESS
            or default in (None, False, [])
        ):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (no usage dump) and exits 2."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def _param(text: str) -> tuple[str, Any]:
    """``name=value`` with value parsed as JSON where possible (numbers, true/false)."""
    if "=" not in text:
        raise UsageError(f"--param takes name=value, got {text!r}")
    name, value = text.split("=", 1)
    try:
        return name.strip(), json.loads(value)
    except json.JSONDecodeError:
        return name.strip(), value


def _noise(text: str) -> tuple[str, float]:
    """``DOMAIN=SIGMA``: Gaussian noise of std SIGMA on that domain's prepared inputs."""
    name, sep, value = text.rpartition("=")
    try:
        sigma = float(value)
    except ValueError:
        sigma = float("nan")
    if not sep or not name.strip() or not (sigma >= 0 and sigma != float("inf")):
        raise UsageError(f"--noise takes DOMAIN=SIGMA with SIGMA a number >= 0, got {text!r}")
    return name.strip(), sigma


def _add_stream_options(cmd: argparse.ArgumentParser) -> None:
    """Options shared by ``bench`` and ``tune``: what stream, and which SSL protocol."""
    from clfusion.experiment.ssl import DEFAULT_LABELED, PROTOCOLS, ROUTINGS
    from clfusion.experiment.stream import PRETRAIN_PROTOCOLS

    cmd.add_argument("--benchmark", default=None, help="a registered benchmark (default av-digits)")
    cmd.add_argument(
        "--data",
        type=Path,
        default=None,
        help="bring-your-own data: a folder with manifest.csv, or a .npz file",
    )
    cmd.add_argument(
        "--pretrain",
        choices=PRETRAIN_PROTOCOLS,
        default="disjoint",
        help="pre-training protocol: disjoint (whole classes pre-train only, never in the "
        "stream; the paper's) or shared (pre-training rows carved from the stream's classes)",
    )
    cmd.add_argument(
        "--experiences",
        type=int,
        default=None,
        help="experiences per domain (default: two classes each, at most 5)",
    )
    cmd.add_argument("--batch-size", type=int, default=32, help="training batch size")
    cmd.add_argument(
        "--ssl",
        choices=PROTOCOLS,
        default="none",
        help="semi-supervised protocol: random or unseen (whole groups) unlabeled rows",
    )
    cmd.add_argument(
        "--labeled",
        type=float,
        default=DEFAULT_LABELED,
        help=f"with --ssl: fraction of each class's training rows kept labeled "
        f"(default {DEFAULT_LABELED})",
    )
    cmd.add_argument(
        "--ssl-domains",
        default=None,
        metavar="NAME[,NAME]",
        help="with --ssl: the domains that get unlabeled rows (default: all)",
    )
    cmd.add_argument(
        "--unlabeled",
        choices=ROUTINGS,
        default=None,
        help="with --ssl: which unlabeled rows an experience is offered: pool (all of the "
        "domain's, default), experience (its own classes' only: an oracle) or mixed (its own "
        "plus a share of other classes')",
    )
    cmd.add_argument(
        "--threads",
        type=int,
        default=DEFAULT_THREADS,
        help=f"torch and BLAS threads in all (default {DEFAULT_THREADS}: more oversubscribe "
        "the cores as soon as another job runs; tune shares them among --workers); part of "
        "the extractor cache key and of results.json",
    )
    cmd.add_argument("--quiet", action="store_true", help="no progress bars")


def _ssl_config(args: argparse.Namespace):
    from clfusion.experiment.ssl import DEFAULT_LABELED, SSLConfig, parse_domains

    extras = (args.ssl_domains, args.unlabeled)
    if args.ssl == "none" and (extras != (None, None) or args.labeled != DEFAULT_LABELED):
        raise UsageError(
            "--labeled, --ssl-domains and --unlabeled need --ssl random or --ssl unseen"
        )
    routing = args.unlabeled or "pool"
    return SSLConfig(args.ssl, args.labeled, parse_domains(args.ssl_domains), routing)


def _benchmark(args: argparse.Namespace) -> tuple[str, Any]:
    """The benchmark named by ``--benchmark``/``--data``, checked before any work."""
    if args.data is not None:
        if not args.data.exists():
            raise UsageError(f"data not found: {args.data}")
        bench_name = args.benchmark or "folder"
    else:
        bench_name = args.benchmark or "av-digits"
    benchmark = registry.lookup("benchmarks", bench_name)
    if capabilities.has(benchmark, "needs_data") and args.data is None:
        raise UsageError(f"benchmark {bench_name!r} needs --data DIR")
    return bench_name, benchmark


def _check_ssl_on(source: Any, ssl: Any) -> None:
    """Refuse SSL options the benchmark's domains cannot take, before features are made."""
    from clfusion.experiment.ssl import check_groups

    names = [d.name for d in source.domains]
    ssl.selected(names)
    check_groups(ssl, names, {d.name: bool((d.groups != "").any()) for d in source.domains})


def build_parser() -> argparse.ArgumentParser:
    from clfusion import __version__

    summary = " ".join(__doc__.split("\n\n")[0].split()).replace("``", "")
    parser = _Parser(prog="clfusion", description=summary)
    parser.add_argument("--version", action="version", version=f"clfusion {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser(
        "list", help="installed plugins: strategies, modalities, benchmarks, reports, loggers"
    )
    bench = sub.add_parser("bench", help="run strategies over a benchmark stream")
    bench.add_argument(
        "--strategy",
        default=None,
        help="a registered strategy, a comma-separated list of them, or 'all' (required, "
        "here or in --config)",
    )
    bench.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="options from a YAML or JSON file (a run's config.json repeats it); flags given "
        "here win",
    )
    bench.add_argument(
        "--logger",
        action="append",
        default=[],
        metavar="NAME[,NAME]",
        help="also log to these loggers (repeatable; tensorboard, mlflow, or a plugin's: "
        "clfusion list); the per-experience CSV is always written",
    )
    _add_stream_options(bench)
    bench.add_argument("--seeds", type=int, default=3, help="number of seeds (0, 1, ...)")
    bench.add_argument(
        "--param",
        action="append",
        default=[],
        type=_param,
        metavar="NAME=VALUE",
        help="a strategy parameter (repeatable; wins over --params)",
    )
    bench.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE",
        help="strategy parameters from a JSON file (tune's best_params.json)",
    )
    bench.add_argument(
        "--noise",
        type=_noise,
        action="append",
        default=[],
        metavar="DOMAIN=SIGMA",
        help="add Gaussian noise of std SIGMA (units of the prepared input, 0-1 for tactile) to "
        "DOMAIN's train and test inputs, not its pre-training inputs",
    )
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
    report = sub.add_parser("report", help="figures and a markdown table from saved results")
    report.add_argument("run_dir", type=Path, help="a folder with results.json files below it")
    report.add_argument("--out", type=Path, default=None, help="output folder (default RUN_DIR)")
    from clfusion.cli import model as model_cli

    model_cli.add_commands(sub, _param)
    from clfusion.cli import ros as ros_cli

    ros_cli.add_commands(sub)
    parser.commands = sub.choices  # type: ignore[attr-defined]  # --config resolves against them
    tune = sub.add_parser("tune", help="search strategy parameters with Optuna (validation split)")
    tune.add_argument("--strategy", required=True, help="a registered strategy name")
    _add_stream_options(tune)
    tune.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH|A|B|VALUE",
        help="searched: name=low:high[:log] (ints if both bounds are ints) or name=a|b|c; "
        "fixed: name=value (repeatable)",
    )
    tune.add_argument("--trials", type=int, default=20, help="completed trials the study holds")
    tune.add_argument("--seeds", type=int, default=3, help="stream seeds per trial (0, 1, ...)")
    tune.add_argument(
        "--storage",
        default=None,
        help="Optuna storage: a database URL (postgresql://..., sqlite:///...) or a journal "
        "file path (default OUT/study.journal)",
    )
    tune.add_argument("--study", default=None, help="study name (default tune-STRATEGY-BENCHMARK)")
    tune.add_argument("--workers", type=int, default=1, help="local worker processes")
    tune.add_argument("--sampler-seed", type=int, default=0, help="seed of the TPE sampler")
    tune.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default runs/tune-BENCHMARK-STRATEGY)",
    )
    return parser


def cmd_list() -> int:
    """Every plugin: the items of the registries (strategies, modalities, benchmarks), report
    figures, loggers (those ``--logger`` chooses, then modules observing every run), then
    each plugin's pluggy name (``group:distribution:entry point``, what ``CLFUSION_PLUGINS``
    takes), module and hooks."""
    for kind in registry.KINDS:
        if kind == "loggers":
            continue
        _print_items(kind)
    _print_group("clfusion.reports")
    _print_items("loggers")
    _print_group("clfusion.loggers", header=False)
    print("plugins (GROUP:DISTRIBUTION:NAME, module, hooks):")
    for entry in registry.plugin_list():
        hooks = ", ".join(registry.hooks_of(entry)) or "no hooks"
        print(f"  {entry.name}  {entry.module}  hooks: {hooks}")
    return 0


def _print_items(kind: str) -> None:
    """One registry's items with what they are and where they come from."""
    table = getattr(registry, kind)()
    origins = registry.origins(kind)
    print(f"{kind}:")
    for name, item in table.items():
        print(f"  {name:<16} {item.description}  [{_where(origins[name])}]")


def _print_group(group: str, header: bool = True) -> None:
    """The modules of ``group`` implementing hooks other than a registration hook."""
    entries = [
        e for e in registry.group_plugins(group) if set(registry.hooks_of(e)) - {"clfusion_loggers"}
    ]
    if header:
        print(f"{group.removeprefix('clfusion.')}:")
    for entry in entries:
        hooks = ", ".join(registry.hooks_of(entry))
        print(f"  {entry.entry_point:<16} {hooks}  [{_where(entry)}]")
    if header and not entries:
        print("  (none installed)")


def _where(entry: registry.PluginInfo) -> str:
    """The distribution a plugin comes from, for ``clfusion list``."""
    return entry.distribution or f"registered at run time as {entry.name}"


def _fmt(ms: dict[str, float]) -> str:
    return f"{ms['mean']:6.2f} ± {ms['std']:5.2f}"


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
    print(f"  pre-training   {comparison.pretrain_line(result)}")
    print(f"  fused          {_fmt(result['fused'])}")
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
            f"  pseudo-labels  accepted {_fmt(ssl['accepted'])} of {ssl['offered']['mean']:.0f} "
            f"offered, correct {_fmt(ssl['pseudo_label_accuracy'])} %"
        )
        per_exp = [r["ssl"]["per_experience"] for r in result["per_seed"]]
        cells = []
        for col in zip(*per_exp, strict=True):
            acc = sum(e["accepted"] for e in col) / len(col)
            off = sum(e["offered"] for e in col) / len(col)
            if off:
                cells.append(f"{col[0]['domain']}:{acc:.0f}/{off:.0f}")
        print(f"  accepted/exp   {' '.join(cells)}")


def _write_json(path: Path, obj: Any) -> None:
    """results.json: strict JSON (``null`` for NaN), written atomically
    (:mod:`clfusion.experiment.results`)."""
    from clfusion.experiment import results

    results.write(path, obj)


def _write_config(path: Path, options: dict[str, Any]) -> None:
    """config.json: the resolved options as strict JSON, readable again by ``--config``."""
    import json

    from clfusion.core.files import atomic_write
    from clfusion.experiment import results

    atomic_write(path, json.dumps(results.strict(options), indent=2, allow_nan=False) + "\n")


def _refuse_earlier_run(out: Path, force: bool) -> None:
    """A run never silently replaces another: ``--out`` holding results needs ``--force``."""
    earlier = sorted(out.glob("results.json")) + sorted(out.glob("*/results.json"))
    if earlier and not force:
        raise UsageError(
            f"--out {out} already holds a run ({earlier[0]}); choose another folder or pass "
            "--force to replace it"
        )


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
    if min(args.seeds, args.experiences or 1, args.batch_size, args.threads) < 1:
        raise UsageError("--seeds, --experiences, --batch-size and --threads must be at least 1")
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    if len(args.noise) > 1:
        raise UsageError("--noise may be given once (one noisy domain per run)")


def cmd_bench(args: argparse.Namespace, options: dict[str, Any], argv: list[str] | None) -> int:
    """Prepare the benchmark once, run every planned strategy over every seed, write each
    run's results.json (and bundle) and the resolved options (``config.json``), then the
    table or the comparison."""
    from clfusion.experiment import comparison, observers, parallel, provenance
    from clfusion.experiment.runner import check_ablation, prepare

    if args.strategy is None:
        raise UsageError("bench needs --strategy (or 'strategy' in --config)")
    _check_bench_args(args)
    loggers = observers.resolve(observers.parse(args.logger))
    use_device(args.device)
    limit_threads(args.threads)
    jobs = comparison.plan_runs(args.strategy, args.ablate_layers, _bench_params(args))
    ssl = _ssl_config(args)
    bench_name, benchmark = _benchmark(args)
    single = len(jobs) == 1 and args.ablate_layers is None
    out = _bench_out(args, bench_name, jobs, single)
    source = benchmark.build(args.data)
    _check_ssl_on(source, ssl)
    prepared = prepare(
        source,
        {int(cls.from_params(p).layers) for _, cls, p, _ in jobs},
        progress=not args.quiet,
        noise=args.noise[0] if args.noise else None,
        pretrain_protocol=args.pretrain,
        keep_inputs=any(cls.uses_inputs for _, cls, _, _ in jobs),
    )
    for note in prepared.notes:
        print(note, file=sys.stderr)
    if args.ablate_layers is not None:
        check_ablation(prepared, comparison.ablation_values(args.ablate_layers))
    record = provenance.collect(argv, options, prepared)
    _write_config(out / "config.json", options)
    folders = {label: out if single else out / label for label, *_ in jobs}
    tasks = [
        functools.partial(_observed, loggers, _bench_one, args, bench_name, source, prepared,
                          cls, params, folders[label], ssl)  # fmt: skip
        for label, cls, params, _ in jobs
    ]
    costs = [cls.relative_cost for _, cls, _, _ in jobs]
    results = parallel.run_all(tasks, costs, args.jobs)
    for (label, _, _, ablation), result in zip(jobs, results, strict=True):
        if ablation is not None:
            result["ablation"] = ablation
        result["provenance"] = record
        _write_json(folders[label] / "results.json", result)
        if not single:
            print(f"{label}: A_D {result['A_D']['mean']:.2f}", file=sys.stderr)
    labels = [label for label, *_ in jobs]
    if single:
        print_table(results[0])
        print(f"\nwrote {out / 'results.json'}")
    else:
        _write_comparison(out, bench_name, args.seeds, results, labels)
    for folder in folders.values():  # the run is complete: its checkpoints have done their work
        shutil.rmtree(_checkpoint_path(folder), ignore_errors=True)
    return 0


def _bench_out(args: argparse.Namespace, bench_name: str, jobs: list, single: bool) -> Path:
    """The run's folder, checked before any work: an earlier run there is refused without
    ``--force``, and ``--resume`` with arguments other than its checkpoint's."""
    tag = jobs[0][0] if single else ("all" if args.strategy.strip() == "all" else "compare")
    if args.resume and args.out is None:
        raise UsageError("--resume needs --out: the folder of the run to continue")
    out = args.out or Path("runs") / f"{bench_name}-{tag}-{time.strftime('%Y%m%d-%H%M%S')}"
    resuming = args.resume and any(_checkpoint_path(out / lb).exists() for lb, *_ in jobs)
    resuming = resuming or (args.resume and _checkpoint_path(out).exists())
    if not resuming:
        _refuse_earlier_run(out, args.force)
    for label, cls, params, _ in jobs if resuming else ():  # refuse other arguments first
        _bench_checkpoint(args, cls, params, out if single else out / label, check_only=True)
    return out


def _checkpoint_path(folder: Path) -> Path:
    """Where one strategy's run in ``folder`` keeps its checkpoint
    (:mod:`clfusion.experiment.resume`)."""
    return folder / ".checkpoint"


def _observed(loggers: list[Any], run: Any, *args: Any) -> dict[str, Any]:
    """``run(*args)`` with the run's loggers on the lifecycle hooks (in this process or in a
    ``--jobs`` worker)."""
    from clfusion.experiment import observers

    with observers.observing(loggers):
        return run(*args)


def _bench_one(
    args: argparse.Namespace,
    bench_name: str,
    source: Any,
    prepared: Any,
    cls: type,
    params: dict[str, Any],
    folder: Path,
    ssl: Any,
) -> dict[str, Any]:
    """One strategy over every seed: the summarised results (and, with ``--save-model``, the
    last seed's state and a bundle fitted on every training row)."""
    from clfusion.experiment import comparison
    from clfusion.experiment.runner import run_seed, summarise

    run_info = {"strategy": cls.name, "benchmark": bench_name, "out": folder}
    checkpoint, per_seed, current, model = _bench_checkpoint(args, cls, params, folder)
    for seed in range(len(per_seed), args.seeds):
        model = comparison.seeded(cls, params, seed)
        per_seed.append(
            run_seed(
                model,
                prepared,
                seed,
                n_experiences=args.experiences,
                batch_size=args.batch_size,
                progress=not args.quiet,
                run_info=run_info,
                ssl=ssl,
                checkpoint=lambda p, done=list(per_seed): _save_progress(checkpoint, done, p),
                resumed=current if current and current["seed"] == seed else None,
            )
        )
        _save_progress(checkpoint, per_seed, None, model.state_arrays())
    recorded = cls.from_params(params).get_params()
    result = summarise(cls.name, bench_name, recorded, per_seed, prepared)
    result["threads"] = args.threads
    result["device"] = current_device()
    if args.save_model:
        from clfusion.cli.model import save_bench_bundle

        model.save(folder / "model.safetensors")
        bundle = save_bench_bundle(cls.name, params, source, args.pretrain, folder)
        if bundle is not None:
            print(f"wrote the model bundle {bundle}", file=sys.stderr)
    return result


def _bench_checkpoint(
    args: argparse.Namespace,
    cls: type,
    params: dict[str, Any],
    folder: Path,
    check_only: bool = False,
) -> tuple[Any, list[dict], dict | None, Any]:
    """One strategy's checkpoint, and with ``--resume`` what it holds: the seeds done, the
    current seed's progress and (all seeds done) the last seed's strategy for ``--save-model``."""
    from clfusion.experiment import comparison
    from clfusion.experiment.resume import Checkpoint, settings_of

    settings = {**settings_of(args), "strategy": cls.name, "params": params}
    checkpoint = Checkpoint(_checkpoint_path(folder), settings)
    loaded = checkpoint.load() if args.resume else None
    if check_only:
        return checkpoint, [], None, None
    if loaded is None:
        checkpoint.remove()  # a fresh run: an old checkpoint here is not continued
        return checkpoint, [], None, None
    progress, arrays = loaded
    per_seed, current = list(progress["per_seed"]), progress.get("current")
    if current is not None:
        current = {**current, "arrays": arrays}
    model = None
    if per_seed and len(per_seed) >= args.seeds:
        model = comparison.seeded(cls, params, args.seeds - 1)
        model.load_state_arrays(arrays)
    return checkpoint, per_seed, current, model


def _save_progress(
    checkpoint: Any, per_seed: list[dict], current: dict | None, arrays: Any = None
) -> None:
    """Write the checkpoint: the seeds done and the current seed's progress (its strategy's
    arrays travel in ``current["arrays"]``, or ``arrays`` when a seed has just ended)."""
    if current is not None:
        current = dict(current)
        arrays = current.pop("arrays")
    checkpoint.save({"per_seed": per_seed, "current": current}, arrays)


def _write_comparison(
    out: Path, bench_name: str, n_seeds: int, results: list[dict], labels: list[str]
) -> None:
    """comparison.md and the paper-style table of several runs."""
    from clfusion.experiment import comparison

    seeds = ", ".join(str(s) for s in range(n_seeds))
    protocol = comparison.pretrain_line(results[0])
    md = (
        f"# {bench_name}: comparison over seeds {seeds}\n\nmean ± std over seeds, percent; "
        f"pre-training {protocol}\n\n"
    )
    atomic_write(out / "comparison.md", md + comparison.markdown(results, labels))
    print(f"\n{bench_name}, seeds [{seeds}] (mean ± std over seeds, percent)")
    print(f"pre-training {protocol}")
    print(comparison.text(results, labels))
    print(
        f"wrote {out}/<strategy>/results.json for {len(results)} runs and {out / 'comparison.md'}"
    )


def cmd_report(args: argparse.Namespace) -> int:
    from clfusion.report.writer import write_report

    written, failures = write_report(args.run_dir, args.out)
    for path in written:
        print(f"wrote {path}")
    for failure in failures:
        print(f"clfusion: error: {failure}", file=sys.stderr)
    return 1 if failures else 0


def cmd_tune(args: argparse.Namespace) -> int:
    from clfusion.tune import study as tune

    if min(args.seeds, args.experiences or 1, args.batch_size, args.trials, args.workers) < 1:
        raise UsageError(
            "--seeds, --experiences, --batch-size, --trials and --workers must be at least 1"
        )
    if args.threads < 1:
        raise UsageError("--threads must be at least 1")
    strategy_cls = registry.lookup("strategies", args.strategy)
    space, fixed = tune.parse_space(args.param)
    for params in tune.corner_params(space, fixed):
        strategy_cls.from_params(params)  # a bound the strategy refuses fails now, not later
    ssl = _ssl_config(args)
    bench_name, benchmark = _benchmark(args)
    _check_ssl_on(benchmark.build(args.data), ssl)
    out = args.out or Path("runs") / f"tune-{bench_name}-{args.strategy}"
    job = tune.TuneJob(
        strategy=args.strategy,
        benchmark=bench_name,
        data=str(args.data.resolve()) if args.data is not None else None,
        space=space,
        fixed=fixed,
        trials=args.trials,
        seeds=args.seeds,
        experiences=args.experiences,
        batch_size=args.batch_size,
        pretrain=args.pretrain,
        ssl={
            "protocol": ssl.protocol,
            "labeled": ssl.labeled,
            "domains": list(ssl.domains) if ssl.domains is not None else None,
            "unlabeled": ssl.unlabeled,
        },
        storage=args.storage,
        study=args.study or f"tune-{args.strategy}-{bench_name}",
        out=str(out),
        sampler_seed=args.sampler_seed,
        threads=args.threads,
    )
    best = tune.run(job, workers=args.workers, progress=not args.quiet)
    shown = ", ".join(f"{k}={v}" for k, v in best["params"].items() if k in space)
    print(
        f"\nbest of {best['complete_trials']} trials (study {best['study']!r} in "
        f"{best['storage']}): trial {best['trial']}, validation A_D {best['value']:.2f}"
    )
    print(f"  {shown}")
    print(f"\nwrote {best['path']}  (use: clfusion bench --params {best['path']} ...)")
    return 0


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, dict[str, Any]]:
    """The arguments, a ``--config`` file's options taken as defaults that flags override;
    and, for ``bench``, every resolved option (what its run folder's ``config.json`` holds)."""
    from clfusion.cli import config

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "bench":
        return args, {}
    bench = parser.commands["bench"]  # type: ignore[attr-defined]
    if args.config is not None:
        converters = {"param": _config_params, "noise": _config_noise}
        bench.set_defaults(**config.defaults(args.config, bench, converters))
        args = parser.parse_args(argv)
    return args, config.resolved(args, bench)


def _config_params(value: Any) -> list[tuple[str, Any]]:
    """A config's ``param``: a mapping (as config.json writes it) or ``NAME=VALUE`` strings."""
    if isinstance(value, dict):
        return list(value.items())
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return [_param(v) for v in value]
    raise UsageError(f"--config: param must be a mapping of strategy parameters, got {value!r}")


def _config_noise(value: Any) -> list[tuple[str, float]]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list):
        raise UsageError(f"--config: noise must be a list of DOMAIN=SIGMA, got {value!r}")
    return [_noise(str(v)) for v in value]


def main(argv: list[str] | None = None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else argv
        if argv[:1] == ["ros"]:  # ROS remappings and private params are rospy's, not ours
            from clfusion.cli.ros import strip_ros_args

            argv = strip_ros_args(argv)
        args, options = parse_args(argv)
        if args.command == "list":
            return cmd_list()
        if args.command == "report":
            return cmd_report(args)
        if args.command == "tune":
            return cmd_tune(args)
        if args.command == "ros":
            from clfusion.cli import ros as ros_cli

            return ros_cli.run(args)
        if args.command in ("fit", "predict", "learn", "merge"):
            from clfusion.cli import model as model_cli

            return model_cli.run(args)
        return cmd_bench(args, options, argv)
    except UsageError as exc:
        print(f"clfusion: error: {exc}", file=sys.stderr)
        return 2
    except ClfusionError as exc:
        print(f"clfusion: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("clfusion: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head: not an error worth a traceback
        sys.stderr.close()
        return 1


if __name__ == "__main__":
    sys.exit(main())
