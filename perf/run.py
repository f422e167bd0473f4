"""Speed and memory of clfusion, every figure a ratio measured in this process.

Usage: ``python perf/run.py [--threads 1] [--only SECTION,...] [--baseline fecam] [--repeats 5]
[--batch-size 32] [--strategies all]``; sections: strategies, scoring, learning, startup,
capacity, bench, plot (see perf/README.md).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tracemalloc
from pathlib import Path

from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.experiment.prepare import prepare


def _time(fn, repeats: int) -> float:
    """Median wall time of ``fn`` (the suite's one timer, in ``perf/scoring.py``)."""
    from scoring import median_time

    return median_time(fn, repeats)


def measure(strategy_cls, params: dict, domains, batch_size: int, repeats: int) -> dict:
    def learn():
        model = strategy_cls.from_params(params)
        for dom in domains:
            X, y = dom.X["train"], dom.y["train"]
            for start in range(0, len(y), batch_size):
                model.partial_fit(
                    X[start : start + batch_size], y[start : start + batch_size], dom.name
                )
            model.end_experience(dom.name)
        return model

    tracemalloc.start()
    model = learn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    learn_s = _time(learn, repeats)
    predict_s = _time(lambda: [model.predict(d.X["test"], d.name) for d in domains], repeats)
    return {"learn": learn_s, "predict": predict_s, "memory": model.memory_bytes(), "peak": peak}


def strategies(args: argparse.Namespace) -> None:
    installed = registry.strategies()
    configs = [(args.baseline, {})]
    for name in installed:
        if getattr(installed[name], "uses_inputs", False):  # they fine-tune on raw inputs
            print(f"({name} skipped: it learns from the inputs, not the frozen features)")
        elif name != args.baseline:
            configs.append((name, {}))
    if "exfecam" in installed:
        configs.append(("exfecam", {"mode": "paper"}))
    layers = {int(installed[n].from_params(p).layers) for n, p in configs}
    source = registry.lookup("benchmarks", "av-digits").build(None)
    prepared = prepare(source, layers, progress=False)
    rows = []
    for name, params in configs:
        model = installed[name].from_params(params)
        domains = prepared.domains(int(model.layers))
        try:
            took = measure(installed[name], params, domains, args.batch_size, args.repeats)
        except UsageError as exc:  # it needs what only the runner sets up (a fused layout)
            print(f"({name} skipped: {exc})")
            continue
        rows.append((name, params, took))
    base = rows[0][2]
    n_train = sum(len(d.y["train"]) for d in prepared.domains(1))
    print(
        f"av-digits: {n_train} training samples, batch {args.batch_size}, median of {args.repeats}"
    )
    print(
        f"{'strategy':<24}{'learn s':>9}{'x base':>8}{'predict s':>11}{'x base':>8}"
        f"{'memory MB':>11}{'x base':>8}{'peak MB':>9}{'x base':>8}"
    )
    for name, params, m in rows:
        label = name + ("" if not params else " " + ",".join(f"{k}={v}" for k, v in params.items()))
        print(
            f"{label:<24}{m['learn']:>9.3f}{m['learn'] / base['learn']:>8.2f}"
            f"{m['predict']:>11.3f}{m['predict'] / base['predict']:>8.2f}"
            f"{m['memory'] / 1e6:>11.2f}{m['memory'] / max(base['memory'], 1):>8.2f}"
            f"{m['peak'] / 1e6:>9.1f}{m['peak'] / max(base['peak'], 1):>8.2f}"
        )


def _print_avalanche(r: dict) -> None:
    """The Avalanche line of a scoring result (or why Avalanche was not measured)."""
    if "avalanche_s" not in r:
        print(f"    Avalanche: {r.get('avalanche', 'not measured')}")
        return
    print(
        f"    Avalanche on N={r['avalanche_rows']}: {r['avalanche_s'] * 1e3:.0f} ms, "
        f"{r['avalanche_s'] / r['ours_same_rows_s']:.0f}x ours; predictions agree on "
        f"{100 * r['prediction_agreement_with_avalanche']:.2f}%"
    )


def scoring_section(args: argparse.Namespace) -> None:
    import scoring

    print("\nscoring: factored float32 (ours) against a same-flop float32 matmul (2 N C D^2),")
    print("the direct formula (float64) and Avalanche 0.6 FeCAMClassifier.forward")
    for dim in (196, 384):
        r = scoring.scoring(10_000, 10, dim, args.repeats, args.avalanche_rows)
        print(
            f"  N={r['N']} C={r['C']} D={r['D']}: ours {r['ours_s'] * 1e3:.1f} ms, "
            f"{r['vs_matmul']:.2f}x matmul ({r['matmul_s'] * 1e3:.1f} ms), "
            f"direct {r['direct_over_ours']:.1f}x slower, same predictions as direct: "
            f"{r['same_predictions_as_direct']}"
        )
        _print_avalanche(r)

    r = scoring.scoring_thin(10_000, 10, 384, 30, args.repeats)
    print(
        f"  thin inverses (exFeCAM, {r['rows_per_class']} rows a class) N={r['N']} C={r['C']} "
        f"D={r['D']}: direct {r['direct_over_ours']:.1f}x slower, same predictions as direct: "
        f"{r['same_predictions_as_direct']}"
    )
    if "avalanche_s" in r:
        _print_avalanche(r)


def learning_section(args: argparse.Namespace) -> None:
    import scoring

    print("\nlearning: one class's online update, rows/s, ours against a dense float64 scatter")
    for rows, dim in ((64, 384), (2_000, 196), (2_000, 384)):
        r = scoring.learning(rows, dim, args.batch_size, args.repeats)
        print(
            f"  {rows} rows D={dim} batch {args.batch_size}: {r['ours_rows_per_s']:.0f} rows/s, "
            f"{r['ours_rows_per_s'] / r['dense_rows_per_s']:.2f}x dense"
        )


def startup_section(args: argparse.Namespace) -> None:
    def wall(cmd: list[str]) -> float:
        return _time(lambda: subprocess.run(cmd, check=True, capture_output=True), args.repeats)

    python = wall([sys.executable, "-c", "pass"])
    print(f"\nstart-up (median of {args.repeats}), against a bare python ({python * 1e3:.0f} ms)")
    for argv in (["--help"], ["list"]):
        cmd = [sys.executable, "-m", "clfusion.cli", *argv]
        took = wall(cmd)
        print(f"  clfusion {' '.join(argv)}: {took * 1e3:.0f} ms, {took / python:.1f}x python")


def capacity_section(args: argparse.Namespace) -> None:
    import scoring

    budget = 24 * 2**30
    print("\ncapacity: exFeCAM bytes per (domain, class), saved state and held after a")
    print("prediction (with the scorer's stacked factors), against a dense float64 scatter and")
    print("inverse (16 D^2 bytes); classes that fit in 24 GiB as held")
    for dim, rows in ((196, 30), (384, 30), (384, 1_000), (1_024, 100), (1_024, 2_000)):
        r = scoring.bytes_per_class(dim, rows)
        dense = 16 * dim * dim
        print(
            f"  D={dim} rows={rows}: saved {r['saved'] / 1e3:.0f} kB ({r['saved'] / dense:.3f}x "
            f"dense), held {r['held'] / 1e3:.0f} kB ({r['held'] / dense:.3f}x), "
            f"{int(budget // r['held'])} classes in 24 GiB (dense: {budget // dense})"
        )


def bench_section(args: argparse.Namespace) -> None:
    import endtoend

    names = None if args.strategies == "all" else args.strategies.split(",")
    phases, rows = endtoend.bench_split(names, seeds=3)
    print("\nend to end: clfusion bench on av-digits, 3 seeds, cold extractor cache; wall and CPU")
    print("seconds. Preparation (shared by every strategy and seed):")
    for phase in ("decode", "preprocess", "pretraining", "extraction", "prepare"):
        wall, cpu = phases.get(phase, (0.0, 0.0))
        label = "prepare, in all" if phase == "prepare" else phase
        print(f"  {label:<16}{wall:>7.2f} s wall {cpu:>7.2f} s CPU")
    print(f"  {'strategy':<14}{'learning s':>11}{'CPU':>7}{'evaluation s':>14}{'CPU':>7}{'A_D':>8}")
    total_w, total_c = phases["prepare"]
    for r in rows:
        print(
            f"  {r['strategy']:<14}{r['learning_s']:>11.2f}{r['learning_cpu_s']:>7.2f}"
            f"{r['evaluation_s']:>14.2f}{r['evaluation_cpu_s']:>7.2f}{r['A_D']:>8.2f}"
        )
        total_w += r["learning_s"] + r["evaluation_s"]
        total_c += r["learning_cpu_s"] + r["evaluation_cpu_s"]
    print(f"  in all (without start-up): {total_w:.1f} s wall, {total_c:.1f} s CPU")


def plot_section(args: argparse.Namespace) -> None:
    import plot

    path = Path(__file__).with_name("cost.png")
    lines = plot.plot(path)
    print(f"\ncost against classes and dimension, one thread: wrote {path}")
    print("\n".join(lines))


SECTIONS = {
    "strategies": strategies,
    "scoring": scoring_section,
    "learning": learning_section,
    "startup": startup_section,
    "capacity": capacity_section,
    "bench": bench_section,
    "plot": plot_section,
}


def main() -> None:
    from clfusion.core.threads import DEFAULT_THREADS, limit_threads

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(SECTIONS), help="sections, comma-separated")
    parser.add_argument("--threads", type=int, default=DEFAULT_THREADS)
    parser.add_argument("--baseline", default="fecam")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--avalanche-rows", type=int, default=10_000)
    parser.add_argument(
        "--strategies", default="all", help="bench section: strategies (comma-separated, or all)"
    )
    args = parser.parse_args()
    limit_threads(args.threads)
    print(f"threads: {args.threads} (torch and BLAS)")
    for name in args.only.split(","):
        SECTIONS[name.strip()](args)


if __name__ == "__main__":
    main()
