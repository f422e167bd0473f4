"""Property-based tests (hypothesis) of the public entry points that read what users and
sensors hand over: the manifest loader, the tactile CSV/NPY reader, image and WAV decoding,
``Model.load`` on random and mutated bundles, a model's ``classify`` and the strategies'
``partial_fit``/``predict`` on arrays of every shape, dtype and value.

The outcome of every example must be a result or a one-line :class:`clfusion.core.errors.
ClfusionError` (what the CLI prints and exits on): any other exception, an example over the
deadline (a hang), a non-finite score or a file changed behind the caller's back fails.

The default suite runs 2,470 examples (:data:`SCALE` 1); ``CLFUSION_FUZZ_LONG=1``
(what the ``fuzz``-marked :func:`test_the_long_fuzz_run` sets for a child pytest) multiplies
every count by :data:`LONG_SCALE`, 12,350 in all. Both are derandomised (the same examples on
every run); ``CLFUSION_FUZZ_RANDOM=1`` draws new ones. Each property counts the examples it
ran; with ``CLFUSION_FUZZ_COUNTS=FILE`` the counts are written there at the end.
"""

from __future__ import annotations

import collections
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import wave
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from realdata import fsdd, fsdd_wav
from smallbundle import small_bundle

from clfusion.core import registry
from clfusion.core.errors import ClfusionError

LONG_SCALE = 5
SCALE = LONG_SCALE if os.environ.get("CLFUSION_FUZZ_LONG") else 1
ROOT = Path(__file__).resolve().parents[1]
AV = ROOT / "benchmarks" / "data" / "av_digits"
COUNTS: collections.Counter[str] = collections.Counter()
#: per entry point, how many examples gave a result and how many a clfusion error
OUTCOMES: collections.Counter[str] = collections.Counter()


def fuzz(examples: int, deadline_ms: int = 3000):
    """hypothesis settings for one property: ``examples`` x :data:`SCALE`, a per-example
    deadline (a hang fails), no example database written into the repository."""
    return settings(
        max_examples=examples * SCALE,
        deadline=deadline_ms,
        database=None,
        # the same examples on every run (CI stays reproducible); CLFUSION_FUZZ_RANDOM=1 draws
        # new ones, to look for more defects
        derandomize=not os.environ.get("CLFUSION_FUZZ_RANDOM"),
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


@pytest.fixture(scope="module", autouse=True)
def _write_counts():
    yield
    target = os.environ.get("CLFUSION_FUZZ_COUNTS")
    if target:
        Path(target).write_text(json.dumps(dict(COUNTS)))
        Path(target).with_suffix(".outcomes.json").write_text(json.dumps(dict(OUTCOMES)))


@pytest.fixture(scope="module")
def scratch():
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp)


def outcome(call, *args, **kwargs):
    """``call(...)``'s result, or ``None`` after a one-line clfusion error."""
    name = getattr(call, "__qualname__", str(call))
    try:
        result = call(*args, **kwargs)
    except ClfusionError as exc:
        assert str(exc) and "\n" not in str(exc), f"not one line: {exc!r}"
        OUTCOMES[f"{name}: error"] += 1
        return None
    OUTCOMES[f"{name}: result"] += 1
    return result


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def mutate(data: bytes, draw_ops: list[tuple[str, int, int]]) -> bytes:
    """Apply bit flips, truncations and byte overwrites (positions taken modulo the size)."""
    buf = bytearray(data)
    for op, pos, value in draw_ops:
        if not buf:
            break
        pos %= len(buf)
        if op == "flip":
            buf[pos] ^= 1 << (value % 8)
        elif op == "cut":
            del buf[pos:]
        else:
            buf[pos] = value % 256
    return bytes(buf)


MUTATIONS = st.lists(
    st.tuples(st.sampled_from(["flip", "cut", "set"]), st.integers(0, 1 << 20), st.integers()),
    min_size=1,
    max_size=6,
)

# -- manifest.csv ---------------------------------------------------------------------------

CELL = st.one_of(
    st.text(max_size=20),
    st.sampled_from(["a.png", "b.wav", "c.csv", "../x.png", "/abs.png", "a.png\x00", "A.PNG",
                     "vision", "audio", "tactile", "features", "train", "test", "pretrain",
                     "unlabeled", "", " ", '"', "x" * 200_000]),
)  # fmt: skip
ROW = st.lists(CELL, min_size=0, max_size=7)


