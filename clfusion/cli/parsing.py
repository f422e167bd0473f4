"""What the commands' parsers share: one-line errors, the defaults shown in ``--help``,
``--param``/``--noise`` values and the stream options of ``bench`` and ``tune``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from clfusion.core.errors import UsageError
from clfusion.core.threads import DEFAULT_THREADS


class Help(argparse.HelpFormatter):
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


class Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (no usage dump) and exits 2, and no option is
    taken from an abbreviation: ``--seed 3`` silently meant ``--seeds 3``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", Help)
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def param(text: str) -> tuple[str, Any]:
    """``name=value`` with value parsed as JSON where possible (numbers, true/false)."""
    if "=" not in text:
        raise UsageError(f"--param takes name=value, got {text!r}")
    name, value = text.split("=", 1)
    try:
        return name.strip(), json.loads(value)
    except json.JSONDecodeError:
        return name.strip(), value


def noise(text: str) -> tuple[str, float]:
    """``DOMAIN=SIGMA``: Gaussian noise of std SIGMA on that domain's prepared inputs."""
    name, sep, value = text.rpartition("=")
    try:
        sigma = float(value)
    except ValueError:
        sigma = float("nan")
    if not sep or not name.strip() or not (sigma >= 0 and sigma != float("inf")):
        raise UsageError(f"--noise takes DOMAIN=SIGMA with SIGMA a number >= 0, got {text!r}")
    return name.strip(), sigma


def add_config_option(cmd: argparse.ArgumentParser) -> None:
    """``--config FILE``: the command's options from a YAML or JSON mapping
    (:mod:`clfusion.cli.config`), so a run (``bench``'s ``config.json``), a tuning and the
    model fitted from its result are all written down the same way."""
    cmd.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="options from a YAML or JSON file (a bench run's config.json repeats it); flags "
        "given here win",
    )


def add_param_options(cmd: argparse.ArgumentParser, parse: Any, metavar: str) -> None:
    """``--param`` (repeatable, parsed by ``parse``) and ``--params FILE``: a strategy's
    parameters, as ``bench`` and ``fit`` take them."""
    cmd.add_argument(
        "--param",
        action="append",
        default=[],
        type=parse,
        metavar=metavar,
        help="a strategy parameter (repeatable; wins over --params)",
    )
    cmd.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE",
        help="strategy parameters from a JSON file (tune's best_params.json)",
    )


def add_stream_options(cmd: argparse.ArgumentParser) -> None:
    """Options shared by ``bench`` and ``tune``: what stream, and which SSL protocol."""
    from clfusion.experiment.stream import PRETRAIN_PROTOCOLS

    cmd.add_argument(
        "--benchmark",
        default=None,
        help="a registered benchmark (default: the one that declares itself the default; as "
        "shipped, av-digits)",
    )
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
    cmd.add_argument(
        "--classes-per-experience",
        type=int,
        default=None,
        metavar="N",
        help="instead of --experiences: experiences of N classes each, as many as the classes "
        "allow (the last one smaller where they do not divide)",
    )
    cmd.add_argument(
        "--domain-order",
        default=None,
        metavar="NAME[,NAME]",
        help="the domains in the order the stream learns them, each once (default: the "
        "data's own order); the authors' code learns the signal domain first",
    )
    cmd.add_argument("--batch-size", type=int, default=32, help="training batch size")
    add_ssl_options(cmd)
    cmd.add_argument(
        "--threads",
        type=int,
        default=DEFAULT_THREADS,
        help=f"torch and BLAS threads in all (default {DEFAULT_THREADS}: more oversubscribe "
        "the cores as soon as another job runs; tune shares them among --workers); part of "
        "the extractor cache key and of results.json",
    )
    cmd.add_argument("--quiet", action="store_true", help="no progress bars")


def add_ssl_options(cmd: argparse.ArgumentParser) -> None:
    """``--ssl`` and the options only a semi-supervised protocol takes."""
    from clfusion.experiment.ssl import DEFAULT_LABELED, PROTOCOLS, ROUTINGS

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


def ssl_config(args: argparse.Namespace) -> Any:
    """``--ssl`` and its options as an :class:`~clfusion.experiment.ssl.SSLConfig`; an option
    that needs ``--ssl`` without it is one line."""
    from clfusion.experiment.ssl import DEFAULT_LABELED, SSLConfig, parse_domains

    extras = (args.ssl_domains, args.unlabeled)
    if args.ssl == "none" and (extras != (None, None) or args.labeled != DEFAULT_LABELED):
        raise UsageError(
            "--labeled, --ssl-domains and --unlabeled need --ssl random or --ssl unseen"
        )
    routing = args.unlabeled or "pool"
    return SSLConfig(args.ssl, args.labeled, parse_domains(args.ssl_domains), routing)
