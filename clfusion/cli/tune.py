"""``clfusion tune``: the parser and a thin caller of :mod:`clfusion.tune.study`, whose every
trial is a :class:`clfusion.Experiment` on a validation split of the training rows."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from clfusion.cli.parsing import add_config_option, add_stream_options, ssl_config
from clfusion.core.errors import UsageError

if TYPE_CHECKING:
    from clfusion.experiment.experiment import Experiment


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """``tune`` and its options."""
    tune = sub.add_parser("tune", help="search strategy parameters with Optuna (validation split)")
    tune.add_argument(
        "--strategy", default=None, help="a registered strategy name (here or in --config)"
    )
    add_config_option(tune)
    add_stream_options(tune)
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
    _storage_options(tune)
    return tune


def _storage_options(tune: argparse.ArgumentParser) -> None:
    """Where the study lives, how many workers share it, where the best parameters go."""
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
        help="output folder (default runs/tune-BENCHMARK-STRATEGY): best_params.json, the "
        "trials table trials.csv and the figures history.png and importance.png",
    )


def cmd_tune(args: argparse.Namespace) -> int:
    """Check everything as the trials' experiments will, then run the study and print the
    best trial."""
    from clfusion.experiment.experiment import Experiment
    from clfusion.tune import space as tune_space
    from clfusion.tune import study as tune

    if args.strategy is None:
        raise UsageError("tune needs --strategy (or 'strategy' in --config)")
    for name in ("trials", "workers", "threads"):
        value = getattr(args, name)
        if value < 1:
            raise UsageError(f"--{name} must be an integer of at least 1, got {value!r}")
    space, fixed = tune_space.parse_space(args.param)
    exp = Experiment(
        args.strategy,
        args.benchmark,
        data=args.data,
        params=fixed,
        seeds=args.seeds,
        experiences=args.experiences,
        classes_per_experience=args.classes_per_experience,
        domain_order=args.domain_order,
        batch_size=args.batch_size,
        ssl=ssl_config(args),
        pretrain=args.pretrain,
        split="validation",
    )
    from clfusion.experiment.ssl import ignores_unlabeled_note

    note = ignores_unlabeled_note(exp.strategy_cls, exp.ssl)
    if note:
        print(f"clfusion: note: {note}", file=sys.stderr)
    for params in tune_space.corner_params(space, fixed):
        exp.strategy_cls.from_params(params)  # a bound the strategy refuses fails now
    best = tune.run(_job(args, exp, space, fixed), workers=args.workers, progress=not args.quiet)
    _print_best(best, space)
    return 0


def _print_best(best: dict[str, Any], space: dict) -> None:
    """The best trial (its validation A_D as mean ± std over its seeds), the files written and
    why a figure is missing."""
    from clfusion.core.formatting import mean_std
    from clfusion.experiment.metrics import mean_std as summarise

    per_seed = best.get("A_D_per_seed")
    a_d = summarise(per_seed) if per_seed else {"mean": best["value"], "std": None}
    shown = ", ".join(f"{k}={v}" for k, v in best["params"].items() if k in space)
    print(
        f"\nbest of {best['complete_trials']} trials (study {best['study']!r} in "
        f"{best['storage']}): trial {best['trial']}, validation A_D {mean_std(a_d)}"
    )
    print(f"  {shown}")
    print(f"\nwrote {best['path']}  (use: clfusion bench or fit --params {best['path']} ...)")
    for path in best.get("history", []):
        print(f"wrote {path}")
    for note in best.get("history_notes", []):
        print(f"clfusion: note: {note}", file=sys.stderr)


def _job(args: argparse.Namespace, exp: Experiment, space: dict, fixed: dict) -> Any:
    """The study's settings (what every worker process rebuilds its experiments from)."""
    from clfusion.experiment import comparison
    from clfusion.tune import study as tune

    label = comparison.folder_label(args.strategy)
    ssl = exp.ssl
    return tune.TuneJob(
        strategy=args.strategy,
        benchmark=exp.benchmark,
        data=str(exp.data) if exp.data is not None else None,
        space=space,
        fixed=fixed,
        trials=args.trials,
        seeds=args.seeds,
        experiences=args.experiences,
        classes_per_experience=args.classes_per_experience,
        domain_order=args.domain_order,
        batch_size=args.batch_size,
        pretrain=args.pretrain,
        ssl={
            "protocol": ssl.protocol,
            "labeled": ssl.labeled,
            "domains": list(ssl.domains) if ssl.domains is not None else None,
            "unlabeled": ssl.unlabeled,
        },
        storage=args.storage,
        study=args.study or f"tune-{args.strategy}-{exp.benchmark}",
        out=str(args.out or Path("runs") / f"tune-{exp.benchmark}-{label}"),
        sampler_seed=args.sampler_seed,
        threads=args.threads,
    )
