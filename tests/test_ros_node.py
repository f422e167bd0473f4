"""The classifying node's own logic, without a roscore: a :class:`ClassifierNode` fed decoded
messages of real recordings on a clock of the test's, stepped as its loop steps (issue 22):
frames extracted while the window is open give the prediction extraction at the close gives;
windows follow ``header.stamp``; the silent-domain warning waits for a window to close;
audio domains over chunks of samples; ``ros learn`` leaves out a failed grasp; ``ros record``
and ``ros export`` without rosbags are one line.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from needs import installed
from realdata import AV_DIGITS, mnist_files
from roshelp import fit_digits, fit_icub

from clfusion.ros import decode, node
from clfusion.ros.outliers import outlier_windows
from clfusion.ros.windows import Extracted, Window, Windower, extract_pending, predict_window


def _stamped(msg, t: float | None):
    """``msg`` with a rospy-like ``header.stamp`` of ``t`` seconds (``None``: unset, zero)."""
    secs = int(t) if t is not None else 0
    nsecs = int(round((t - secs) * 1e9)) if t is not None else 0
    msg.header = SimpleNamespace(stamp=SimpleNamespace(secs=secs, nsecs=nsecs))
    return msg


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _node(model_path: Path, kind_rates: dict, window: float = 1.0, max_frames: int = 300):
    from clfusion import Model

    model = Model.load(model_path)
    formats = {d: decode.FORMATS[k][0] for d, k in node.kinds(model).items()}
    settings = node.Settings(
        {d: f"/clfusion/{d}" for d in model.domains},
        formats,
        {d: kind_rates[k] for d, k in node.kinds(model).items()},
        window=window,
        max_frames=max_frames,
        quiet=True,
    )
    clock = Clock()
    return node.ClassifierNode(model, settings, None, clock=clock), clock


@pytest.fixture(scope="module")
def digits(tmp_path_factory):
    return fit_digits(tmp_path_factory.mktemp("digits"))


@pytest.fixture(scope="module")
def icub(tmp_path_factory):
    return fit_icub(tmp_path_factory.mktemp("icub"))


@pytest.fixture(scope="module")
def frames():
    """Real digit images as 64x48 RGB camera frames, 8 of each of three digits."""
    import cv2

    out = []
    for _, path in mnist_files(8, labels=[0, 1, 2]):
        gray = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        out.append(cv2.resize(cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB), (64, 48)))
    return out


@pytest.fixture
def logged(monkeypatch):
    said: list[tuple[str, str]] = []
    monkeypatch.setattr(node, "_log", lambda level, text: said.append((level, text)))
    return said


def test_frames_extracted_as_they_arrive_give_the_prediction_of_extraction_at_close(
    digits, frames, logged
):
    """24 frames at 20 Hz, a window of 1 s and a cap of 8 (so frames extracted early are
    dropped by the cap too): the window holds feature rows, not frames, by its close, and its
    record equals that of the same frames kept raw and extracted at the close (eval-mode
    extractors: per-frame results, batch size aside, within float tolerance)."""
    published: list[str] = []
    cls, clock = _node(digits.model, {"frames": 20.0}, window=1.0, max_frames=8)
    held = []
    for i, image in enumerate(frames[:20]):
        clock.now = i / 20.0
        cls.on_message(decode.encode_frame("image", image, SimpleNamespace), "vision")
        cls.step(published.append)
        if cls.windower.current is not None:
            held = list(cls.windower.current.samples["vision"])
    assert sum(isinstance(s, Extracted) for s in held) >= len(held) - 1  # at most one raw
    clock.now = 1.0
    cls.step(published.append)
    [record] = [json.loads(p) for p in published]
    # the same frames into a raw window with the same cap, everything extracted at close
    raw = Windower(1.0, cap=8)
    for i, image in enumerate(frames[:20]):
        raw.sample("vision", i / 20.0, image)
    raw.tick(1.0)
    [window] = raw.pop()
    reference = predict_window(cls.model, window, ["vision"])
    assert record["samples"] == reference["samples"] == {"vision": len(held)}
    assert record["label"] == reference["label"] and record["unknown"] == reference["unknown"]
    for c, v in reference["scores"].items():
        assert record["scores"][c] == pytest.approx(v, abs=1e-5)
    assert record["clock"] == "arrival" and not logged  # no domain silent


@pytest.mark.slow  # the icub fixture pre-trains two tactile extractors (~25 s)
@pytest.mark.parametrize("last_unstepped", [False, True])
def test_series_extracted_ahead_give_the_prediction_of_extraction_at_close(
    icub, monkeypatch, last_unstepped
):
    """A grasp's readings of two domains at 10 Hz, the loop stepped after each: the series so
    far is extracted ahead, so the close extracts nothing more, and its record is that of the
    same readings extracted at the close. With a reading more after the last step (what was
    extracted ahead no longer fits) the series is extracted once more, and the record is the
    same as the reference's again."""
    from realdata import icub_grasp

    from clfusion.ros import windows

    grasp = icub_grasp("blue_bear_16")[:120]
    cols = {"encoders": slice(0, 9), "taxels": slice(14, 74)}
    cls, clock = _node(icub.model, {"readings": 10.0}, window=100.0)
    reference = Windower(100.0, cap=300)
    cls.on_actuation(SimpleNamespace(data=1.0))
    reference.actuation(0.0, 1.0)
    published: list[str] = []
    for i, row in enumerate(grasp):
        clock.now = 0.1 * (i + 1)
        for d, c in cols.items():
            cls.on_message(SimpleNamespace(data=[float(v) for v in row[c]]), d)
            reference.sample(d, clock.now, np.asarray(row[c], dtype=np.float64))
        if not (last_unstepped and i == len(grasp) - 1):
            cls.step(published.append)
    assert set(cls.windower.current.ahead) == set(cols)
    calls: list[str] = []
    extract = windows.extract
    monkeypatch.setattr(
        windows, "extract", lambda m, w, n, *a: calls.append(n) or extract(m, w, n, *a)
    )
    clock.now += 0.05
    cls.on_actuation(SimpleNamespace(data=0.0))
    reference.actuation(clock.now, 0.0)
    cls.step(published.append)
    assert sorted(calls) == (sorted(cols) if last_unstepped else [])
    [record] = [json.loads(p) for p in published]
    [window] = reference.pop()
    want = predict_window(cls.model, window, list(cols))
    assert {k: record[k] for k in want} == want
    assert record["samples"] == dict.fromkeys(cols, len(grasp))


