"""Lifecycle hooks reach a plugin registered like any other, with the documented arguments."""

from __future__ import annotations

import numpy as np

from clfusion.core import registry
from clfusion.core.hookspecs import hookimpl
from clfusion.experiment.loop import run_seed
from clfusion.experiment.prepare import prepare


class Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple[str, dict]] = []

    @hookimpl
    def clfusion_before_experience(self, run, experience):
        self.calls.append(("before", dict(experience)))

    @hookimpl
    def clfusion_after_predict_batch(self, run, experience, domain, y_true, y_pred):
        self.calls.append(
            ("predict", {"domain": domain, "n": len(y_true), "ok": int((y_true == y_pred).sum())})
        )

    @hookimpl
    def clfusion_after_experience(self, run, experience, metrics):
        self.calls.append(("after", {"index": experience["index"], **metrics}))

    @hookimpl
    def clfusion_after_run(self, run, results):
        self.calls.append(("run", {"seed": run["seed"], "A_D": results["A_D"]}))


def test_lifecycle_hooks_observe_a_run(digits_npz):
    from clfusion_benchmarks.folder import FolderBenchmark

    source = FolderBenchmark().build(digits_npz)
    prepared = prepare(source, {1}, progress=False)
    strategy = registry.lookup("strategies", "exfecam").from_params({"layers": 1})
    recorder = Recorder()
    pm = registry.get_plugin_manager()
    pm.register(recorder, name="test-recorder")
    try:
        result = run_seed(
            strategy, prepared, 5, n_experiences=2, progress=False, run_info={"strategy": "exfecam"}
        )
    finally:
        pm.unregister(name="test-recorder")
    kinds = [k for k, _ in recorder.calls]
    assert kinds.count("before") == kinds.count("after") == 4  # 2 domains x 2 experiences
    assert kinds[-1] == "run" and recorder.calls[-1][1] == {"seed": 5, "A_D": result["A_D"]}
    # and that A_D is the mean over domains of the mean a_t (exact values: test_golden.py)
    a_d = np.mean([np.mean(result["a_t"][d]) for d in ("pixels", "voice")])
    assert abs(recorder.calls[-1][1]["A_D"] - a_d) < 1e-12
    befores = [c for k, c in recorder.calls if k == "before"]
    assert [b["domain"] for b in befores] == ["pixels", "pixels", "voice", "voice"]
    assert sorted(c for b in befores[:2] for c in b["classes"]) == list(range(10))
    # the second domain's experiences evaluate both domains
    predicts = [c for k, c in recorder.calls if k == "predict"]
    assert [p["domain"] for p in predicts] == [
        "pixels",
        "pixels",
        "pixels",
        "voice",
        "pixels",
        "voice",
    ]
    afters = [c for k, c in recorder.calls if k == "after"]
    a_t = result["a_t"]["pixels"] + result["a_t"]["voice"]
    np.testing.assert_allclose([a["a_t"] for a in afters], a_t)
    assert [len(a["accuracy_row"]) for a in afters] == [1, 2, 3, 4]


class PretrainRecorder:
    """Records the order of the run's hooks and what ``clfusion_after_pretrain`` receives."""

    name = "pretrain-recorder"
    description = "test"

    def __init__(self) -> None:
        self.calls: list[tuple[str, object]] = []

    @hookimpl
    def clfusion_after_pretrain(self, run, pretrain, out, params):
        self.calls.append(("pretrain", {"run": dict(run), "pretrain": pretrain, "params": params}))

    @hookimpl
    def clfusion_before_experience(self, run):
        self.calls.append(("before", run["seed"]))


def test_after_pretrain_is_called_once_per_run_before_the_first_seed(digits_npz):
    from clfusion import Experiment

    recorder = PretrainRecorder()
    exp = Experiment(
        "fecam", data=digits_npz, seeds=2, experiences=2, progress=False, loggers=[recorder]
    )
    exp.run()
    kinds = [k for k, _ in recorder.calls]
    assert kinds == ["pretrain"] + ["before"] * 8  # 2 seeds x 2 domains x 2 experiences
    got = recorder.calls[0][1]
    assert got["run"] == {"strategy": "fecam", "benchmark": "folder"}  # no seed: shared
    assert got["params"] == exp.recorded_params()
    # features need no network: nothing trained, nothing from the cache
    assert set(got["pretrain"]) == {"pixels", "voice"}
    for made in got["pretrain"].values():
        assert made == {
            "modality": "features",
            "network": False,
            "from_cache": False,
            "pretrained": False,
            "seconds": 0.0,
            "accuracy": None,
            "epochs": [],
        }
