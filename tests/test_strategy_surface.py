"""The estimator surface: declared parameter constraints, pure getters, explicit finalising,
and the shared helpers (state flattening, atomic writes, the sizing dry run)."""

from __future__ import annotations

import numpy as np
import pytest

from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.core.files import atomic_write
from clfusion.core.strategy import flatten_state, parse_state

FAST = {
    "exfecam": {},
    "fecam": {},
    "fetril": {},
    "naive-concat": {"hidden": 8, "epochs": 2},
    "joint-frozen": {"hidden": 8, "epochs": 2},
}


def _strategy(name: str, **params):
    return registry.lookup("strategies", name).from_params({**FAST.get(name, {}), **params})


def _rows(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.repeat([0, 1, 2], 12)
    return rng.random((36, 5)) + y[:, None], y


def _learn(model, X, y):
    if model.fuses_domains:
        model.set_fused_layout({"d": X.shape[1]})
    return model.partial_fit(X, y, "d")


@pytest.mark.parametrize("name", sorted(FAST))
def test_every_builtin_parameter_is_declared(name):
    cls = registry.lookup("strategies", name)
    assert set(cls.param_names()) <= set(cls.parameter_constraints)


@pytest.mark.parametrize(
    "name, params, message",
    [
        ("fecam", {"layers": 0}, "fecam layers must be an integer >= 1, got 0"),
        ("fecam", {"beta": "x"}, "fecam beta must be a number >= 0, got 'x'"),
        ("fecam", {"gamma1": True}, "fecam gamma1 must be"),
        ("exfecam", {"layers": 0}, "exfecam layers must be an integer >= 1"),
        ("exfecam", {"mode": "fast"}, "exfecam mode must be one of exact, paper, authors"),
        ("fetril", {"tol": 0}, "fetril tol must be a positive number"),
        ("fetril", {"layers": 1.5}, "fetril layers must be an integer"),
        ("naive-concat", {"hidden": 0}, "naive-concat hidden must be an integer >= 1"),
        ("naive-add", {"common": "big"}, "naive-add common must be"),
        ("joint", {"seed": "x"}, "joint seed must be an integer or None"),
        ("joint-frozen", {"minibatch": -1}, "joint-frozen minibatch must be"),
    ],
)
def test_bad_parameters_are_one_line_usage_errors(name, params, message):
    cls = registry.lookup("strategies", name)
    for build in (cls.from_params, lambda p: cls(**p)):
        with pytest.raises(UsageError, match=message) as info:
            build(params)
        assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", sorted(FAST))
def test_getters_are_pure_and_predicting_mid_experience_needs_finalise(name, tmp_path):
    X, y = _rows()
    model = _learn(_strategy(name), X, y)
    assert not model.finalised
    first = (model.state_arrays(), model.memory_bytes(), model.classes_.tolist())
    second = (model.state_arrays(), model.memory_bytes(), model.classes_.tolist())
    assert first[1:] == second[1:] and first[0].keys() == second[0].keys()
    assert all(np.array_equal(first[0][k], second[0][k]) for k in first[0])
    assert not model.finalised  # no getter finalised behind the caller's back
    with pytest.raises(UsageError, match="call end_experience"):
        model.predict(X, "d")
    with pytest.raises(UsageError, match="call end_experience"):
        model.save(tmp_path / "m.safetensors")
    model.finalise()
    assert model.finalised
    scores = model.decision_function(X, "d")
    model.finalise()  # nothing left to do: the same scores
    np.testing.assert_array_equal(model.decision_function(X, "d"), scores)
    model.end_experience("d")
    assert model.finalised and model.state_arrays().keys() == model.state_arrays().keys()


def test_flatten_state_round_trips_domains_in_order():
    domains = {
        "z|b": {"mean|3": np.arange(3.0), "n|3": np.array([4])},
        "a/é": {"X": np.ones((2, 2))},
    }
    flat = flatten_state(domains, {"rng": np.array([7])})
    back, shared = parse_state(flat)
    assert list(back) == ["z|b", "a/é"] and list(shared) == ["rng"]
    for dom, fields in domains.items():
        assert fields.keys() == back[dom].keys()
        assert all(np.array_equal(v, back[dom][k]) for k, v in fields.items())


def test_atomic_write_replaces_whole_files_or_nothing(tmp_path):
    path = tmp_path / "sub" / "f.txt"
    atomic_write(path, "first")
    atomic_write(path, b"second")
    assert path.read_text() == "second"

    def broken(tmp):
        tmp.write_text("half")
        raise RuntimeError("crash")

    with pytest.raises(RuntimeError):
        atomic_write(path, broken)
    atomic_write(tmp_path / "g.txt", lambda tmp: tmp.write_text("via callback"))
    assert path.read_text() == "second" and (tmp_path / "g.txt").read_text() == "via callback"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["f.txt", "g.txt", "sub"]


@pytest.mark.parametrize("training", [True, False])
def test_dry_run_restores_the_mode(training):
    from torch import nn

    from clfusion.core.modality import dry_run

    blocks = nn.ModuleList([nn.Sequential(nn.Conv1d(2, 3, 3), nn.BatchNorm1d(3))])
    blocks.train(training)
    before = blocks[0][1].running_mean.clone()
    assert tuple(dry_run(blocks, (2, 10)).shape) == (2, 3, 8)
    assert blocks.training is training and all(m.training is training for m in blocks.modules())
    assert bool((blocks[0][1].running_mean == before).all())
