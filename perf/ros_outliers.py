"""How often ``ros learn``'s outlier rule (``clfusion/ros/outliers.py``) leaves out a failed
grasp, and how often a good one, on the vendored iCub grasps.

A model is fitted as ``tests/test_ros.py`` fits it (three objects learned, three pre-training
only). For every other object (the ones a robot would learn on the spot) and every run of
``--windows`` consecutive trials of it: the windows alone (any window left out is a good grasp
lost) and the same windows with one grasp of ``none`` (the finger closed on nothing) put in
the middle (is it the one left out?). Features are the model's extractors on each grasp's
series, as the node extracts them at a window's close. Counts, so the result does not depend
on the machine's load.

    OMP_NUM_THREADS=1 python perf/ros_outliers.py --out perf/ros-outliers.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OTHERS = ("book", "empty_vitamin_water", "full_coke", "full_vitamin_water", "med_vitamin_water")


def measure(windows: int, model_root: Path) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    from realdata import _grasps, icub_grasp
    from roshelp import fit_icub

    from clfusion import Model
    from clfusion.ros.outliers import outlier_windows
    from clfusion.ros.windows import Window

    model = Model.load(fit_icub(model_root).model)
    domains = ["encoders", "taxels"]

    def window(name: str, i: int) -> Window:
        grasp, w = icub_grasp(name), Window(i, 0.0)
        for d, cols in (("encoders", slice(0, 9)), ("taxels", slice(14, 74))):
            w.features[d] = model.domains[d].features([grasp[:, cols]], model.layers, [name])
        return w

    g = _grasps()

    def trials(obj: str) -> list[int]:
        return sorted(int(t) for t in g["trial"][g["object"] == obj])

    empties = [window(f"none_{t}", 100 + t) for t in trials("none")]
    clean_sets = lost = 0
    caught = missed_and_lost = tried = 0
    for obj in OTHERS:
        grasps = [window(f"{obj}_{t}", t) for t in trials(obj)]
        for k, start in enumerate(range(0, len(grasps) - windows + 1, windows)):
            good = grasps[start : start + windows]
            clean_sets += 1
            lost += len(outlier_windows(good, domains))
            mixed = [*good[: windows // 2], empties[k % len(empties)], *good[windows // 2 :]]
            out = outlier_windows(mixed, domains)
            tried += 1
            caught += windows // 2 in out
            missed_and_lost += len(out - {windows // 2})
    return {
        "windows_per_set": windows,
        "objects": list(OTHERS),
        "clean_sets": clean_sets,
        "good_windows_left_out_of_clean_sets": lost,
        "good_windows_in_clean_sets": clean_sets * windows,
        "sets_with_a_failed_grasp": tried,
        "failed_grasp_left_out": caught,
        "good_windows_left_out_beside_it": missed_and_lost,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=6, help="windows recorded per label")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from clfusion.core.threads import limit_threads

    limit_threads(1)
    with tempfile.TemporaryDirectory(prefix="clfusion-ros-outliers-") as tmp:
        result = measure(args.windows, Path(tmp))
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        from clfusion.core.files import atomic_write

        atomic_write(args.out, text + "\n")


if __name__ == "__main__":
    main()
