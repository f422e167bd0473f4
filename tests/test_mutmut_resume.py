"""``clfusion.experiment.resume.Checkpoint`` and its refusals, without a run (the gaps
mutation testing found; tools/mutation.py)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from clfusion.core.bundle import BundleReader
from clfusion.core.errors import UsageError
from clfusion.experiment import resume
from clfusion.experiment.resume import Checkpoint

SETTINGS = {"seeds": 2, "strategy": "exfecam", "noise": float("nan")}


def test_a_checkpoint_round_trip_keeps_the_progress_order_and_arrays(tmp_path):
    ck = Checkpoint(tmp_path / "ck", SETTINGS)
    assert ck.settings == {"seeds": 2, "strategy": "exfecam", "noise": None}  # strict JSON
    assert not ck.exists() and ck.load() is None
    progress = {"zeta": 1, "alpha": [float("inf"), 2.5], "mid": {"b": 1, "a": 2}}
    ck.save(progress, {"w": np.arange(3.0)})
    assert ck.exists()
    state, arrays = Checkpoint(tmp_path / "ck", dict(SETTINGS)).load()
    assert state == {"zeta": 1, "alpha": [None, 2.5], "mid": {"b": 1, "a": 2}}
    assert list(state) == ["zeta", "alpha", "mid"] and list(state["mid"]) == ["b", "a"]
    np.testing.assert_array_equal(arrays["w"], np.arange(3.0))
    saved = BundleReader(tmp_path / "ck").json("state.json")
    assert list(saved) == ["settings", "progress"] and saved["settings"] == ck.settings
    # no arrays: none written, none read
    ck.save({"n": 2}, {})
    assert not BundleReader(tmp_path / "ck").has("strategy.safetensors")
    assert ck.load() == ({"n": 2}, {})
    ck.save({"n": 3}, None)
    assert ck.load() == ({"n": 3}, {})
    ck.remove()
    assert not ck.exists() and list(tmp_path.iterdir()) == []
    ck.remove()  # nothing there: no error


def test_a_failed_save_keeps_the_old_checkpoint_and_no_temporary_folder(tmp_path):
    ck = Checkpoint(tmp_path / "ck", SETTINGS)
    ck.save({"n": 1}, None)
    from safetensors import SafetensorError

    with pytest.raises(SafetensorError):
        ck.save({"n": 2}, {"bad": np.array(["text"])})  # safetensors refuses strings
    assert ck.load() == ({"n": 1}, {})
    assert [p.name for p in tmp_path.iterdir()] == ["ck"]


def _refusal(tmp_path, now) -> str:
    with pytest.raises(UsageError) as info:
        Checkpoint(tmp_path / "ck", now).load()
    return str(info.value)


def test_other_settings_are_refused_naming_the_first_that_differs(tmp_path):
    Checkpoint(tmp_path / "ck", {"seeds": 2, "strategy": "exfecam", "zz": 1}).save({}, None)
    where = tmp_path / "ck"
    assert _refusal(tmp_path, {"seeds": 3, "strategy": "fecam", "zz": 1}) == (
        f"--resume: {where} was written by a run with seeds=2, this one has seeds=3: resume "
        "with the same arguments, or start afresh without --resume"
    )
    assert _refusal(tmp_path, {"seeds": 2, "strategy": "exfecam", "zz": 1, "a": "x"}) == (
        f"--resume: {where} was written by a run with a=None, this one has a='x': resume "
        "with the same arguments, or start afresh without --resume"
    )


def test_a_checkpoint_of_another_kind_is_refused(tmp_path):
    Checkpoint(tmp_path / "ck", {"a": None}).save({}, None)
    assert _refusal(tmp_path, {}) == f"--resume: {tmp_path / 'ck'} does not match this run"
    for state in ([1], {"progress": {}}):
        from clfusion.core.bundle import BundleWriter

        w = BundleWriter(tmp_path / "ck")
        w.json("state.json", state)
        w.commit()
        assert _refusal(tmp_path, {}) == (
            f"--resume: {tmp_path / 'ck'} is not a checkpoint of this kind of run"
        )
    assert resume._difference({"a": 1}, {"a": 1}) == "does not match this run"


def test_settings_of_drops_what_does_not_decide_the_outcome():
    args = argparse.Namespace(
        seeds=2, resume=True, force=True, quiet=True, out="runs/x", jobs=4, strategy="a"
    )
    got = resume.settings_of(args, "jobs")
    assert got == {"out": "runs/x", "seeds": 2, "strategy": "a"}
    assert list(got) == ["out", "seeds", "strategy"]
    assert resume.settings_of(args) == {"jobs": 4, "out": "runs/x", "seeds": 2, "strategy": "a"}
    assert json.dumps(resume.settings_of(argparse.Namespace())) == "{}"