def _csv_text(header: list[str], rows: list[list[str]]) -> str:
    import csv

    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


@pytest.fixture(scope="module")
def manifest_folder(scratch):
    folder = scratch / "manifest"
    folder.mkdir()
    for i in range(4):
        shutil.copy(next((AV / "vision").glob("*.png")), folder / f"a{i}.png")
        shutil.copy(fsdd_wav(0, "george", 0), folder / f"b{i}.wav")
        (folder / f"c{i}.csv").write_text(f"f1,f2\n1,{i}\n3,4\n")
    return folder


VALID_ROW = st.tuples(
    st.sampled_from(
        [f"{k}{i}.{e}" for k, e in (("a", "png"), ("b", "wav"), ("c", "csv")) for i in range(4)]
        + ["missing.png", "./a0.png"]
    ),
    st.sampled_from(["0", "1", "1", "0", "cat", "", " 1 "]),
    st.sampled_from(["vision", "audio", "tactile", "vision", "audio", "Vision", "smell"]),
    st.sampled_from(["", "g1", "g2"]),
    st.sampled_from(["", "", "", "train", "test", "pretrain", "unlabeled", "TRAIN", "dev"]),
    st.sampled_from(["", "", "cam", "mic", "skin"]),
).map(list)


FILES = {"vision": ("a", "png"), "audio": ("b", "wav"), "tactile": ("c", "csv")}


def _coherent(modalities: list[str], edits: list[tuple[int, int, str]]) -> list[list[str]]:
    """A manifest that loads (two classes of two files per modality), then a few cells
    replaced by ``edits`` (row, column, value)."""
    rows = [
        [f"{FILES[m][0]}{i}.{FILES[m][1]}", str(i // 2), m, "", "", ""]
        for m in modalities
        for i in range(4)
    ]
    for r, c, value in edits:
        if rows:
            rows[r % len(rows)][c % 6] = value
    return rows


COHERENT = st.builds(
    _coherent,
    st.lists(st.sampled_from(sorted(FILES)), min_size=1, max_size=3, unique=True),
    st.lists(st.tuples(st.integers(0, 20), st.integers(0, 5), CELL), max_size=2),
)


@fuzz(300)
@given(
    header=st.one_of(
        st.just(["path", "label", "modality", "group", "split", "domain"]),
        st.just(["path", "label", "modality", "group", "split", "domain"]),
        st.permutations(["path", "label", "modality", "split"]).map(list),
        ROW,
    ),
    rows=st.one_of(COHERENT, COHERENT, st.lists(st.one_of(VALID_ROW, ROW), max_size=10)),
    encoding=st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1", "cp1252"]),
    raw=st.one_of(st.none(), st.none(), st.binary(max_size=400)),
)
def test_manifest_loader(manifest_folder, header, rows, encoding, raw):
    from clfusion.experiment.data import load_folder, registered_modalities

    COUNTS["manifest"] += 1
    before = digest(manifest_folder)
    data = _csv_text(header, rows).encode(encoding, errors="replace") if raw is None else raw
    (manifest_folder / "manifest.csv").write_bytes(data)
    source = outcome(load_folder, manifest_folder, registered_modalities())
    if source is not None:
        assert all(len(d.items) == len(d.labels) for d in source.domains)
    after = digest(manifest_folder)
    after.pop("manifest.csv"), before.pop("manifest.csv", None)
    assert after == before  # reading never writes


# -- tactile --------------------------------------------------------------------------------

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["", " ", "nan", "inf", "-inf", "1e999", "0x10", "1_000", "١٢", "True"]),
)


