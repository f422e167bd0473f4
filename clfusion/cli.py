"""The ``clfusion`` command: ``list`` what is installed, ``bench`` a strategy on a benchmark.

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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="clfusion", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="registered strategies, modalities and benchmarks")
    bench = sub.add_parser("bench", help="run strategies over a benchmark stream")
    bench.add_argument("--strategy", required=True, help="a registered strategy name")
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
    bench.add_argument(
        "--noise",
        type=_noise,
        action="append",
        default=[],
        metavar="DOMAIN=SIGMA",
        help="add Gaussian noise of std SIGMA (units of the prepared input, 0-1 for tactile) to "
        "DOMAIN's train and test inputs, not its pre-training inputs",
    )
    bench.add_argument("--out", type=Path, default=None, help="output folder (default runs/...)")
    bench.add_argument(
        "--save-model",
        action="store_true",
        help="also write the last seed's model as model.safetensors",
    )
    bench.add_argument("--quiet", action="store_true", help="no progress bars")
    return parser


def cmd_list() -> int:
    for kind in ("strategies", "modalities", "benchmarks"):
        table = getattr(plugins, kind)()
        print(f"{kind}:")
        for name, item in table.items():
            print(f"  {name:<14} {item.description}  [{plugins.plugin_origin(item)}]")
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
    for dom, runs in result.get("fused_a_t", {}).items():
        per_exp = " ".join(f"{sum(col) / len(col):5.1f}" for col in zip(*runs, strict=True))
        print(f"  fused a_t[{dom}] {per_exp}")
    print(f"  A_D            {_fmt(result['A_D'])}")
    print(f"  fused          {_fmt(result['fused'])}")
    print(f"  forgetting     {_fmt(result['forgetting'])}")
    print(
        f"  memory         {result['memory_bytes'] / 1e6:.2f} MB   "
        f"stream {result['seconds']['mean']:.2f} s/seed   prepare {result['prepare_seconds']:.1f} s"
    )


def cmd_bench(args: argparse.Namespace) -> int:
    from clfusion.runner import prepare, run_seed, summarise
    from clfusion.strategy import Strategy

    if args.seeds < 1 or args.experiences < 1 or args.batch_size < 1:
        raise UsageError("--seeds, --experiences and --batch-size must be at least 1")
    if len(args.noise) > 1:
        raise UsageError("--noise may be given once (one noisy domain per run)")
    strategy_cls: type[Strategy] = plugins.lookup("strategies", args.strategy)
    params = dict(args.param)
    strategy_cls.from_params(params)  # reject bad parameters before any work
    if args.data is not None:
        if not args.data.exists():
            raise UsageError(f"data not found: {args.data}")
        bench_name = args.benchmark or "folder"
    else:
        bench_name = args.benchmark or "av-digits"
    benchmark = plugins.lookup("benchmarks", bench_name)
    if benchmark.needs_data and args.data is None:
        raise UsageError(f"benchmark {bench_name!r} needs --data DIR")
    out = (
        args.out or Path("runs") / f"{bench_name}-{args.strategy}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    progress = not args.quiet
    source = benchmark.build(args.data, 0)
    layers = int(getattr(strategy_cls.from_params(params), "layers", 1))
    prepared = prepare(
        source, {layers}, progress=progress, noise=args.noise[0] if args.noise else None
    )
    for note in prepared.notes:
        print(note, file=sys.stderr)
    per_seed = []
    model = None
    for seed in range(args.seeds):
        model = strategy_cls.from_params(params)
        per_seed.append(
            run_seed(
                model,
                prepared,
                seed,
                n_experiences=args.experiences,
                batch_size=args.batch_size,
                progress=progress,
                run_info={"strategy": args.strategy, "benchmark": bench_name},
            )
        )
    result = summarise(args.strategy, bench_name, model.get_params(), per_seed, prepared)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(result, indent=2, allow_nan=True))
    tmp.replace(out / "results.json")
    if args.save_model:
        model.save(out / "model.safetensors")
    print_table(result)
    print(f"\nwrote {out / 'results.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command == "list":
            return cmd_list()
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


if __name__ == "__main__":
    sys.exit(main())
