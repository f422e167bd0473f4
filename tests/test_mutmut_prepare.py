"""The preparation's edges that the noise and pre-training tests leave alone, each checked
against a value worked out by hand (written to kill what mutmut found surviving in
``clfusion/experiment/prepare.py``): the noise record and its refusals."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from clfusion.core.errors import UsageError
from clfusion.core.source import DomainData, Source
from clfusion.experiment.prepare import Prepared, check_noise


def _source() -> Source:
    def dom(name: str) -> DomainData:
        return DomainData(name, "features", [np.zeros(2)] * 2, [0, 1], ["", ""], ["", ""])

    return Source("pair", ["a", "b"], [dom("vision"), dom("audio")])


def test_check_noise_records_the_domain_and_sigma_and_on_only_when_train():
    src = _source()
    assert check_noise(src, None) is None
    got = check_noise(src, ("audio", 2))
    assert got == {"domain": "audio", "sigma": 2.0} and type(got["sigma"]) is float
    assert check_noise(src, ("vision", 0.0, "both")) == {"domain": "vision", "sigma": 0.0}
    assert check_noise(src, ("vision", 0.5, "train")) == {
        "domain": "vision", "sigma": 0.5, "on": "train"
    }  # fmt: skip


@pytest.mark.parametrize(
    ("noise", "message"),
    [
        (("vision", 1.0, "test"), "--noise-on must be one of both, train, got 'test'"),
        (("sonar", 1.0), "--noise: no domain 'sonar' in pair (domains: vision, audio)"),
        (("audio", -0.5), "--noise: sigma must be a finite number >= 0, got -0.5"),
        (("audio", float("inf")), "--noise: sigma must be a finite number >= 0, got inf"),
        (("audio", float("nan")), "--noise: sigma must be a finite number >= 0, got nan"),
    ],
)
def test_check_noise_refuses_in_one_line(noise, message):
    with pytest.raises(UsageError) as err:
        check_noise(_source(), noise)
    assert str(err.value) == message


# -- the pre-training path, on a trainable modality of two linear blocks -----------------------


def _tiny_modality():
    """A trainable modality of two linear blocks (4 then 3 units) that pre-trains in
    milliseconds: its preparation subtracts the mean of the rows it was fitted on, so the
    prepared inputs say which rows shaped the preprocessing."""
    from torch import nn

    from clfusion.core.modality import ModalityBase

    class Tiny(ModalityBase):
        name = "tiny"
        extensions = (".tiny",)
        epochs, batch_size = 2, 8
        fitted_on: list[int] = []

        def load(self, path):
            raise AssertionError("in-memory samples are never loaded")

        def fit_prepare(self, raws):
            self.fitted_on = [len(raws)]
            return {"mean": np.mean(np.stack(raws), axis=0)}

        def prepare(self, raws, state):
            X = np.stack(raws).astype(np.float32)
            return X - state["mean"].astype(np.float32) if state is not None else X

        def build_network(self, input_shape, n_classes):
            first = nn.Sequential(nn.Linear(input_shape[0], 4), nn.ReLU())
            blocks = nn.ModuleList([first, nn.Sequential(nn.Linear(4, 3), nn.ReLU())])
            return blocks, nn.Linear(3, n_classes)

    return Tiny()


CLASSES = ["a", "b", "c", "d", "e", "f"]


def _pretraining_source(folder: Path | None = None) -> Source:
    """Six classes. ``touch`` (tiny) declares its rows of classes e and f pretrain (so
    ``disjoint`` holds them out), three train and two test rows of each of a-d, one unlabeled
    row; ``plain`` (features, no extractor) has two train and one test row of a-d and a row
    of e, which the held-out class makes unused there; with a ``folder``, plain's first
    vector is an ``.npy`` file there (decoded by its modality), the rest in memory."""
    rng = np.random.default_rng(3)
    labels = [4] * 5 + [5] * 5 + [c for c in range(4) for _ in range(5)] + [1]
    splits = ["pretrain"] * 10 + ["train", "train", "train", "test", "test"] * 4 + ["unlabeled"]
    items = [rng.normal(size=5) + c for c in labels]
    touch = DomainData("touch", "tiny", items, labels, [""] * 31, splits)
    plain_labels = [c for c in range(4) for _ in range(3)] + [4]
    vectors: list[Any] = [np.full(2, float(i)) for i in range(13)]
    if folder is not None:
        np.save(folder / "plain0.npy", vectors[0])
        vectors[0] = str(folder / "plain0.npy")
    plain = DomainData("plain", "features", vectors, plain_labels, [""] * 13,
                       ["train", "train", "test"] * 4 + [""])  # fmt: skip
    return Source("tiny-pair", CLASSES, [touch, plain])


@pytest.fixture
def tiny(monkeypatch):
    """The tiny modality under its registry name (the others as installed)."""
    from clfusion.core import registry

    modality, lookup = _tiny_modality(), registry.lookup
    monkeypatch.setattr(
        registry, "lookup", lambda kind, name: modality if name == "tiny" else lookup(kind, name)
    )
    return modality


def _expected_touch(tiny, cache, seed: int):
    """What ``touch`` must come to, made without ``prepare``: its inputs, fitted on the ten
    pretrain rows only, and the extractor ``pretrain`` gives on them with classes e, f as
    targets 0, 1 and the run's seed."""
    from clfusion.experiment.extractor import pretrain

    items = _pretraining_source().domains[0].items
    X_all = np.stack(items).astype(np.float32) - np.mean(np.stack(items[:10]), axis=0).astype(
        np.float32
    )
    targets = np.array([0] * 5 + [1] * 5, dtype=np.int64)
    return X_all, pretrain(tiny, X_all[:10], targets, seed, progress=False, cache=cache)


