"""Capabilities are declared tags read through one accessor (issue 20), and ROS reads a
domain's kind of sample from its modality's tags, never from the modality's name."""

from __future__ import annotations

import numpy as np
import pytest

from clfusion.core import capabilities, registry
from clfusion.experiment import fusion
from clfusion.ros import decode
from clfusion.ros.windows import window_raws


class BareModality:
    """A third-party modality implementing the protocol without ``ModalityBase``."""

    name = "bare"


class Camera(BareModality):
    name = "camera"
    takes_frames = True


def test_a_tag_left_out_has_its_documented_default():
    assert capabilities.has(BareModality, "trainable")
    assert not capabilities.has(BareModality(), "takes_readings")
    assert capabilities.declared(BareModality, "modality") == ["trainable"]
    with pytest.raises(KeyError):
        capabilities.has(BareModality, "trainabel")


def test_builtin_plugins_declare_their_tags():
    mods = registry.modalities()
    assert capabilities.declared(mods["tactile"], "modality") == ["trainable", "takes_readings"]
    assert capabilities.declared(mods["vision"], "modality") == ["trainable", "takes_frames"]
    assert capabilities.declared(mods["audio"], "modality") == ["trainable", "takes_waveform"]
    assert capabilities.declared(mods["features"], "modality") == []
    strategies = registry.strategies()
    assert capabilities.declared(strategies["naive-concat"], "strategy") == ["fuses_domains"]
    assert capabilities.declared(strategies["joint"], "strategy") == ["uses_inputs"]
    assert capabilities.declared(strategies["exfecam"], "strategy") == []


def test_ros_kind_comes_from_the_tags_not_the_name():
    assert decode.kind(Camera()) == "frames" and decode.kind(BareModality()) is None
    assert decode.kind(registry.modalities()["tactile"]) == "readings"
    assert decode.kind(registry.modalities()["audio"]) == "waveform"
    frames = [np.zeros((2, 2), np.uint8), np.ones((2, 2), np.uint8)]
    assert len(window_raws(Camera(), frames)) == 2
    readings = [np.zeros(3), np.ones(3)]
    (series,) = window_raws(registry.modalities()["tactile"], readings)
    assert series.shape == (2, 3)


def test_fuse_adds_tempered_log_posteriors_averaged_over_an_observations_rows():
    a = np.array([[0.0, -2.0, -4.0], [-4.0, 0.0, -2.0]])
    b = np.array([[-1.0, -np.inf, 3.0]])  # a class b cannot score takes b's lowest score, -1
    fused = fusion.fuse([a, b], [2.0, 0.5], [np.array([0, 0]), np.array([0])])

    def log_post(row, t):  # by hand: log softmax(row / t)
        z = np.array(row) / t
        return z - np.log(np.sum(np.exp(z)))

    want_a = (log_post([0, -2, -4], 2.0) + log_post([-4, 0, -2], 2.0)) / 2
    np.testing.assert_allclose(fused, [want_a + log_post([-1, -1, 3], 0.5)])
    np.testing.assert_allclose(
        fusion.fuse([a[:1], b], [2.0, 0.5]), [log_post([0, -2, -4], 2) + log_post([-1, -1, 3], 0.5)]
    )
    with pytest.raises(ValueError):
        fusion.fuse([a, b], [2.0, 0.5], [np.array([0, 1]), np.array([0])])