@fuzz(250)
@given(
    text=st.one_of(
        st.builds(
            lambda h, rows: "\n".join([",".join(h), *(",".join(r) for r in rows)]),
            st.lists(st.text(max_size=6), min_size=1, max_size=4),
            st.lists(st.lists(NUMBERS, min_size=1, max_size=4), max_size=8),
        ),
        st.integers(1, 4).flatmap(
            lambda k: st.builds(
                lambda rows: "\n".join(
                    [",".join(f"ch{i}" for i in range(k)), *(",".join(r) for r in rows)]
                ),
                st.lists(
                    st.lists(
                        st.one_of(st.floats(-1e6, 1e6).map(repr), NUMBERS), min_size=k, max_size=k
                    ),
                    min_size=1,
                    max_size=30,
                ),
            )
        ),
        st.text(max_size=300),
    ),
    raw=st.one_of(st.none(), st.binary(max_size=300)),
)
def test_tactile_csv_reader(scratch, text, raw):
    from clfusion_modalities.tactile import TactileModality

    COUNTS["tactile-csv"] += 1
    path = scratch / "t.csv"
    path.write_bytes(raw if raw is not None else text.encode("utf-8", errors="replace"))
    series = outcome(TactileModality().load, path)
    if series is not None:
        assert series.ndim == 2 and np.all(np.isfinite(series))
        prepared = outcome(TactileModality().prepare, [series], None)
        assert prepared is None or np.all(np.isfinite(prepared))


ARRAYS = hnp.arrays(
    dtype=st.one_of(
        hnp.scalar_dtypes(), hnp.unicode_string_dtypes(max_len=3), hnp.byte_string_dtypes()
    ),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6),
)


@fuzz(250)
@given(array=ARRAYS, ops=st.one_of(st.none(), MUTATIONS))
def test_tactile_npy_reader(scratch, array, ops):
    from clfusion_modalities.tactile import TactileModality

    COUNTS["tactile-npy"] += 1
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    path = scratch / "t.npy"
    path.write_bytes(buf.getvalue() if ops is None else mutate(buf.getvalue(), ops))
    series = outcome(TactileModality().load, path)
    if series is not None:
        assert series.ndim == 2 and np.all(np.isfinite(series))


# -- images and WAV -------------------------------------------------------------------------


def _encoded_images() -> list[bytes]:
    import cv2

    real = [p.read_bytes() for p in sorted((AV / "vision").glob("*.png"))[:2]]
    rgb = (np.arange(8 * 8 * 3) % 256).astype(np.uint8).reshape(8, 8, 3)
    made = [cv2.imencode(ext, rgb)[1].tobytes() for ext in (".png", ".jpg", ".bmp")]
    gray16 = (np.arange(64) * 1000).astype(np.uint16).reshape(8, 8)
    made.append(cv2.imencode(".png", gray16)[1].tobytes())
    return real + made


IMAGES = _encoded_images()


@fuzz(300)
@given(
    source=st.sampled_from(range(len(IMAGES))),
    ops=st.one_of(st.none(), MUTATIONS),
    raw=st.one_of(st.none(), st.binary(max_size=200)),
    ext=st.sampled_from([".png", ".jpg", ".bmp"]),
)
def test_image_decoding(scratch, source, ops, raw, ext):
    vision = registry.lookup("modalities", "vision")
    COUNTS["image"] += 1
    data = raw if raw is not None else IMAGES[source]
    path = scratch / f"i{ext}"
    path.write_bytes(data if ops is None else mutate(data, ops))
    image = outcome(vision.load, path)
    if image is not None:
        prepared = outcome(vision.prepare, [image], None)
        assert prepared is None or (np.all(np.isfinite(prepared)) and prepared.shape[0] == 1)


def _wav(frames: np.ndarray, rate: int, width: int) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as out:
        out.setnchannels(frames.shape[1])
        out.setsampwidth(width)
        out.setframerate(rate)
        out.writeframes(frames.astype({1: np.uint8, 2: np.int16, 4: np.int32}[width]).tobytes())
    return buf.getvalue()


WAVS = [fsdd_wav(0, "george", take).read_bytes() for take in (0, 1)]


@pytest.fixture(scope="module")
def warm_audio():
    """Decode and prepare one real clip first: librosa's first call compiles (numba) for
    seconds, which is start-up, not a hang of the example that happens to come first."""
    audio = registry.lookup("modalities", "audio")
    audio.prepare([audio.load(fsdd(0, "george", 0))], None)


