"""Re-run the stored results of docs/results/ from the commands they record, and store them again.

A change that moves every figure of a benchmark (a new pre-training objective of an extractor,
say) must not leave the docs quoting the old runs. Each stored ``results.json`` copy records the
``clfusion bench`` command that made it (``provenance.command``); this script runs each distinct
command once more, into a temporary folder (``--out`` replaced, ``--force`` added), finds in its
output the run of the same strategy and parameters, and writes it over the stored copy. Files
whose command is not a ``bench`` command (tools/ssl_runs.py's, made through ``Experiment``) are
listed, not run: re-run their own script. Up to ``--jobs`` commands run at once, one thread
each (two on the 2-core machine).

    python tools/rerun_results.py docs/results/av-digits-disjoint docs/results/ilfr-av-digits

A stored file named alone re-runs its command for its strategy only (the ``--strategy`` list
cut to the stored files'), so the fresh file records the shorter command it came from.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path


def _stored(places: list[Path]) -> dict[str, list[Path]]:
    """Each distinct recorded bench command and the stored files it made (of the folders
    named, or the files)."""
    commands: dict[str, list[Path]] = {}
    for place in places:
        for path in sorted(place.glob("*.json")) if place.is_dir() else [place]:
            command = json.loads(path.read_text())["provenance"]["command"]
            commands.setdefault(command, []).append(path)
    return commands


def _argv(command: str, out: Path, strategies: list[str]) -> list[str]:
    """The recorded bench command with its ``--out`` pointed at ``out``, forced, one thread,
    and its ``--strategy`` list cut to the ``strategies`` of the stored files to refresh."""
    words = iter(shlex.split(command)[2:])  # past "clfusion bench"
    kept: list[str] = []
    for word in words:
        if word == "--out":
            next(words, None)
        elif word == "--strategy":
            wanted = [s for s in next(words, "").split(",") if s in strategies]
            kept += [word, ",".join(wanted)]
        elif word != "--force":
            kept.append(word)
    return [sys.executable, "-m", "clfusion", "bench", *kept, "--out", str(out), "--force",
            "--threads", "1"]  # fmt: skip


def _matches(stored: dict, fresh: dict[Path, dict]) -> list[Path]:
    """The fresh runs of the stored run's strategy; where the command ran it more than once
    (``--ablate-layers``), those whose parameters agree on ``layers``, the one the ablation
    varies (how a mode resolves its other parameters may have changed since)."""
    same = [p for p, f in fresh.items() if f["strategy"] == stored["strategy"]]
    if len(same) > 1:
        layers = stored["params"].get("layers")
        same = [p for p in same if fresh[p]["params"].get("layers") == layers]
    return same


def _rerun(command: str, paths: list[Path], scratch: Path) -> list[str]:
    """Run ``command`` once; write each stored file's fresh counterpart over it."""
    out = Path(tempfile.mkdtemp(dir=scratch))
    wanted = [json.loads(p.read_text())["strategy"] for p in paths]
    done = subprocess.run(_argv(command, out, wanted), capture_output=True, text=True)
    if done.returncode:
        return [f"FAILED ({done.returncode}): {command}\n{done.stderr[-2000:]}"]
    fresh = {p: json.loads(p.read_text()) for p in out.rglob("results.json")}
    lines = []
    for path in paths:
        match = _matches(json.loads(path.read_text()), fresh)
        if len(match) != 1:
            lines.append(f"NO SINGLE MATCH ({len(match)}) for {path}")
            continue
        shutil.copyfile(match[0], path)  # the stored file is a copy of the run's own
        lines.append(f"wrote {path}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("places", nargs="+", type=Path, help="stored folders or files")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    commands = _stored(args.places)
    runnable = {c: p for c, p in commands.items() if c.startswith("clfusion bench")}
    for command, paths in commands.items():
        if command not in runnable:
            print(f"not a bench command, re-run its script: {', '.join(map(str, paths))}")
    with tempfile.TemporaryDirectory() as scratch, ThreadPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(_rerun, c, p, Path(scratch)) for c, p in runnable.items()]
        for future in futures:
            print("\n".join(future.result()), flush=True)


if __name__ == "__main__":
    main()