def test_prepare_pretrains_on_the_held_out_classes_and_extracts_every_k(tiny, tmp_path, capsys):
    """Classes e and f pre-train only; the extractor is the one ``pretrain`` makes on those
    rows' inputs (same weights, same cache key); every split's features for k=1 (the last
    block, 3 units) and k=2 (both blocks, 4 + 3) are its forward pass on the prepared inputs,
    which are kept; the identity domain's are its vectors for both k; notes, digests and the
    pre-training record say so."""
    from clfusion.experiment.extractor import arrays_digest
    from clfusion.experiment.prepare import prepare

    src = _pretraining_source(tmp_path)
    start = time.perf_counter()
    got = prepare(src, {1, 2}, pretrain_seed=2, progress=False, cache=tmp_path / "run",
                  keep_inputs=True)  # fmt: skip
    elapsed = time.perf_counter() - start
    X_all, ref = _expected_touch(tiny, tmp_path / "ref", 2)
    touch = got.extractors["touch"]
    assert touch.digest() == ref.digest() and touch.cache_key == ref.cache_key
    assert not touch.from_cache and got.extractors["plain"].blocks is None
    assert tiny.fitted_on == [10]
    rows = {"train": [10, 11, 12, 15, 16, 17, 20, 21, 22, 25, 26, 27],
            "test": [13, 14, 18, 19, 23, 24, 28, 29], "unlabeled": [30]}  # fmt: skip
    plain_vectors = np.arange(13, dtype=np.float32)[:, None].repeat(2, 1)
    plain_rows = {"train": [0, 1, 3, 4, 6, 7, 9, 10], "test": [2, 5, 8, 11]}
    labels = np.array(src.domains[0].labels)
    for k, width in ((1, 3), (2, 7)):
        dom, plain = got.domains(k)
        assert dom.name == "touch" and plain.name == "plain"
        for split, i in rows.items():
            want = ref.features(X_all[i], k)
            assert want.shape == (len(i), width)
            np.testing.assert_array_equal(dom.X[split], want)
            np.testing.assert_array_equal(dom.inputs[split], X_all[i])
            np.testing.assert_array_equal(dom.y[split], labels[i])
            assert list(dom.groups[split]) == [""] * len(i)
        for split, i in plain_rows.items():
            np.testing.assert_array_equal(plain.X[split], plain_vectors[i])
        assert plain.X["unlabeled"].shape == (0, 0) and plain.X["unlabeled"].dtype == np.float32
        assert dom.classes.tolist() == plain.classes.tolist() == [0, 1, 2, 3]
    # plain's decoded samples: the file's vector as the features modality reads it (float32)
    plain_raws = [np.zeros(2, np.float32)] + [np.full(2, float(i)) for i in range(1, 13)]
    decoded = [arrays_digest(src.domains[0].items), arrays_digest(plain_raws)]
    assert got.digests == {
        "touch": {"decoded": decoded[0], "prepared": arrays_digest([X_all])},
        "plain": {"decoded": decoded[1], "prepared": arrays_digest([plain_vectors])},
    }
    assert got.pretrain == {"protocol": "disjoint", "classes": ["e", "f"], "overlap": False}
    assert got.noise is None and 0 < got.seconds <= elapsed and got.n_classes == 6
    assert got.notes[0] == (
        "pre-training: disjoint, classes e, f pre-train only and never enter the stream "
        "(the classes of the declared pretrain rows)"
    )
    trained = [n for n in got.notes if n.startswith("touch: tiny extractor")]
    assert trained == [
        "touch: tiny extractor on 10 pretrain rows, pre-trained in "
        f"{touch.pretrain_seconds:.1f} s, train accuracy {ref.pretrain_accuracy:.1f}%"
    ]
    assert "touch: 10 rows of the 2 held-out classes pre-train" in got.notes
    assert not [n for n in got.notes if n.startswith("plain: features")]  # no extractor note
    made = got.pretraining()
    assert made["touch"]["network"] and not made["plain"]["network"]
    assert made["touch"]["modality"] == "tiny" and len(made["touch"]["epochs"]) == 2
    assert made["touch"]["accuracy"] == ref.pretrain_accuracy
    assert made["touch"]["seconds"] == touch.pretrain_seconds and made["plain"]["seconds"] == 0.0
    assert made["touch"]["epochs"] == touch.history and made["plain"]["epochs"] == []
    assert made["plain"]["from_cache"] is False and made["plain"]["accuracy"] is None
    assert capsys.readouterr().err == ""  # progress=False: no bar