def corrupted_copy(good: Path, work: Path, target: int, ops, swap, reseal: bool) -> Path:
    """A fresh copy ``work`` of the bundle ``good`` with one file damaged: the ``target``-th
    (modulo the count), a JSON leaf replaced by ``swap`` ``(pick, value)`` where it is JSON and
    ``swap`` is drawn, else its bytes mutated by ``ops`` (neither drawn: left intact); with
    ``reseal`` the checksums are recomputed, so the damage reaches the parsers behind them."""
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(good, work)
    files = sorted(p for p in work.rglob("*") if p.is_file())
    victim = files[target % len(files)]
    if swap is not None and victim.suffix == ".json":
        victim.write_text(_swap_json(victim.read_text(), *swap))
    elif ops is not None:
        victim.write_bytes(mutate(victim.read_bytes(), ops))
    if reseal and victim.name != "manifest.json":
        _reseal(work)
    return work


@fuzz(300, deadline_ms=5000)
@given(
    real=st.sampled_from(range(len(WAVS))),
    made=st.one_of(
        st.none(),
        st.tuples(
            hnp.arrays(np.int16, hnp.array_shapes(min_dims=2, max_dims=2, max_side=400)),
            st.sampled_from([1, 100, 8000, 44100, 192000]),
            st.sampled_from([1, 2, 4]),
        ),
    ),
    ops=st.one_of(st.none(), MUTATIONS),
    raw=st.one_of(st.none(), st.binary(max_size=200)),
)
def test_wav_decoding(scratch, warm_audio, real, made, ops, raw):
    audio = registry.lookup("modalities", "audio")
    COUNTS["wav"] += 1
    if raw is not None:
        data = raw
    elif made is not None:
        data = _wav(*made)
    else:
        data = WAVS[real]
    path = scratch / "a.wav"
    path.write_bytes(data if ops is None else mutate(data, ops))
    waveform = outcome(audio.load, path)
    if waveform is not None:
        assert waveform.ndim == 1 and np.all(np.isfinite(waveform))
        prepared = outcome(audio.prepare, [waveform], None)
        assert prepared is None or np.all(np.isfinite(prepared))


# -- saved models ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_model(scratch):
    """A fitted exfecam model over two feature domains, saved once: the good bundle."""
    return small_bundle(scratch)[0]


def _json_leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _json_leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _json_leaves(v, (*path, i))
    yield path


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=3),
    max_leaves=6,
)  # fmt: skip


def _swap_json(text: str, pick: int, value) -> str:
    obj = json.loads(text)
    paths = list(_json_leaves(obj))
    path = paths[pick % len(paths)]
    if not path:
        return json.dumps(value)
    parent = obj
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value
    return json.dumps(obj)


def _reseal(folder: Path) -> None:
    """Recompute the manifest's checksums, so a mutation reaches the parsers behind them."""
    from clfusion.core.bundle import MANIFEST, sha256

    manifest = json.loads((folder / MANIFEST).read_text())
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if isinstance(files, dict):
        for name in list(files):
            if isinstance(name, str) and (folder / name).is_file() and ".." not in name:
                files[name] = sha256(folder / name)
        (folder / MANIFEST).write_text(json.dumps(manifest))


@fuzz(300, deadline_ms=5000)
@given(
    target=st.integers(0, 50),
    ops=st.one_of(st.none(), MUTATIONS),
    swap=st.one_of(st.none(), st.tuples(st.integers(0, 500), JSON_VALUES)),
    reseal=st.booleans(),
)
def test_model_load_on_mutated_bundles(small_model, scratch, target, ops, swap, reseal):
    from clfusion.model.model import Model

    COUNTS["bundle"] += 1
    before = digest(small_model)
    work = corrupted_copy(small_model, scratch / "work", target, ops, swap, reseal)
    model = outcome(Model.load, work)
    if model is not None:
        for name, part in model.domains.items():
            raw = [np.zeros(part.input_shape[0], np.float32)]
            found = outcome(model.classify, name, raw)
            assert found is None or len(found[0]) == 1
    assert digest(small_model) == before  # the good bundle is never touched


#: sides of a crafted input shape: real ones, and ones that declare gigabytes (issue 35)
SIDES = st.one_of(st.integers(1, 64), st.integers(1, 10**8), st.sampled_from([150_000, 7_456_540]))
#: the memory budget the crafted bundles are loaded under, and what an example may add to the
#: process's peak memory (KiB): a few times the budget (a probe window, its float64 copy),
#: far below the gigabytes a declared shape over it would take if it were built
CRAFTED_BUDGET = 256 << 20
CRAFTED_PEAK_KIB = 1 << 20


