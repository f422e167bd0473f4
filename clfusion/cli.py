"""The ``clfusion`` command: ``list`` plugins, ``bench`` strategies, ``report`` saved results.

Every user error is one line on stderr and a non-zero exit (2 for bad arguments, 1 for bad
data); tracebacks are for bugs only.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from clfusion import plugins
from clfusion.errors import ClfusionError, UsageError


class _Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (no usage dump) and exits 2."""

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="clfusion", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="registered strategies, modalities, benchmarks and reports")
    bench = sub.add_parser("bench", help="run strategies over a benchmark stream")
    bench.add_argument(
        "--strategy",
        required=True,
        help="a registered strategy, a comma-separated list of them, or 'all'",
    )
    bench.add_argument(
        "--benchmark", default=None, help="a registered benchmark (default av-digits)"
    )
    bench.add_argument(
        "--data",
        type=Path,
        default=None,
        help="bring-your-own data: a folder with manifest.csv, or a .npz file",
    )
    bench.add_argument("--seeds", type=int, default=3, help="number of seeds (0, 1, ...)")
    bench.add_argument("--experiences", type=int, default=5, help="experiences per domain")
    bench.add_argument("--batch-size", type=int, default=32, help="training batch size")
    bench.add_argument(
        "--param",
        action="append",
        default=[],
        type=_param,
        metavar="NAME=VALUE",
        help="a strategy parameter (repeatable)",
    )
    bench.add_argument("--out", type=Path, default=None, help="output folder (default runs/...)")
    bench.add_argument(
        "--save-model",
        action="store_true",
        help="also write the last seed's model as model.safetensors",
    )
    bench.add_argument(
        "--ablate-layers",
        default=None,
        metavar="K1,K2,...",
        help="run each strategy once per 'layers' value (writes OUT/<strategy>-k<K>/)",
    )
    bench.add_argument("--quiet", action="store_true", help="no progress bars")
    report = sub.add_parser("report", help="figures and a markdown table from saved results")
    report.add_argument("run_dir", type=Path, help="a folder with results.json files below it")
    report.add_argument("--out", type=Path, default=None, help="output folder (default RUN_DIR)")
    return parser


def cmd_list() -> int:
    for kind in ("strategies", "modalities", "benchmarks"):
        table = getattr(plugins, kind)()
        print(f"{kind}:")
        for name, item in table.items():
            print(f"  {name:<14} {item.description}  [{plugins.plugin_origin(item)}]")
    print("reports:")
    for name, module in plugins.report_plugins().items():
        print(f"  {name:<14} figures for clfusion report  [{module}]")
    return 0


def _fmt(ms: dict[str, float]) -> str:
    return f"{ms['mean']:6.2f} ± {ms['std']:5.2f}"


def print_table(result: dict[str, Any]) -> None:
    """The human-readable summary of one results.json."""
    print(f"\n{result['strategy']} on {result['benchmark']}, seeds {result['seeds']}")
    for dom in result["domains"]:
        a_t = result["a_t"][dom]
        per_exp = " ".join(f"{sum(col) / len(col):5.1f}" for col in zip(*a_t, strict=True))
        print(f"  A_T[{dom:<10}] {_fmt(result['A_T'][dom])}   a_t: {per_exp}")
        print(f"  final[{dom:<8}] {_fmt(result['final'][dom])}")
    print(f"  A_D            {_fmt(result['A_D'])}")
    print(f"  fused          {_fmt(result['fused'])}")
    print(f"  forgetting     {_fmt(result['forgetting'])}")
    print(
        f"  memory         {result['memory_bytes'] / 1e6:.2f} MB   "
        f"stream {result['seconds']['mean']:.2f} s/seed   prepare {result['prepare_seconds']:.1f} s"
    )


def _write_json(path: Path, obj: Any) -> None:
    """Write to a temporary file then rename, so a crash never leaves half a results file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=True))
    tmp.replace(path)


def cmd_bench(args: argparse.Namespace) -> int:
    from clfusion import compare
    from clfusion.runner import prepare, run_seed, summarise

    if args.seeds < 1 or args.experiences < 1 or args.batch_size < 1:
        raise UsageError("--seeds, --experiences and --batch-size must be at least 1")
    jobs = compare.plan_runs(args.strategy, args.ablate_layers, dict(args.param))
    if args.data is not None:
        if not args.data.exists():
            raise UsageError(f"data not found: {args.data}")
        bench_name = args.benchmark or "folder"
    else:
        bench_name = args.benchmark or "av-digits"
    benchmark = plugins.lookup("benchmarks", bench_name)
    if benchmark.needs_data and args.data is None:
        raise UsageError(f"benchmark {bench_name!r} needs --data DIR")
    single = len(jobs) == 1 and args.ablate_layers is None
    tag = jobs[0][0] if single else ("all" if args.strategy.strip() == "all" else "compare")
    out = args.out or Path("runs") / f"{bench_name}-{tag}-{time.strftime('%Y%m%d-%H%M%S')}"
    progress = not args.quiet
    source = benchmark.build(args.data, 0)
    layers = {int(getattr(cls.from_params(p), "layers", 1)) for _, cls, p, _ in jobs}
    prepared = prepare(source, layers, progress=progress)
    for note in prepared.notes:
        print(note, file=sys.stderr)
    results, labels = [], []
    for label, cls, params, ablation in jobs:
        per_seed = []
        model = None
        for seed in range(args.seeds):
            model = compare.seeded(cls, params, seed)
            per_seed.append(
                run_seed(
                    model,
                    prepared,
                    seed,
                    n_experiences=args.experiences,
                    batch_size=args.batch_size,
                    progress=progress,
                    run_info={"strategy": cls.name, "benchmark": bench_name},
                )
            )
        recorded = cls.from_params(params).get_params()
        result = summarise(cls.name, bench_name, recorded, per_seed, prepared)
        if ablation is not None:
            result["ablation"] = ablation
        folder = out if single else out / label
        _write_json(folder / "results.json", result)
        if args.save_model:
            model.save(folder / "model.safetensors")
        results.append(result)
        labels.append(label)
        if not single:
            print(f"{label}: A_D {result['A_D']['mean']:.2f}", file=sys.stderr)
    if single:
        print_table(results[0])
        print(f"\nwrote {out / 'results.json'}")
        return 0
    table = compare.markdown(results, labels)
    seeds = ", ".join(str(s) for s in range(args.seeds))
    md = f"# {bench_name}: comparison over seeds {seeds}\n\nmean ± std over seeds, percent\n\n"
    tmp = out / "comparison.md.tmp"
    tmp.write_text(md + table)
    tmp.replace(out / "comparison.md")
    print(f"\n{bench_name}, seeds [{seeds}] (mean ± std over seeds, percent)")
    print(compare.text(results, labels))
    print(
        f"wrote {out}/<strategy>/results.json for {len(results)} runs and {out / 'comparison.md'}"
    )
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from clfusion.report import write_report

    written = write_report(args.run_dir, args.out)
    for path in written:
        print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command == "list":
            return cmd_list()
        if args.command == "report":
            return cmd_report(args)
        return cmd_bench(args)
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
