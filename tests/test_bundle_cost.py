"""A bundle is checked for what it will cost before anything is built (issue 35 item 1): a 2 MB
bundle declaring a tactile ``input_shape`` of ``[9, 150000]`` asked ``predict`` for 4.9 GB.
The parameters, one window's activations and the strategy's state are counted on torch's meta
device and from safetensors headers; over the budget is one line; a wrong-rank shape is one
line, not ``build_network``'s traceback; a user raises the budget with an option."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from smallbundle import small_bundle

from clfusion.cli.main import main
from clfusion.core.bundle import MANIFEST, sha256
from clfusion.core.errors import DataError, UsageError
from clfusion.core.registry import modalities
from clfusion.model import cost
from clfusion.model.model import Model


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> tuple[Path, Path]:
    return small_bundle(tmp_path_factory.mktemp("cost"))


def tactile_bundle(saved: tuple[Path, Path], folder: Path, shape: list) -> Path:
    """The small bundle with domain ``a`` turned into a tactile one of ``shape``, resealed:
    the declared shape is all that differs, as in the crafted bundle of the issue."""
    shutil.copytree(saved[0], folder)
    info = json.loads((folder / "model.json").read_text())
    info["domains"][0].update(modality="tactile", input_shape=shape)
    (folder / "model.json").write_text(json.dumps(info))
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest["files"] = {name: sha256(folder / name) for name in manifest["files"]}
    (folder / MANIFEST).write_text(json.dumps(manifest))
    return folder


def test_the_tactile_network_is_counted_without_being_built():
    tactile = modalities()["tactile"]
    small = cost.network_cost(tactile, (9, 150), 10)
    big = cost.network_cost(tactile, (9, 150_000), 10)
    assert small is not None and big is not None
    assert 1e6 < small[0] < 1e7  # the real model: a few million parameters
    assert 4 * big[0] > 4.5e9  # the 4.9 GB, counted, not allocated
    assert cost.network_cost(modalities()["features"], (5,), 3) == (0, 5)


def test_a_real_model_is_far_under_the_default_budget(saved):
    from clfusion.core.bundle import BundleReader
    from clfusion.model.reading import check_cost

    bundle = BundleReader(saved[0])
    entries = json.loads((saved[0] / "model.json").read_text())["domains"]
    counted = check_cost(bundle, entries, cost.DEFAULT_BUDGET)
    assert 0 < counted.total < cost.DEFAULT_BUDGET / 1000


@pytest.mark.parametrize("shape", [[9, 150_000], [9, 7_456_540]])
def test_a_bundle_declaring_gigabytes_is_one_line(saved, tmp_path, capsys, shape):
    folder = tactile_bundle(saved, tmp_path / "m", shape)
    with pytest.raises(DataError, match="over the 2.0 GiB budget") as raised:
        Model.load(folder)
    assert "\n" not in str(raised.value) and "--memory-budget" in str(raised.value)
    capsys.readouterr()
    assert main(["predict", "--model", str(folder), "--data", str(saved[1])]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"clfusion: error: {folder}: loading this model would need ")
    assert "\n" not in err


def test_the_refusal_allocates_nothing(saved, tmp_path):
    """In a child under a 6 GiB address-space limit, the 30.5 GB bundle is one line, and the
    child's peak resident memory (``VmHWM``: ``ru_maxrss`` would carry this process's over
    the fork) stays that of an import of torch (well under 1 GiB)."""
    folder = tactile_bundle(saved, tmp_path / "m", [9, 7_456_540])
    code = (
        "import resource, sys; from clfusion.cli.main import main; "
        "resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30)); "
        f"rc = main(['predict', '--model', {str(folder)!r}, '--data', {str(saved[1])!r}]); "
        "import re; print(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read())[1]); "
        "sys.exit(rc)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert "over the 2.0 GiB budget" in done.stderr
    assert int(done.stdout.split()[-1]) < 1 << 20  # KiB


def test_a_raised_budget_lets_the_cost_check_pass(saved, tmp_path, monkeypatch):
    """Over a raised budget the check passes and the next check (the tactile modality is not
    configured as the features one was) speaks instead: the budget was the only refusal."""
    folder = tactile_bundle(saved, tmp_path / "m", [9, 150_000])
    with pytest.raises(DataError) as raised:
        Model.load(folder, memory_budget="8G")
    assert "over the" not in str(raised.value) and "configured differently" in str(raised.value)
    monkeypatch.setenv(cost.BUDGET_ENV, "1K")
    with pytest.raises(DataError, match="over the 1.0 KiB budget"):
        Model.load(saved[0])


@pytest.mark.parametrize("shape", [[1350], [9, 150, 1]])
def test_a_wrong_rank_input_shape_is_one_line(saved, tmp_path, capsys, shape):
    folder = tactile_bundle(saved, tmp_path / "m", shape)
    with pytest.raises(DataError) as raised:
        Model.load(folder)
    text = str(raised.value)
    assert f"input_shape {shape} does not fit the tactile network" in text and "\n" not in text


@pytest.mark.parametrize(
    "text, value",
    [("4G", 4 << 30), ("512M", 512 << 20), ("1500000", 1_500_000), ("2GiB", 2 << 30),
     ("1.5k", 1536)],
)  # fmt: skip
def test_sizes_as_a_user_writes_them(text, value):
    assert cost.parse_size(text) == value


@pytest.mark.parametrize("text", ["", "lots", "-1G", "0", "nanM", "infG"])
def test_a_bad_size_is_a_usage_error(text):
    with pytest.raises(UsageError):
        cost.parse_size(text)


def test_the_cli_option_is_passed(saved, tmp_path, capsys):
    assert main(["predict", "--model", str(saved[0]), "--data", str(saved[1]),
                 "--memory-budget", "1K"]) == 1  # fmt: skip
    assert "over the 1.0 KiB budget" in capsys.readouterr().err