def test_extract_pending_is_the_extractor_on_those_frames(digits, frames):
    from clfusion import Model

    model = Model.load(digits.model)
    window, lock = Window(0, 0.0), threading.Lock()
    for image in frames[:5]:
        window.add("vision", image, 0)
    assert extract_pending(model, window, "vision", lock, limit=3) == 3
    assert [isinstance(s, Extracted) for s in window.samples["vision"]] == [1, 1, 1, 0, 0]
    assert extract_pending(model, window, "vision", lock) == 2
    assert extract_pending(model, window, "vision", lock) == 0
    rows = np.stack([s.row for s in window.samples["vision"]])
    at_once = model.domains["vision"].features(frames[:5], model.layers, ["f"] * 5)
    np.testing.assert_allclose(rows, at_once, rtol=1e-5, atol=1e-6)
    scores = np.stack([s.scores for s in window.samples["vision"]])
    want = model.strategy.decision_function(at_once, "vision")
    np.testing.assert_allclose(scores, want, rtol=1e-5, atol=1e-6)  # scored when extracted


def test_stamps_time_messages_and_a_skewed_or_missing_one_falls_back_to_arrival():
    msg = _stamped(SimpleNamespace(), 100.25)
    assert decode.stamp(msg) == pytest.approx(100.25)
    assert decode.timed(msg, 100.5) == (pytest.approx(100.25), True)
    assert decode.timed(msg, 103.0) == (103.0, False)  # another clock: arrival
    assert decode.timed(_stamped(SimpleNamespace(), None), 5.0) == (5.0, False)
    assert decode.timed(SimpleNamespace(data=[1.0]), 5.0) == (5.0, False)  # no header
    rosbags_like = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=7, nanosec=5)))
    assert decode.stamp(rosbags_like) == pytest.approx(7.000000005)


