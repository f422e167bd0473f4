"""End-to-end cost of ``clfusion bench`` from a cold extractor cache, in this process: the
shared preparation split into decoding, preprocessing, pre-training (per domain) and
extraction, then per strategy its learning and the rest of its stream replay (evaluation),
wall and CPU seconds (CPU seconds are what a neighbour's load inflates least)."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

LEARNING = ("partial_fit", "partial_fit_unlabeled", "end_experience", "finalise")


class Clock:
    """Wall and CPU seconds spent in named phases (a phase may be entered many times)."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._open: set[str] = set()

    def wrap(self, name: str, fn):
        """``fn`` with its seconds added to phase ``name``; a call made inside another of
        the same phase (``end_experience`` calling ``finalise``) is counted once."""

        def timed(*args, **kwargs):
            if name in self._open:
                return fn(*args, **kwargs)
            self._open.add(name)
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self._open.discard(name)
                self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - wall
                self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - cpu

        return timed


def _timed_model(model, clock: Clock) -> None:
    """Wrap the model's learning calls so their seconds add up in phase ``learning``."""
    for name in LEARNING:
        method = getattr(model, name, None)
        if method is not None:
            setattr(model, name, clock.wrap("learning", method))


def _prepare(benchmark: str, layers: set[int], keep_inputs: bool, clock: Clock):
    """``runner.prepare`` from an empty extractor cache, its phases timed."""
    from unittest import mock

    from clfusion.core import registry
    from clfusion.experiment import extractor
    from clfusion.experiment import prepare as runner

    patches = [
        mock.patch.object(runner, "load_domain", clock.wrap("decode", runner.load_domain)),
        mock.patch.object(
            runner, "wrap_sample_errors", clock.wrap("preprocess", runner.wrap_sample_errors)
        ),
        mock.patch.object(extractor, "_train", clock.wrap("pretraining", extractor._train)),
        mock.patch.object(runner, "_features", clock.wrap("extraction", runner._features)),
    ]
    with tempfile.TemporaryDirectory() as cache:
        before = os.environ.get("CLFUSION_CACHE")
        os.environ["CLFUSION_CACHE"] = str(Path(cache))
        try:
            for p in patches:
                p.start()
            wall, cpu = time.perf_counter(), time.process_time()
            source = registry.lookup("benchmarks", benchmark).build(None)
            prepared = runner.prepare(source, layers, progress=False, keep_inputs=keep_inputs)
            clock.wall["prepare"] = time.perf_counter() - wall
            clock.cpu["prepare"] = time.process_time() - cpu
        finally:
            for p in patches:
                p.stop()
            if before is None:
                os.environ.pop("CLFUSION_CACHE")
            else:
                os.environ["CLFUSION_CACHE"] = before
    return prepared


def bench_split(
    strategies: list[str] | None, seeds: int, benchmark: str = "av-digits"
) -> tuple[dict, list[dict]]:
    """Preparation phases ``{phase: (wall, cpu)}`` and per strategy (``None``: every
    registered one) ``strategy, learning_s, evaluation_s, *_cpu_s, A_D``."""
    from clfusion.core import capabilities, registry
    from clfusion.experiment.loop import run_seed

    installed = registry.strategies()
    names = list(installed) if strategies is None else strategies
    made = {name: installed[name].from_params({}) for name in names}
    clock = Clock()
    prepared = _prepare(
        benchmark,
        {int(m.layers) for m in made.values()},
        any(capabilities.has(m, "uses_inputs") for m in made.values()),
        clock,
    )
    phases = {k: (clock.wall[k], clock.cpu[k]) for k in clock.wall}
    rows = []
    for name in names:
        clock = Clock()
        wall, cpu = time.perf_counter(), time.process_time()
        scores = []
        for seed in range(seeds):
            model = installed[name].for_stream_seed({}, seed)
            _timed_model(model, clock)
            scores.append(run_seed(model, prepared, seed, progress=False)["A_D"])
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        learn_w, learn_c = clock.wall.get("learning", 0.0), clock.cpu.get("learning", 0.0)
        rows.append(
            {
                "strategy": name,
                "learning_s": learn_w,
                "evaluation_s": wall - learn_w,
                "learning_cpu_s": learn_c,
                "evaluation_cpu_s": cpu - learn_c,
                "A_D": sum(scores) / len(scores),
            }
        )
    return phases, rows