def test_prepare_loads_the_cached_extractor_and_says_so(tiny, tmp_path, capsys, monkeypatch):
    """By default: seed 0, no inputs kept, progress bars for decoding and pre-training; a
    second run loads the cached weights, a damaged cache file is re-trained and said so."""
    from clfusion.experiment.prepare import prepare

    monkeypatch.delenv("TQDM_DISABLE", raising=False)  # the bars are tqdm's
    first = prepare(_pretraining_source(), {1}, cache=tmp_path)
    err = capsys.readouterr().err
    assert "load touch" in err and "load plain" in err and "pre-train tiny" in err
    assert (
        first.extractors["touch"].digest() == _expected_touch(tiny, tmp_path / "r", 0)[1].digest()
    )
    assert first.domains(1)[0].inputs == {} and first.domains(1)[1].inputs == {}
    again = prepare(_pretraining_source(), {1}, progress=False, cache=tmp_path)
    assert again.extractors["touch"].from_cache
    assert again.extractors["touch"].digest() == first.extractors["touch"].digest()
    assert "touch: tiny extractor on 10 pretrain rows, loaded from cache" in again.notes
    assert again.pretraining()["touch"]["from_cache"] is True
    (cached,) = (tmp_path / "extractors").glob("tiny-*.safetensors")
    cached.write_bytes(b"damaged")
    third = prepare(_pretraining_source(), {1}, progress=False, cache=tmp_path)
    assert (
        f"touch: cache file {cached.name} unreadable (SafetensorError), re-trained" in third.notes
    )


def test_a_trainable_domain_with_one_pretraining_class_is_refused(tiny, tmp_path):
    """Only class e declared pretrain: the plan holds e out, and one class cannot pre-train."""
    from clfusion.core.errors import DataError
    from clfusion.experiment.prepare import prepare

    src = _pretraining_source()
    src.domains[0].labels[5:10] = 0
    src.domains[0].splits[5:10] = "train"
    with pytest.raises(DataError) as err:
        prepare(src, {1}, progress=False, cache=tmp_path)
    assert str(err.value) == (
        "domain 'touch': pre-training needs rows of at least two classes "
        "(mark rows split=pretrain, or leave splits empty to let clfusion carve them)"
    )