def test_windows_follow_the_stamps_and_count_a_frame_timed_before_its_window_late():
    w = Windower(duration=100.0)
    w.actuation(10.0, 1.0)  # the finger closes at 10 s (the command has no header)
    w.sample("cam", 9.8, np.zeros(1), stamped=True)  # taken before the grasp, arrived after
    w.sample("cam", 10.1, np.ones(1), stamped=True)
    w.sample("enc", 10.2, np.ones(1))  # arrival-timed
    w.actuation(12.0, 0.0)
    w.sample("cam", 11.9, np.ones(1), stamped=True, arrival=12.2)  # in flight at the close
    w.sample("cam", 12.5, np.ones(1), stamped=True)  # between grasps
    assert w.pop(12.1) == []  # a stamped sample took 0.3 s to arrive: wait as long
    [window] = w.pop(12.3)
    assert window.counts() == {"cam": 2, "enc": 1} and (w.late, w.outside) == (1, 1)
    assert window.clock() == "mixed" and window.stamped == {"cam": 2, "enc": 0}
    only = Window(0, 0.0)
    only.add("cam", np.zeros(1), 0, stamped=True)
    assert only.clock() == "header.stamp" and Window(1, 0.0).clock() == "arrival"


def test_a_closed_window_falls_due_when_its_in_flight_wait_ends():
    """The node's loop sleeps until :meth:`Windower.due`: the window's end plus the longest
    recent transport delay, the moment :meth:`Windower.pop` hands it out."""
    w = Windower(100.0)
    assert w.due() is None
    w.actuation(0.0, 1.0)
    w.sample("vision", 0.5, np.zeros(1), stamped=True, arrival=0.52)  # 20 ms in transport
    w.sample("vision", 0.6, np.zeros(1), stamped=True, arrival=0.605)
    w.actuation(1.0, 0.0)
    assert w.due() == pytest.approx(1.02)
    assert w.pop(1.019) == [] and w.due() == pytest.approx(1.02)
    assert len(w.pop(w.due())) == 1 and w.due() is None


def test_the_node_times_stamped_frames_by_their_stamps(digits, frames, logged):
    """Frames stamped 0.3 s before they arrive (a slow link): the window of 1 s runs from the
    first frame's stamp, so it closes when the node's clock passes 1 s after that stamp and
    the JSON says the window followed ``header.stamp``."""
    cls, clock = _node(digits.model, {"frames": 20.0}, window=1.0)
    published: list[str] = []
    for i, image in enumerate(frames[:24]):
        clock.now = 100.3 + i / 20.0
        msg = _stamped(decode.encode_frame("image", image, SimpleNamespace), 100.0 + i / 20.0)
        cls.on_message(msg, "vision")
        cls.step(published.append)
    [record] = [json.loads(p) for p in published]
    assert record["clock"] == "header.stamp"
    assert record["samples"] == {"vision": 20}  # stamps 0.0 .. 0.95; arrival would give 14


def test_no_silence_warning_before_a_window_closes(digits, frames, logged):
    """Nothing published for 30 s: no warning (the node may start before its publishers).
    A window closed by the actuation with no frame in it: then the camera is silent."""
    cls, clock = _node(digits.model, {"frames": 20.0}, window=1.0)
    for i in range(300):
        clock.now = i / 10.0
        cls.step(lambda text: None)
    assert logged == []
    cls.on_actuation(SimpleNamespace(data=1.0))
    clock.now = 35.0
    cls.on_actuation(SimpleNamespace(data=0.0))
    cls.step(lambda text: None)
    warned = [t for level, t in logged if level == "logwarn"]
    assert any("domain vision silent" in t for t in warned), logged
    assert any("not predicted: window has no samples" in t for t in warned)


@pytest.mark.slow  # the icub fixture pre-trains two tactile extractors (~25 s)
def test_outlier_windows_on_real_grasp_features(icub_windows):
    """Six grasps of one object and one grasp of nothing (iCub's ``none`` object: the finger
    closed on air): the empty grasp is the one left out; six clean grasps lose none."""
    book, empty = icub_windows
    assert outlier_windows([*book[:3], empty, *book[3:]], ["encoders", "taxels"]) == {3}
    assert outlier_windows(book, ["encoders", "taxels"]) == set()
    assert outlier_windows(book[:3] + [empty], ["encoders", "taxels"]) == set()  # too few


def test_outlier_rule_on_made_up_features():
    rng = np.random.default_rng(0)
    windows = [Window(i, 0.0, features={"d": rng.normal(size=(3, 4))}) for i in range(8)]
    assert outlier_windows(windows, ["d"]) == set()
    windows[5].features["d"] = windows[5].features["d"] + 20.0
    assert outlier_windows(windows, ["d"]) == {5}
    for w in windows[:4]:  # more than a third far off: never more than a third left out
        w.features["d"] = w.features["d"] + 20.0 * (w.index + 1)
    assert len(outlier_windows(windows, ["d"])) <= len(windows) // 3


