"""The pretrained backbone (``vision-backbone``) against the from-scratch CNN (``vision``) on
av-digits, at one thread: accuracy and per-frame cost (docs/backbone.md).

``accuracy`` runs ``clfusion bench --strategy exfecam`` on the vendored av-digits manifest
twice, through two copies of it that differ only in the vision rows' ``modality`` column
(``vision`` or ``vision-backbone``; the files are links to the vendored ones, so the splits,
the stream and the test rows are the benchmark's own), and stores each run's results.json as
``docs/results/backbone-av-digits/LABEL.json``. ``--size`` adds a backbone run at another input
side (``CLFUSION_BACKBONE_SIZE``).

``cost`` times one camera frame (a 640x480 RGB image made from a vendored digit) through each
extractor as the ROS classifier runs it, one frame at a time: ``prepare`` (resize, normalise)
and the features of the last ``k`` blocks (exfecam's default ``layers``), median and 95th
percentile over ``--frames`` frames after a warm-up, and writes ``perf/backbone-cost.json``.

    python tools/backbone_study.py cost
    python tools/backbone_study.py accuracy --size 224 --size 128
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
AV = ROOT / "benchmarks" / "data" / "av_digits"
RESULTS = ROOT / "docs" / "results" / "backbone-av-digits"
COST = ROOT / "perf" / "backbone-cost.json"
#: exfecam's default ``layers``: the features the stream and the ROS classifier use
LAYERS = 2
#: input sides timed by ``cost`` (224 is EfficientNet-Lite0's own)
SIZES = (224, 192, 160, 128, 96)
#: a 20 Hz camera leaves this many milliseconds a frame
FRAME_BUDGET_MS = 50.0


def _manifest(folder: Path, modality: str) -> Path:
    """A copy of the av-digits manifest whose vision rows name ``modality``, beside links to
    the vendored files."""
    folder.mkdir(parents=True)
    for sub in ("vision", "audio"):
        os.symlink(AV / sub, folder / sub)
    rows = list(csv.DictReader((AV / "manifest.csv").read_text().splitlines()))
    with open(folder / "manifest.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {**row, "modality": modality if row["domain"] == "vision" else row["modality"]}
            )
    return folder


def _bench(data: Path, out: Path, env: dict[str, str]) -> dict:
    """One ``clfusion bench`` run of exfecam on ``data`` at one thread; its results.json."""
    cmd = [sys.executable, "-m", "clfusion.cli", "bench", "--data", str(data), "--strategy",
           "exfecam", "--threads", "1", "--quiet", "--out", str(out)]  # fmt: skip
    subprocess.run(cmd, check=True, env={**os.environ, **env})
    return json.loads((out / "results.json").read_text())


def accuracy(sizes: list[int]) -> None:
    """The CNN's run and one backbone run per side, stored under :data:`RESULTS`."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        runs = {"cnn-32": (_manifest(base / "cnn", "vision"), {})}
        backbone = _manifest(base / "backbone", "vision-backbone")
        for size in sizes:
            runs[f"lite0-{size}"] = (backbone, {"CLFUSION_BACKBONE_SIZE": str(size)})
        for label, (data, env) in runs.items():
            started = time.perf_counter()
            result = _bench(data, base / "runs" / label, env)
            shutil.copy(base / "runs" / label / "results.json", RESULTS / f"{label}.json")
            final = result["final"]["vision"]["mean"]
            print(f"{label}: final vision {final:.2f}% ({time.perf_counter() - started:.0f} s)")


def _frame() -> np.ndarray:
    """A 640x480 RGB camera frame: a vendored digit enlarged, as a camera would deliver it."""
    import cv2

    digit = cv2.imread(str(sorted((AV / "vision").glob("*.png"))[0]), cv2.IMREAD_GRAYSCALE)
    big = cv2.resize(digit, (640, 480), interpolation=cv2.INTER_LINEAR)
    return np.repeat(big[:, :, None], 3, axis=2)


def _time(modality, extractor, frame: np.ndarray, frames: int) -> dict:
    """Median and 95th percentile (ms) of prepare, features and both, one frame at a time:
    wall-clock time, and the thread's CPU time (what the frame costs a core of its own, which
    a shared machine's load does not inflate as it does the wall clock)."""
    times: dict[str, list[float]] = {"prepare": [], "features": [], "frame": [], "frame_cpu": []}
    for i in range(frames + 5):  # five warm-up frames
        c0, t0 = time.thread_time(), time.perf_counter()
        X = modality.prepare([frame], None)  # neither vision modality learns statistics
        t1 = time.perf_counter()
        extractor.features(X, LAYERS)
        t2, c2 = time.perf_counter(), time.thread_time()
        if i >= 5:
            for key, value in zip(times, (t1 - t0, t2 - t1, t2 - t0, c2 - c0), strict=True):
                times[key].append(1000 * value)
    return {
        key: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
        for key, v in times.items()
    }


def _extractor(name: str, size: int | None):
    """The modality and its frozen extractor (the CNN with its initial weights: its cost does
    not depend on what it learned)."""
    from clfusion.core import registry
    from clfusion.experiment.extractor import Extractor, pretrain

    if size is not None:
        os.environ["CLFUSION_BACKBONE_SIZE"] = str(size)
    modality = registry.lookup("modalities", name)
    if name == "vision":
        import torch

        torch.manual_seed(0)
        blocks, _ = modality.build_network((3, modality.size, modality.size), 6)
        return modality, Extractor(name, blocks.eval())
    X = modality.prepare([_frame()], None)
    return modality, pretrain(modality, X, np.zeros(0, np.int64))


def _cpu() -> str:
    """The processor's model name (Linux), else what :mod:`platform` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cost(frames: int) -> None:
    """Per-frame milliseconds of the CNN and of the backbone at each of :data:`SIZES`."""
    import torch

    torch.set_num_threads(1)
    frame = _frame()
    rows = {}
    for name, size in [("vision", None)] + [("vision-backbone", s) for s in SIZES]:
        modality, extractor = _extractor(name, size)
        label = "cnn-32" if size is None else f"lite0-{size}"
        rows[label] = {
            "modality": name,
            "side": modality.size,
            **_time(modality, extractor, frame, frames),
        }
        row = rows[label]
        row["keeps_up_20hz"] = row["frame_cpu"]["p95"] <= FRAME_BUDGET_MS
        wall, cpu = row["frame"]["median"], row["frame_cpu"]["median"]
        print(f"{label}: {wall:.1f} ms/frame wall, {cpu:.1f} ms CPU (median)")
    record = {
        "what": "one 640x480 RGB frame: prepare + features of the last 2 blocks, batch of 1",
        "keeps_up_20hz": "the frame's CPU time, 95th percentile, within frame_budget_ms",
        "threads": torch.get_num_threads(), "frames": frames, "layers": LAYERS,
        "frame_budget_ms": FRAME_BUDGET_MS, "torch": torch.__version__,
        "cpu": _cpu(),
        "load_average_1_5_15": list(os.getloadavg()), "extractors": rows,
    }  # fmt: skip
    COST.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {COST.relative_to(ROOT)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("accuracy").add_argument("--size", type=int, action="append")
    sub.add_parser("cost").add_argument("--frames", type=int, default=100)
    args = parser.parse_args(argv)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    if args.what == "accuracy":
        accuracy(args.size or [224])
    else:
        cost(args.frames)
    return 0


if __name__ == "__main__":
    sys.exit(main())
