"""``clfusion.Experiment``: a run as a Python object. A strategy class written here, never
packaged, runs beside a registered one; bench and tune are its thin callers (their figures
are an experiment's); its loggers are checked when it is built, before any work."""

from __future__ import annotations

import json
from typing import Any, ClassVar

import numpy as np
import pytest

from clfusion import Experiment, Results, Strategy, hookimpl
from clfusion.cli.main import main
from clfusion.core.errors import UsageError
from clfusion.experiment import prepare as prepare_module

SMALL = {"seeds": 2, "experiences": 2, "progress": False}


class NearestMean(Strategy):
    """Nearest class mean per domain: a strategy in a few lines, as a notebook would write."""

    name: ClassVar[str] = "nearest-mean"
    description: ClassVar[str] = "class means, Euclidean distance"

    def __init__(self, shrink: float = 0.0) -> None:
        self.shrink = shrink

    def partial_fit(self, X: np.ndarray, y: np.ndarray, domain: str) -> NearestMean:
        sums = self.__dict__.setdefault("sums_", {})
        for c in np.unique(y):
            s, n = sums.get((domain, int(c)), (0.0, 0))
            sums[domain, int(c)] = (s + X[y == c].sum(axis=0), n + int((y == c).sum()))
        return self

    @property
    def classes_(self) -> np.ndarray:
        return np.array(sorted({c for _, c in self.__dict__.get("sums_", {})}))

    def state_arrays(self) -> dict[str, np.ndarray]:
        sums = self.__dict__.get("sums_", {})
        return {f"{d}/{c}/{n}": np.asarray(s) for (d, c), (s, n) in sums.items()}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.sums_ = {}
        for key, s in arrays.items():
            d, c, n = key.rsplit("/", 2)
            self.sums_[d, int(c)] = (s, int(n))

    def decision_function(self, X: np.ndarray, domain: str) -> np.ndarray:
        classes = self.classes_
        out = np.full((len(X), len(classes)), -np.inf)
        for j, c in enumerate(classes):
            if (domain, int(c)) in self.sums_:
                s, n = self.sums_[domain, int(c)]
                out[:, j] = -np.linalg.norm(X - s / n, axis=1)
        return out


def test_an_unpackaged_strategy_runs_beside_a_registered_one(digits_npz, tmp_path):
    mine = Experiment(NearestMean(), data=digits_npz, out=tmp_path / "mine", **SMALL).run()
    theirs = Experiment("exfecam", data=digits_npz, **SMALL).run()
    assert isinstance(mine, Results) and mine["strategy"] == "nearest-mean"
    assert len(mine.per_seed) == 2 and len(mine.matrix) == 2
    assert set(mine.A_T) == {"pixels", "voice"}
    assert 50 < mine.A_D["mean"] < 100 and 50 < theirs.A_D["mean"] < 100
    assert mine.A_D["mean"] != theirs.A_D["mean"]
    written = json.loads((tmp_path / "mine" / "results.json").read_text())
    assert written["A_D"] == mine.A_D and written["a_t"] == mine.a_t
    assert (tmp_path / "mine" / "experiences.csv").read_text().count("\n") == 1 + 2 * 4


def test_bench_is_a_thin_caller(digits_npz, tmp_path, capsys):
    """``clfusion bench`` gives exactly the figures of the experiment with its options."""
    out = tmp_path / "bench"
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "2"]
    assert main([*argv, "--experiences", "2", "--quiet", "--out", str(out)]) == 0
    bench = json.loads((out / "results.json").read_text())
    exp = Experiment("fecam", data=digits_npz, **SMALL).run()
    for key in ("A_D", "A_T", "a_t", "final", "fused", "forgetting", "memory_bytes"):
        assert bench[key] == json.loads(json.dumps(exp[key])), key


def test_the_seed_rule_gives_each_seed_its_own_strategy_seed():
    exp = Experiment("naive-add", benchmark="av-digits", params={"epochs": 1})
    assert [exp.strategy_for(s).seed for s in (0, 1, 2)] == [0, 1, 2]
    fixed = Experiment("naive-add", benchmark="av-digits", params={"seed": 7})
    assert [fixed.strategy_for(s).seed for s in (0, 1)] == [7, 7]


