"""Mutation testing over the modules that hold the numbers (docs/reliability.md).

mutmut (the ``test`` extra) copies ``clfusion/`` to ``mutants/``, changes one operator,
constant or argument at a time in the modules below and runs, for each change, the tests of
``[tool.mutmut]``'s fast selection that execute the changed function. A mutant no test notices
*survives*: either a gap in the tests or an equivalent mutant (one no behaviour can show).

    python tools/mutation.py                      # every module below (about 25 min, 1 core)
    python tools/mutation.py metrics prototypes   # some of them
    python tools/mutation.py --jobs 2 ssl         # more mutmut workers (default 1)

Prints per module the mutants, how many were killed, survived or had no covering test, and
each survivor's name (``mutmut show NAME`` prints its diff). Results are kept in
``mutants/`` (a later run re-checks only the mutants whose function or tests changed).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

#: module -> the mutant names (fnmatch patterns) mutmut runs for it. The unknown flag is the
#: calibration, the p-values and the flag in ``Model`` and its twin in the ROS window predictor;
#: the rest of model.py and windows.py is not in scope (their mutants are generated, never run).
MODULES = {
    "metrics": ["clfusion.experiment.metrics.*"],
    "stream": ["clfusion.experiment.stream.*"],
    "prototypes": ["strategies.common.prototypes.*"],
    "ssl": ["clfusion.experiment.ssl.*"],
    "bundle": ["clfusion.core.bundle.*"],
    "resume": ["clfusion.experiment.resume.*"],
    "unknown": [
        "clfusion.experiment.fusion.x_unknown__mutmut_*",
        "clfusion.experiment.fusion.x_class_pvalues__mutmut_*",
        "clfusion.experiment.fusion.x_combine_pvalues__mutmut_*",
        "clfusion.experiment.fusion.x_known_pvalue__mutmut_*",
        "clfusion.model.model.xǁModelǁobservation_unknown__mutmut_*",
        "clfusion.model.calibration.x_calibrate__mutmut_*",
        "clfusion.model.model.xǁModelǁclassify__mutmut_*",
        "clfusion.model.model.xǁModelǁclass_pvalues__mutmut_*",
        "clfusion.ros.windows.x_predict_window__mutmut_*",
    ],
    "prepare": ["clfusion.experiment.prepare.*"],
    "recorders": ["clfusion.experiment.recorders.*"],
    "fingerprint": ["clfusion.experiment.fingerprint.*"],
    "merging": ["clfusion.model.merging.*"],
    "avalanche": ["clfusion.interop.avalanche.*"],
    "fetril": ["strategies.fetril.*"],
    "exfecam": [
        "strategies.exfecam.*",
        "strategies.common.pooling.*",
        "strategies.common.estimates.*",
        "strategies.common.holdout.*",
        "strategies.common.pseudo.*",
    ],
}
ROOT = Path(__file__).resolve().parent.parent


def results() -> dict[str, str]:
    """Every mutant's status from ``mutmut results --all true``."""
    out = subprocess.run(
        [sys.executable, "-m", "mutmut", "results", "--all", "true"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    found = {}
    for line in out.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and "__mutmut_" in name:
            found[name] = status
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument(
        "modules", nargs="*", metavar="MODULE", help=f"any of {', '.join(MODULES)} (default: all)"
    )
    parser.add_argument("--jobs", type=int, default=1, help="mutmut workers (default 1)")
    args = parser.parse_args(argv)
    modules = args.modules or list(MODULES)
    unknown = [m for m in modules if m not in MODULES]
    if unknown:
        parser.error(f"no module {unknown[0]!r}; choose from {', '.join(MODULES)}")
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
    }
    patterns = [p for m in modules for p in MODULES[m]]
    run = subprocess.run(
        [sys.executable, "-m", "mutmut", "run", "--max-children", str(args.jobs), *patterns],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    if run.returncode:
        print(f"mutmut run failed (exit {run.returncode}); run it by hand to see why")
        return run.returncode
    from fnmatch import fnmatch

    status = results()
    survivors = []
    print(f"{'module':<12}{'mutants':>8}{'killed':>8}{'survived':>10}{'no tests':>10}{'other':>7}")
    for m in modules:
        mine = {n: s for n, s in status.items() if any(fnmatch(n, p) for p in MODULES[m])}
        count = Counter(mine.values())
        other = len(mine) - count["killed"] - count["survived"] - count["no tests"]
        print(
            f"{m:<12}{len(mine):>8}{count['killed']:>8}{count['survived']:>10}"
            f"{count['no tests']:>10}{other:>7}"
        )
        survivors += [n for n, s in sorted(mine.items()) if s not in ("killed", "no tests")]
    for name in survivors:  # a mutant no selected test executes is counted, not listed
        print(f"  {status[name]}: {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