def test_add_noise_draws_every_split_in_order_and_adds_only_to_the_named_ones():
    """The draws come from ``default_rng([NOISE_SEED, index])``, one per split in the dict's
    order whatever ``on`` says; only the splits ``on`` names change, to float32, in place."""
    from clfusion.experiment.prepare import NOISE_SEED, _add_noise

    inputs = {"train": np.ones((2, 3), np.float32), "test": np.ones((1, 3), np.float32),
              "unlabeled": np.ones((3, 3), np.float32)}  # fmt: skip
    note = _add_noise(inputs, 0.5, "touch", 1, ("train", "unlabeled"))
    rng = np.random.default_rng([NOISE_SEED, 1])
    draws = [
        rng.normal(0.0, 0.5, (2, 3)),
        rng.normal(0.0, 0.5, (1, 3)),
        rng.normal(0.0, 0.5, (3, 3)),
    ]
    np.testing.assert_array_equal(inputs["train"], (1 + draws[0]).astype(np.float32))
    np.testing.assert_array_equal(inputs["test"], np.ones((1, 3)))
    np.testing.assert_array_equal(inputs["unlabeled"], (1 + draws[2]).astype(np.float32))
    assert inputs["train"].dtype == inputs["unlabeled"].dtype == np.float32
    assert note == (
        "touch: Gaussian noise sigma=0.5 added to 5 train/unlabeled inputs "
        "(not to pre-training inputs)"
    )


def test_noise_on_a_pretrained_domain_spares_its_pretraining_and_its_digest(tiny, tmp_path):
    """Noise on ``touch`` (index 0) with ``on=train``: the extractor is the clean one, the
    prepared digest is of the clean inputs, the train and unlabeled inputs are noised by the
    domain's draws and the test inputs are not; ``plain`` is untouched."""
    from clfusion.experiment.extractor import arrays_digest
    from clfusion.experiment.prepare import prepare

    src = _pretraining_source()
    clean = prepare(src, {1}, progress=False, cache=tmp_path, keep_inputs=True)
    got = prepare(src, {1}, progress=False, cache=tmp_path, keep_inputs=True,
                  noise=("touch", 0.25, "train"))  # fmt: skip
    X_all, _ = _expected_touch(tiny, tmp_path / "ref", 0)
    assert got.noise == {"domain": "touch", "sigma": 0.25, "on": "train"}
    assert got.extractors["touch"].digest() == clean.extractors["touch"].digest()
    assert got.digests["touch"]["prepared"] == arrays_digest([X_all])
    touch, plain = got.domains(1)
    was, plain_was = clean.domains(1)
    rng = np.random.default_rng([0, 0])
    for split in ("train", "test", "unlabeled"):
        draw = rng.normal(0.0, 0.25, was.inputs[split].shape)
        want = was.inputs[split] + draw if split != "test" else was.inputs[split]
        np.testing.assert_array_equal(touch.inputs[split], want.astype(np.float32))
        np.testing.assert_array_equal(plain.X[split], plain_was.X[split])
    assert (
        "touch: Gaussian noise sigma=0.25 added to 13 train/unlabeled inputs "
        "(not to pre-training inputs)" in got.notes
    )


def test_a_domain_without_test_rows_is_refused(tiny, tmp_path):
    from clfusion.core.errors import DataError
    from clfusion.experiment.prepare import prepare

    src = _pretraining_source()
    src.domains[1].splits[src.domains[1].splits == "test"] = "train"
    with pytest.raises(DataError) as err:
        prepare(src, {1}, progress=False, cache=tmp_path)
    assert str(err.value) == "domain 'plain' has no train or no test rows"


def test_shared_carves_pretraining_rows_from_the_stream_and_holds_nothing_out(tiny, tmp_path):
    """``shared`` with no declared split: the rows of touch are carved (some pre-train, the
    rest split), no class is held out, and the stream's classes pre-train (overlap); plain,
    which has no extractor to pre-train, gives no row to pre-training."""
    from clfusion.experiment.prepare import prepare

    src = _pretraining_source()
    src.domains[0].splits[:] = ""
    src.domains[1].splits[:] = ""
    got = prepare(src, {1}, progress=False, cache=tmp_path, pretrain_protocol="shared")
    assert got.pretrain == {"protocol": "shared", "classes": [], "overlap": True}
    assert got.notes[0] == "pre-training: shared (pre-training rows share the stream's classes)"
    carved = [n for n in got.notes if n.startswith("touch: no pretrain rows: carved")]
    assert len(carved) == 1 and got.extractors["touch"].blocks is not None
    assert not [n for n in got.notes if n.startswith("plain: no pretrain rows")]
    plain = got.domains(1)[1]
    assert len(plain.y["train"]) + len(plain.y["test"]) == 13