@pytest.fixture(scope="module")
def icub_windows(icub):
    """Per grasp a window whose features are the model's extractors on its series."""
    from realdata import icub_grasp

    from clfusion import Model

    model = Model.load(icub.model)

    def window(name: str, i: int) -> Window:
        grasp = icub_grasp(name)
        w = Window(i, 0.0)
        for d, cols in (("encoders", slice(0, 9)), ("taxels", slice(14, 74))):
            w.features[d] = model.domains[d].features([grasp[:, cols]], model.layers, [name])
        return w

    return [window(f"book_{t}", t) for t in range(1, 7)], window("none_8", 99)


# -- audio ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def spoken(tmp_path_factory):
    """An audio model of three spoken digits (av-digits FSDD clips, shared pre-training)."""
    import torch

    from clfusion import Model

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("spoken")
    lines = ["path,label,modality,group,split,domain"]
    with open(AV_DIGITS / "manifest.csv") as fh:
        rows = [r.split(",") for r in fh.read().splitlines()[1:]]
    (root / "train").mkdir()
    for path, label, modality, _, split, _ in rows:
        if modality == "audio" and label in ("0", "1", "2") and split != "test":
            os.symlink(AV_DIGITS / path, root / "train" / Path(path).name)
            lines.append(f"{Path(path).name},{label},audio,,{split},voice")
    (root / "train" / "manifest.csv").write_text("\n".join(lines) + "\n")
    model = Model.fit(
        "exfecam", data=root / "train", pretrain_protocol="shared", cache=root / "cache"
    )
    tests = [AV_DIGITS / r[0] for r in rows if r[2] == "audio" and r[1] in "012" and r[4] == "test"]
    return SimpleNamespace(model=model.save(root / "model"), tests=tests, root=root)


@pytest.mark.slow  # pre-trains the audio extractor (~10 s)
def test_audio_chunks_at_a_declared_rate_classify_as_the_file_does(spoken, tmp_path, logged):
    """A clip resampled to 16 kHz, written as a float WAV and published in chunks of 0.1 s
    with ``--audio-rate 16000``: the window's joined chunks are brought to the model's 8 kHz
    by the modality's own resampling, so its scores equal those of ``Model.classify`` on
    the 16 kHz file (which ``load`` resamples the same way)."""
    import librosa
    import soundfile as sf

    from clfusion import Model
    from clfusion.core import registry

    model = Model.load(spoken.model)
    audio = registry.lookup("modalities", "audio")
    src = spoken.tests[0]
    wave16 = librosa.resample(audio.load(src), orig_sr=8000, target_sr=16000).astype(np.float32)
    sf.write(tmp_path / "c16.wav", wave16, 16000, subtype="FLOAT")
    want = model.classify("voice", [audio.load(tmp_path / "c16.wav")])[3]
    cls, clock = _node(spoken.model, {"waveform": 16000.0}, window=1.0)
    published: list[str] = []
    cls.on_actuation(SimpleNamespace(data=1.0))
    for k, start in enumerate(range(0, len(wave16), 1600)):
        clock.now = 0.01 + k * 0.1
        cls.on_message(
            SimpleNamespace(data=list(map(float, wave16[start : start + 1600]))), "voice"
        )
        cls.step(published.append)
    clock.now += 0.2
    cls.on_actuation(SimpleNamespace(data=0.0))
    cls.step(published.append)
    [record] = [json.loads(p) for p in published]
    tempered = want[0] / np.exp(model.scale_evidence["voice"][3])
    fused = np.exp(tempered - tempered.max()) / np.exp(tempered - tempered.max()).sum()
    names = [model.classes[int(c)] for c in model.strategy.classes_]
    assert record["scores"] == pytest.approx(dict(zip(names, fused, strict=True)), abs=1e-6)
    assert record["domains"] == ["voice"] and record["samples"] == {"voice": k + 1}


def test_audio_chunk_layouts_and_malformed_chunks():
    stereo = SimpleNamespace(
        data=[1.0, 3.0, 2.0, 4.0],
        layout=SimpleNamespace(dim=[SimpleNamespace(size=2), SimpleNamespace(size=2)]),
    )
    np.testing.assert_array_equal(decode.chunk(stereo), [2.0, 3.0])
    np.testing.assert_array_equal(decode.chunk(SimpleNamespace(data=[0.5, -0.5])), [0.5, -0.5])
    for bad in ([], [float("nan")]):
        with pytest.raises(decode.Malformed):
            decode.chunk(SimpleNamespace(data=bad))


