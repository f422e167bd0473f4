"""The ``clfusion`` command: ``list`` plugins, ``bench`` strategies, ``report`` saved results,
``tune`` a strategy's parameters on a validation split.

Every user error is one line on stderr and a non-zero exit (2 for bad arguments, 1 for bad
data); tracebacks are for bugs only.
"""

from __future__ import annotations

import argparse
import errno
import json
import sys
from pathlib import Path
from typing import Any

from clfusion.cli.parsing import Parser, noise, param
from clfusion.core.errors import ClfusionError, UsageError


def build_parser() -> argparse.ArgumentParser:
    """The parser: one small builder per command (each in the command's own module)."""
    from clfusion import __version__
    from clfusion.cli import bench, model, ros, tune

    summary = " ".join(__doc__.split("\n\n")[0].split()).replace("``", "")
    parser = Parser(prog="clfusion", description=summary)
    parser.add_argument("--version", action="version", version=f"clfusion {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    sub.add_parser(
        "list", help="installed plugins: strategies, modalities, benchmarks, reports, loggers"
    )
    bench.add_parser(sub)
    report = sub.add_parser("report", help="figures and a markdown table from saved results")
    report.add_argument("run_dir", type=Path, help="a folder with results.json files below it")
    report.add_argument("--out", type=Path, default=None, help="output folder (default RUN_DIR)")
    model.add_commands(sub, param)
    ros.add_commands(sub)
    parser.commands = sub.choices  # type: ignore[attr-defined]  # --config resolves against them
    tune.add_parser(sub)
    return parser


def cmd_report(args: argparse.Namespace) -> int:
    from clfusion.report.writer import write_report

    written, failures = write_report(args.run_dir, args.out)
    for path in written:
        print(f"wrote {path}")
    for failure in failures:
        print(f"clfusion: error: {failure}", file=sys.stderr)
    return 1 if failures else 0


#: the commands that take ``--config FILE`` (:mod:`clfusion.cli.config`)
CONFIGURED = ("bench", "fit", "tune")


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, dict[str, Any]]:
    """The arguments, a ``--config`` file's options taken as defaults that flags override;
    and, for ``bench``, every resolved option (what its run folder's ``config.json`` holds)."""
    from clfusion.cli import config

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command not in CONFIGURED:
        return args, {}
    command = parser.commands[args.command]  # type: ignore[attr-defined]
    if args.config is not None:
        converters = {"param": _config_params, "noise": _config_noise}
        if args.command == "tune":  # tune's --param are NAME=LOW:HIGH strings, kept as text
            converters = {"param": _config_space}
        command.set_defaults(**config.defaults(args.config, command, converters))
        args = parser.parse_args(argv)
    return args, config.resolved(args, command) if args.command == "bench" else {}


def _config_params(value: Any) -> list[tuple[str, Any]]:
    """A config's ``param``: a mapping (as config.json writes it) or ``NAME=VALUE`` strings."""
    if isinstance(value, dict):
        return list(value.items())
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return [param(v) for v in value]
    raise UsageError(f"--config: param must be a mapping of strategy parameters, got {value!r}")


def _config_space(value: Any) -> list[str]:
    """A tune config's ``param``: a mapping of name to a range (``"0.1:10:log"``), choices
    (``"a|b"``) or a fixed value, or the flags' ``NAME=...`` strings."""
    if isinstance(value, dict):
        return [f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in value.items()]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise UsageError(f"--config: param must be a mapping of name to range or value, got {value!r}")


def _config_noise(value: Any) -> list[tuple[str, float]]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list):
        raise UsageError(f"--config: noise must be a list of DOMAIN=SIGMA, got {value!r}")
    return [noise(str(v)) for v in value]


def _close_bars() -> None:
    """Close every progress bar still open, so a message printed next starts on a line of its
    own: an error raised inside a loop leaves its bar drawn without a newline (tqdm closes it
    only when the iterator is collected), and the message would be glued to it. Each bar is
    left on its line where it stopped (how far the work got), not erased: erasing is a
    carriage return, which a log file keeps on the error's line."""
    if "tqdm" not in sys.modules:  # no bar was ever made: nothing to close
        return
    from tqdm import tqdm

    for bar in sorted(getattr(tqdm, "_instances", ()), key=lambda b: getattr(b, "pos", 0)):
        try:
            bar.leave = True
            bar.close()
        except Exception:  # a bar of a half-torn-down stream must not hide the error
            pass


def main(argv: list[str] | None = None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else argv
        if argv[:1] == ["ros"]:  # ROS remappings and private params are rospy's, not ours
            from clfusion.cli.ros import strip_ros_args

            argv = strip_ros_args(argv)
        args, options = parse_args(argv)
        if args.command == "list":
            from clfusion.cli.listing import cmd_list

            return cmd_list()
        if args.command == "report":
            return cmd_report(args)
        if args.command == "tune":
            from clfusion.cli.tune import cmd_tune

            return cmd_tune(args)
        if args.command == "ros":
            from clfusion.cli import ros as ros_cli

            return ros_cli.run(args)
        if args.command in ("fit", "predict", "learn", "merge"):
            from clfusion.cli import model as model_cli

            return model_cli.run(args)
        from clfusion.cli.bench import cmd_bench

        return cmd_bench(args, options, argv)
    except UsageError as exc:
        _close_bars()
        print(f"clfusion: error: {exc}", file=sys.stderr)
        return 2
    except ClfusionError as exc:
        _close_bars()
        print(f"clfusion: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        _close_bars()
        print("clfusion: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head: not an error worth a traceback
        sys.stderr.close()
        return 1
    except OSError as exc:  # the disk, not the data: full, read-only, not allowed, not there
        print(f"clfusion: error: {os_error_line(exc)}", file=sys.stderr)
        return 1


#: what to do about the operating system's errors a command meets, by errno
_ADVICE = {
    errno.ENOSPC: "free some space or write elsewhere",
    errno.EDQUOT: "free some space (the disk quota is used up) or write elsewhere",
    errno.EROFS: "write elsewhere or make the file system writable",
    errno.EACCES: "check the permissions of the file and its folder, or write elsewhere",
    errno.EPERM: "check the permissions of the file and its folder, or write elsewhere",
    errno.ENOENT: "check the path",
    errno.ENOTDIR: "check the path: a part of it is a file, not a folder",
    errno.EISDIR: "name a file, not a folder",
    errno.EFBIG: "the file is over the file system's or this process's limit: write elsewhere",
    errno.EIO: "the disk or the network file system failed: check it, or write elsewhere",
}


def os_error_line(exc: OSError) -> str:
    """An ``OSError`` in one line: the path, what went wrong, what to do. Nothing was harmed
    by it: every file is written beside its target and renamed over it only when whole."""
    where = exc.filename if exc.filename is not None else None
    if where is not None and exc.filename2 is not None:
        where = f"{where} -> {exc.filename2}"
    what = exc.strerror or str(exc) or type(exc).__name__
    advice = _ADVICE.get(exc.errno) if exc.errno is not None else None
    line = f"{where}: {what}" if where is not None else what
    line = f"{line}; {advice}" if advice else line
    return line.replace("\r", "\\r").replace("\n", "\\n")  # one line, whatever a path holds


if __name__ == "__main__":
    sys.exit(main())