def _craft(good: Path, work: Path, entry: dict, damage: tuple[int, int, float] | None) -> Path:
    """A copy of the good bundle with domain ``a``'s entry changed and, with ``damage``, one
    value of one float tensor made ``inf``/``nan`` (checksums recomputed: the checks behind
    them are what is tested)."""
    from safetensors.numpy import load_file, save_file

    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(good, work)
    info = json.loads((work / "model.json").read_text())
    info["domains"][0].update(entry)
    (work / "model.json").write_text(json.dumps(info))
    if damage is not None:
        files = sorted(p.name for p in work.glob("*.safetensors"))
        file = work / files[damage[0] % len(files)]
        arrays = load_file(str(file))
        floats = sorted(k for k, a in arrays.items() if a.dtype.kind == "f" and a.size)
        key = floats[damage[1] % len(floats)]
        arrays[key] = arrays[key].copy()
        arrays[key].reshape(-1)[damage[1] % arrays[key].size] = damage[2]
        save_file(arrays, str(file))
    _reseal(work)
    return work


@fuzz(120, deadline_ms=8000)
@given(
    modality=st.sampled_from(["tactile", "vision", "audio", "features"]),
    shape=st.lists(SIDES, min_size=1, max_size=4),
    n_pre=st.integers(0, 100_000),
    damage=st.one_of(
        st.none(),
        st.tuples(
            st.integers(0, 9), st.integers(0, 999), st.sampled_from([np.inf, -np.inf, np.nan])
        ),
    ),
)
def test_model_load_on_crafted_costly_or_non_finite_bundles(
    small_model, scratch, modality, shape, n_pre, damage
):
    """A bundle declaring a network of gigabytes, a shape of the wrong rank, or a non-finite
    tensor: a one-line error with nothing of that size allocated; a damaged tensor is never
    loaded."""
    import resource

    from clfusion.model.model import Model

    COUNTS["bundle-crafted"] += 1
    entry = {"modality": modality, "input_shape": shape, "n_pretrain_classes": n_pre}
    work = _craft(small_model, scratch / "crafted", entry, damage)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    model = outcome(Model.load, work, memory_budget=CRAFTED_BUDGET)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < CRAFTED_PEAK_KIB
    assert model is None or damage is None  # a damaged tensor never loads
    if model is not None:
        for part in model.domains.values():
            assert all(np.isfinite(a).all() for a in (part.prep_state or {}).values())


@fuzz(150)
@given(raw=st.binary(max_size=300), name=st.sampled_from(["manifest.json", "model.json"]))
def test_model_load_on_random_bundles(scratch, raw, name):
    from clfusion.model.model import Model

    COUNTS["bundle-random"] += 1
    work = scratch / "random"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    (work / name).write_bytes(raw)
    assert outcome(Model.load, work) is None


SAMPLES = st.one_of(
    hnp.arrays(
        dtype=st.one_of(hnp.scalar_dtypes(), hnp.unicode_string_dtypes(max_len=2)),
        shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=7),
    ),
    hnp.arrays(np.float64, st.just(5), elements=st.floats(allow_nan=True, allow_infinity=True)),
    hnp.arrays(np.float64, st.just(5), elements=st.sampled_from([1e308, -1e308, 1e-308, 0.0])),
)


@fuzz(300)
@given(samples=st.lists(SAMPLES, min_size=0, max_size=4), domain=st.sampled_from(["a", "b", "c"]))
def test_model_classify_on_any_array(small_model, samples, domain):
    from clfusion.model.model import Model

    COUNTS["classify"] += 1
    model = _loaded(small_model)
    found = outcome(model.classify, domain, samples)
    if found is not None:
        names, best, unknown, scores = found
        assert len(names) == len(samples) and not np.any(np.isnan(scores))
    del Model


_CACHE: dict[Path, object] = {}


def _loaded(path: Path):
    from clfusion.model.model import Model

    if path not in _CACHE:
        _CACHE[path] = Model.load(path)
    return _CACHE[path]


