"""The preparation's edges that the noise and pre-training tests leave alone, each checked
against a value worked out by hand (written to kill what mutmut found surviving in
``clfusion/experiment/prepare.py``): the noise record and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from clfusion.core.errors import UsageError
from clfusion.core.source import DomainData, Source
from clfusion.experiment.prepare import check_noise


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