class Misspelled:
    name = "typo"

    @hookimpl
    def clfusion_after_experiance(self, run: dict) -> None:  # sic
        pass


class UnknownArgument:
    name = "extra-arg"

    @hookimpl
    def clfusion_after_experience(self, run: dict, colour: str) -> None:
        pass


@pytest.mark.parametrize(
    "logger, message",
    [
        (Misspelled, "implements unknown hook clfusion_after_experiance"),
        (UnknownArgument, "colour"),
    ],
)
def test_a_bad_logger_is_one_line_before_any_work(digits_npz, monkeypatch, logger, message):
    def no_work(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("prepared before the logger was checked")

    monkeypatch.setattr(prepare_module, "prepare", no_work)
    with pytest.raises(UsageError, match=message) as caught:
        Experiment("fecam", data=digits_npz, loggers=[logger], **SMALL)
    assert "\n" not in str(caught.value)


def test_a_logger_object_observes_only_its_own_experiment(digits_npz):
    class Count:
        name = "count"

        def __init__(self) -> None:
            self.seen: list[tuple[str, int]] = []

        @hookimpl
        def clfusion_after_experience(self, run: dict, experience: dict) -> None:
            self.seen.append((run["strategy"], experience["index"]))

    a, b = Count(), Count()
    Experiment("fecam", data=digits_npz, loggers=[a], **SMALL).run()
    Experiment(NearestMean, data=digits_npz, loggers=[b], seeds=1, experiences=2,
               progress=False).run()  # fmt: skip
    assert a.seen == [("fecam", i) for _ in range(2) for i in range(4)]
    assert b.seen == [("nearest-mean", i) for i in range(4)]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"seeds": 0}, "--seeds must be an integer of at least 1"),
        ({"experiences": 0}, "--experiences must be an integer of at least 1"),
        ({"ssl": "sometimes"}, "ssl must be one of"),
        ({"pretrain": "both"}, "pretrain must be one of"),
        ({"split": "train"}, "split must be one of"),
        ({"strategy": 42}, "strategy must be a registered name"),
        ({"params": {"speed": 3}}, "no parameter 'speed'"),
        ({"resume": True}, "--resume needs --out"),
    ],
)
def test_bad_options_are_one_line(digits_npz, kwargs, message):
    options = {"strategy": "fecam", "data": digits_npz, **kwargs}
    with pytest.raises(UsageError, match=message):
        Experiment(options.pop("strategy"), **options)


def test_a_finished_run_is_not_resumed_and_an_empty_folder_says_so(digits_npz, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["bench", "--strategy", "fecam", "--data", str(digits_npz), "--seeds", "1"]
    argv += ["--experiences", "2", "--quiet", "--out", str(out)]
    assert main([*argv, "--resume"]) == 0
    assert "--resume: no checkpoint in" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 2
    assert "is complete" in capsys.readouterr().err


def test_a_tuning_trial_scores_what_its_experiment_scores(digits_npz, tmp_path, capsys):
    """The value a trial recorded is the validation A_D of an Experiment with the trial's
    parameters and the study's seeds, built afresh here (its own preparation)."""
    import optuna

    out = tmp_path / "tune"
    argv = ["tune", "--strategy", "exfecam", "--data", str(digits_npz), "--trials", "2"]
    argv += ["--seeds", "2", "--experiences", "2", "--param", "beta=0.3:0.9", "--quiet"]
    assert main([*argv, "--out", str(out)]) == 0, capsys.readouterr().err
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(out / "study.journal"))
    )
    study = optuna.load_study(study_name="tune-exfecam-folder", storage=storage)
    trial = study.trials[0]
    exp = Experiment("exfecam", data=digits_npz, params=trial.params, split="validation",
                     **SMALL).run()  # fmt: skip
    assert trial.value == pytest.approx(np.mean([r["A_D"] for r in exp.per_seed]), abs=1e-12)