# -- strategies -----------------------------------------------------------------------------

GOOD = st.integers(1, 8).flatmap(
    lambda n: st.tuples(
        hnp.arrays(
            np.float64,
            (n, 4),
            elements=st.one_of(
                st.floats(-10, 10), st.floats(-10, 10), st.sampled_from([1e150, -1e150, 1e-300])
            ),
        ),
        hnp.arrays(np.int64, n, elements=st.integers(0, 3)),
    )
)
BATCH = st.one_of(
    hnp.arrays(
        dtype=st.one_of(hnp.floating_dtypes(), hnp.integer_dtypes(), hnp.boolean_dtypes()),
        shape=hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=6),
    ),
    hnp.arrays(
        np.float64,
        st.tuples(st.integers(1, 8), st.just(4)),
        elements=st.one_of(
            st.floats(-10, 10), st.sampled_from([np.nan, np.inf, 1e308, -1e300, 1e-300])
        ),
    ),
)
#: any batch, with as many valid labels as it has rows (reaches the checks past the labels)
LABELLED = BATCH.flatmap(
    lambda X: st.tuples(
        st.just(X),
        hnp.arrays(np.int64, len(X) if X.ndim else 0, elements=st.integers(0, 3)),
    )
)
LABELS = st.one_of(
    hnp.arrays(np.int64, st.integers(0, 8), elements=st.integers(-3, 5)),
    hnp.arrays(np.float64, st.integers(0, 8)),
    hnp.arrays(np.int64, st.integers(0, 8), elements=st.sampled_from([2**62, -(2**62)])),
)


@fuzz(200, deadline_ms=5000)
@given(
    name=st.sampled_from(["exfecam", "fecam", "fetril"]),
    steps=st.lists(
        st.tuples(
            st.one_of(GOOD, GOOD, GOOD, st.tuples(BATCH, LABELS), LABELLED),
            st.sampled_from(["a", "é|x"]),
        ),
        max_size=4,
    ),
    probe=st.one_of(GOOD.map(lambda g: g[0]), BATCH),
)
def test_strategy_partial_fit_and_predict(name, steps, probe):
    COUNTS["strategy"] += 1
    strategy = registry.lookup("strategies", name)()
    for (X, y), domain in steps:
        outcome(strategy.partial_fit, X, y, domain)
        outcome(strategy.end_experience, domain)
    for domain in ("a", "é|x", "never"):
        scores = outcome(strategy.decision_function, probe, domain)
        if scores is not None:
            assert not np.any(np.isnan(scores)), f"NaN scores for {probe!r}"
            predicted = outcome(strategy.predict, probe, domain)
            assert predicted is not None and len(predicted) == len(probe)


# -- the long run ---------------------------------------------------------------------------


#: the most a long fuzz run's child may take (95 s and 44 s measured); its test's own limit is
#: a minute more, so the child's timeout is what reports a stall
LONG_RUN_SECONDS = 600


def long_run(test_file: str, env: dict[str, str]) -> float:
    """``test_file``'s default selection again in a child pytest with ``CLFUSION_FUZZ_LONG=1``
    (each property its file's ``LONG_SCALE`` times its examples) and ``env`` added, checked to
    pass: the seconds it took."""
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "pytest", test_file, "-q", "-p", "no:cacheprovider",
         "-m", "not fuzz"],
        env={**os.environ, "CLFUSION_FUZZ_LONG": "1", **env}, capture_output=True, text=True,
        cwd=ROOT, timeout=LONG_RUN_SECONDS,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return time.perf_counter() - started


@pytest.mark.fuzz
@pytest.mark.slow
@pytest.mark.timeout(LONG_RUN_SECONDS + 60)
def test_the_long_fuzz_run(tmp_path):
    """Every property above with :data:`LONG_SCALE` times its examples (a child pytest):
    at least 10,000 examples in all, every one a result or a one-line clfusion error."""
    counts = tmp_path / "counts.json"
    seconds = long_run(__file__, {"CLFUSION_FUZZ_COUNTS": str(counts)})
    total = sum(json.loads(counts.read_text()).values())
    print(f"long fuzz run: {total} examples in {seconds:.0f} s")
    assert total >= 10_000