def test_a_trainable_domain_without_pretraining_rows_is_refused_before_fitting(tiny, tmp_path):
    """The held-out classes e, f have rows in plain only: touch has no pretrain row, and
    its preprocessing is never fitted on nothing."""
    from clfusion.core.errors import DataError
    from clfusion.experiment.prepare import prepare

    src = _pretraining_source()
    touch, plain = src.domains
    keep = np.arange(10, 31)
    items = [touch.items[i] for i in keep]
    src.domains[0] = DomainData(
        "touch", "tiny", items, touch.labels[keep], touch.groups[keep], touch.splits[keep]
    )
    plain.splits[12] = "pretrain"
    plain.labels[11] = 5
    plain.splits[11] = "pretrain"
    with pytest.raises(DataError, match="^domain 'touch': pre-training needs rows of at least two"):
        prepare(src, {1}, progress=False, cache=tmp_path)
    assert tiny.fitted_on == []


@pytest.mark.parametrize("where", ["fit_prepare", "prepare"])
def test_a_bad_sample_is_named_by_its_row_in_the_domain(tiny, tmp_path, where):
    """A sample the modality refuses (``SampleError`` with its batch position) is named by
    its row of the domain: a pretrain row (row 25, the fifth of the pretrain rows 21-30 in
    this order) by ``fit_prepare``, a stream row (row 3) by ``prepare``."""
    from clfusion.core.errors import DataError, SampleError
    from clfusion.experiment.prepare import prepare

    def refuse(raws, *state):
        for i, raw in enumerate(raws):
            if np.isnan(raw).any():
                raise SampleError("tiny", i, "not finite")
        return (fit if not state else apply)(raws, *state)

    fit, apply = tiny.fit_prepare, tiny.prepare
    tiny.fit_prepare = refuse
    tiny.prepare = refuse
    src = _pretraining_source()
    touch = src.domains[0]
    order = np.arange(31)[::-1]  # the pretrain rows last
    items = [touch.items[i].copy() for i in order]
    bad = 25 if where == "fit_prepare" else 3
    items[bad][0] = np.nan
    src.domains[0] = DomainData("touch", "tiny", items, touch.labels[order], touch.groups[order],
                                touch.splits[order])  # fmt: skip
    with pytest.raises(DataError) as err:
        prepare(src, {1}, progress=False, cache=tmp_path)
    assert str(err.value) == f"domain 'touch': touch sample {bad}: not finite"


def test_check_ablation_allows_k_up_to_each_extractors_blocks():
    """An identity extractor counts as one layer, a network as its blocks; the first domain
    over its limit is named with what it has."""
    from clfusion.experiment.extractor import Extractor
    from clfusion.experiment.prepare import check_ablation

    def prepared(*extractors):
        return Prepared(Source("p", ["a"], []), {}, {e.modality: e for e in extractors})

    identity, network = Extractor("plain", None), Extractor("touch", ["b0", "b1"])
    check_ablation(prepared(identity), [1])
    check_ablation(prepared(network), [1, 2])
    cases = [
        ((identity,), [1, 2],
         "--ablate-layers 2: domain 'plain' has an identity extractor with 1 layer, "
         "so k can be at most 1"),
        ((network,), [3, 1],
         "--ablate-layers 3: domain 'touch' has an extractor with 2 layers, so k can be at most 2"),
        ((network, identity), [2],
         "--ablate-layers 2: domain 'plain' has an identity extractor with 1 layer, "
         "so k can be at most 1"),
    ]  # fmt: skip
    for extractors, values, message in cases:
        with pytest.raises(UsageError) as err:
            check_ablation(prepared(*extractors), values)
        assert str(err.value) == message