def test_a_waveform_domain_keeps_every_chunk_past_the_frame_cap():
    w = Windower(duration=100.0, cap=4, uncapped=frozenset({"mic"}))
    for i in range(10):
        w.sample("mic", float(i), np.full(3, i, dtype=np.float32))
        w.sample("cam", float(i), np.array([i]))
    assert len(w.current.samples["mic"]) == 10 and len(w.current.samples["cam"]) <= 4


# -- rosbags missing --------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["export", "record"])
def test_bag_commands_without_rosbags_say_which_extra_to_install(tmp_path, command):
    """A package ``rosbags`` that cannot be imported shadows the installed one."""
    shadow = tmp_path / "shadow" / "rosbags"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('rosbags hidden by the test')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "shadow"), "OMP_NUM_THREADS": "1"}
    args = [str(tmp_path / "x.bag")] if command == "export" else []
    argv = [sys.executable, "-m", "clfusion.cli", "ros", command, *args]
    done = subprocess.run(
        [*argv, "--out", str(tmp_path / "out")],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    err = done.stderr.strip()
    assert len(err.splitlines()) == 1 and "pip install 'clfusion[ros]'" in err, err
    assert not (tmp_path / "out").exists()


# -- ros export of a waveform domain ----------------------------------------------------------


def _bag_of_chunks(path: Path, wave: np.ndarray, rate: int, chunk: int) -> None:
    """A ROS 1 bag as ``ros record`` writes one: the finger closing, ``wave`` published on
    ``/clfusion/mic`` in ``Float32MultiArray`` chunks at ``rate`` Hz, the finger opening."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    f32, arr = "std_msgs/msg/Float32", "std_msgs/msg/Float32MultiArray"
    layout = store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    with Writer(path) as writer:
        act = writer.add_connection("/clfusion/actuation", f32, typestore=store)
        mic = writer.add_connection("/clfusion/mic", arr, typestore=store)

        def at(seconds: float) -> int:
            return int((100 + seconds) * 1e9)

        writer.write(act, at(0), store.serialize_ros1(store.types[f32](data=1.0), f32))
        for k, start in enumerate(range(0, len(wave), chunk)):
            msg = store.types[arr](layout=layout, data=wave[start : start + chunk])
            writer.write(mic, at(0.01 + k * chunk / rate), store.serialize_ros1(msg, arr))
        end = at(0.02 + len(wave) / rate)
        writer.write(act, end, store.serialize_ros1(store.types[f32](data=0.0), f32))


@installed("rosbags")
def test_export_writes_a_waveform_domain_as_one_wav_per_window(tmp_path, capsys):
    """A bag of 16 kHz chunks exported with ``--modality mic=audio --audio-rate 16000``: one
    WAV for the grasp, which the audio modality loads as the node's joined, resampled chunks;
    without ``--modality`` the chunks are readings (a tactile CSV)."""
    from clfusion.cli.main import main
    from clfusion.core import registry
    from clfusion.ros.windows import waveform

    audio = registry.lookup("modalities", "audio")
    rng = np.random.default_rng(0)
    wave = (0.3 * np.sin(np.arange(8000) / 7.0) + 0.01 * rng.normal(size=8000)).astype(np.float32)
    bag = tmp_path / "mic.bag"
    _bag_of_chunks(bag, wave, 16000, 800)
    argv = ["ros", "export", str(bag), "--label", "hum", "--modality", "mic=audio"]
    assert main([*argv, "--audio-rate", "16000", "--out", str(tmp_path / "out")]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["windows"] == 1 and info["rows"] == 1 and info["malformed"] == 0
    manifest = (tmp_path / "out" / "manifest.csv").read_text().splitlines()
    assert manifest[1].startswith("mic/w0000.wav,hum,audio,w0000,,mic"), manifest
    chunks = [wave[i : i + 800] for i in range(0, len(wave), 800)]
    want = waveform(audio, chunks, 16000)
    np.testing.assert_allclose(audio.load(tmp_path / "out" / "mic" / "w0000.wav"), want, atol=1e-6)
    assert len(want) == 4000  # half a second at the modality's 8 kHz
    assert main(["ros", "export", str(bag), "--label", "hum", "--out", str(tmp_path / "t")]) == 0
    assert (tmp_path / "t" / "mic" / "w0000.csv").is_file()