def test_a_logger_hears_every_hook_the_evaluator_calls_and_no_hidden_label(digits_npz):
    """Prediction batches reach the experiment's own loggers; under SSL an observer's
    experience has its unlabeled rows but not their hidden labels."""

    class Listen:
        def __init__(self) -> None:
            self.batches = 0
            self.unlabeled: list[Any] = []
            self.hidden: list[Any] = []

        @hookimpl
        def clfusion_after_predict_batch(self, domain: str, y_true: Any, y_pred: Any) -> None:
            self.batches += 1

        @hookimpl
        def clfusion_before_experience(self, exp: Any) -> None:
            self.unlabeled.append(exp.unlabeled)
            self.hidden.append(exp.unlabeled_hidden)

    ear = Listen()
    Experiment("exfecam", data=digits_npz, ssl="random", loggers=[ear], seeds=1, experiences=2,
               progress=False).run()  # fmt: skip
    assert ear.batches == 1 + 1 + 2 + 2  # after each experience, once per domain seen so far
    assert any(u is not None and len(u) for u in ear.unlabeled)
    assert ear.hidden == [None] * 4


def test_a_model_fits_an_unpackaged_strategy(digits_npz):
    from clfusion import Model

    model = Model.fit(NearestMean(), data=digits_npz)
    with np.load(digits_npz) as f:
        rows = (f["domain"] == "pixels") & (f["split"] == "test")
        X = f["X"][rows]
    labels, _, _, _ = model.classify("pixels", list(X))
    # what the strategy computes, in numpy: the nearest mean of the domain's train rows
    with np.load(digits_npz) as f:
        rows = (f["domain"] == "pixels") & (f["split"] == "train")
        means = np.stack([f["X"][rows][f["y"][rows] == c].mean(axis=0) for c in range(10)])
    nearest = np.argmin(np.linalg.norm(X[:, None] - means[None], axis=2), axis=1)
    assert labels == [str(c) for c in nearest]  # 85 of the 120 test digits right


def test_an_ablation_run_records_what_it_ablates(digits_npz, tmp_path, capsys):
    out = tmp_path / "ilfr"
    argv = ["bench", "--strategy", "exfecam", "--data", str(digits_npz), "--seeds", "1"]
    argv += ["--experiences", "2", "--ablate-layers", "1", "--quiet", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    result = json.loads((out / "exfecam-k1" / "results.json").read_text())
    assert result["ablation"] == {"param": "layers", "value": 1}
    assert result["params"]["layers"] == 1


def test_the_python_path_and_bench_pre_train_one_extractor_and_agree(tmp_path, monkeypatch):
    """``Experiment(...).run()`` in a process on two threads gives bit for bit what
    ``clfusion bench`` gives: both run on the one default thread count, which keys the
    extractor cache (another count would pre-train other weights), and the caller's own
    count is put back after the run."""
    import torch
    from realdata import mnist_folder

    from clfusion.core import registry
    from clfusion.experiment import results

    folder = mnist_folder(tmp_path / "digits", 10)
    monkeypatch.setenv("CLFUSION_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(registry.lookup("modalities", "vision"), "epochs", 1)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        exp = Experiment("exfecam", data=folder, seeds=1, progress=False).run()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    out = tmp_path / "bench"
    argv = ["bench", "--strategy", "exfecam", "--data", str(folder), "--seeds", "1"]
    assert main([*argv, "--quiet", "--out", str(out)]) == 0
    bench = json.loads((out / "results.json").read_text())
    mine = json.loads(results.dumps(exp.data))
    assert bench["provenance"]["extractor_cache"] == mine["provenance"]["extractor_cache"]
    assert bench["threads"] == mine["threads"] == 1
    digest = mine["provenance"]["extractors"]["camera"]
    assert len(digest) == 64 and bench["provenance"]["extractors"]["camera"] == digest
    assert bench["provenance"]["data"] == mine["provenance"]["data"]
    for key in ("A_D", "A_T", "a_t", "final", "fused", "forgetting", "memory_bytes"):
        assert bench[key] == mine[key], key
