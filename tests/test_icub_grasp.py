"""The ``icub-grasp`` benchmark and tactile manifest folders made of real iCub grasps.

The vendored archive is checked value by value against the authors' text files kept under
``tests/data/icub_grasp``; the benchmark's counts, groups and carved splits are checked as the
runner makes them; and ``clfusion bench --data DIR`` is run on a folder of tactile CSV/NPY files
written from the vendored real grasps, the layout a robot logger produces.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from clfusion_benchmarks.icub_grasp import IcubGraspBenchmark, data_dir, load_grasps
from realdata import ICUB_FILES, assert_learns, icub_grasp, parse_icub_text

from clfusion.cli.main import main
from clfusion.core import registry
from clfusion.experiment.stream import assign_splits

OBJECTS = (
    "blue_bear",
    "book",
    "empty_coke",
    "empty_vitamin_water",
    "full_vitamin_water",
    "lotion",
    "med_coke",
    "med_vitamin_water",
    "monkey_toy",
    "none",
)


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------------------------
# the vendored data and the benchmark


def test_vendored_archive_equals_the_authors_files() -> None:
    """The archive holds every grasp file (counts per object as the dataset has them), and the
    authors' files kept under tests/data match it value by value."""
    arrays = load_grasps()
    bounds = np.concatenate([[0], np.cumsum(arrays["steps"])])
    objects, counts = np.unique(arrays["object"], return_counts=True)
    per_object = {"empty_coke": 21, "full_coke": 27, "none": 22}
    assert dict(zip(objects.tolist(), counts.tolist(), strict=True)) == {
        o: per_object.get(o, 20) for o in (*OBJECTS, "full_coke")
    }
    samples = sorted(ICUB_FILES.glob("*.txt"))
    samples = [p for p in samples if p.name != "README.txt"]
    assert len(samples) == 11 and {p.stem.rsplit("_", 1)[0] for p in samples} >= {"full_coke"}
    for path in samples:
        obj, trial = path.stem.rsplit("_", 1)
        (i,) = np.flatnonzero((arrays["object"] == obj) & (arrays["trial"] == int(trial)))
        raw = parse_icub_text(path)
        rows = slice(bounds[i], bounds[i + 1])
        np.testing.assert_array_equal(arrays["encoders"][rows], raw[:, :9].astype(np.float32))
        np.testing.assert_array_equal(arrays["finger_max"][rows], raw[:, 9:14].astype(np.float32))
        np.testing.assert_array_equal(arrays["taxels"][rows], raw[:, 14:].astype(np.float32))
        np.testing.assert_array_equal(icub_grasp(path.stem), raw.astype(np.float32))
    # the authors' terms travel with the data, unchanged
    readme = (data_dir() / "README.txt").read_bytes()
    assert readme == (ICUB_FILES / "README.txt").read_bytes() and b"Harold Soh" in readme


def test_benchmark_counts_classes_and_groups() -> None:
    bench = registry.lookup("benchmarks", "icub-grasp")
    source = bench.build(None)
    assert source.classes == list(OBJECTS)  # full_coke dropped: 9 objects and "none"
    assert [d.name for d in source.domains] == ["encoders", "taxels"]
    per_class = {"empty_coke": 21, "none": 22}
    for dom, channels in zip(source.domains, (9, 60), strict=True):
        assert dom.modality == "tactile" and len(dom.items) == 203
        assert {item.shape[1] for item in dom.items} == {channels}
        assert {item.shape[0] for item in dom.items} <= set(range(4, 25))
        counts = np.bincount(dom.labels, minlength=10)
        assert counts.tolist() == [per_class.get(o, 20) for o in OBJECTS]
        assert len(set(dom.groups)) == 203 and "blue_bear_8" in set(dom.groups)
    np.testing.assert_array_equal(source.domains[0].groups, source.domains[1].groups)
    with_coke = IcubGraspBenchmark(include_unreliable=True).build(None)
    assert "full_coke" in with_coke.classes and len(with_coke.domains[0].items) == 230


def test_carved_splits_are_sane_and_identical_in_both_domains() -> None:
    """20 grasps a class: about 4 pre-train, 12 train, 4 test each; a grasp is on one side in
    both domains, so the fused accuracy pairs the encoders and taxels of one grasp."""
    source = registry.lookup("benchmarks", "icub-grasp").build(None)
    carved = []
    for dom in source.domains:
        splits, notes = assign_splits(dom.labels, dom.groups, dom.splits)
        assert "carved 41 of 203" in notes[0]
        for split, low, high in (("pretrain", 4, 5), ("train", 12, 13), ("test", 4, 5)):
            counts = np.bincount(dom.labels[splits == split], minlength=10)
            assert counts.min() >= low and counts.max() <= high, (split, counts)
        carved.append(splits)
    np.testing.assert_array_equal(carved[0], carved[1])


def test_the_description_states_the_real_size_of_the_test_split() -> None:
    """The description's test grasps per domain are those the default protocol (disjoint:
    4 classes held out) and shared leave, and one grasp's share of accuracy is stated."""
    import re

    from clfusion.experiment.stream import pretrain_plan

    source = registry.lookup("benchmarks", "icub-grasp").build(None)
    text = source.description
    stated = {
        "disjoint": int(re.search(r"(\d+) test grasps per domain", text).group(1)),
        "shared": int(re.search(r"(\d+) with --pretrain shared", text).group(1)),
    }
    splits = [np.asarray(d.splits, dtype=str) for d in source.domains]
    for protocol, want in stated.items():
        plan = pretrain_plan([d.labels for d in source.domains], splits, 10, protocol)
        held = plan.classes if protocol == "disjoint" else None
        for dom, declared in zip(source.domains, splits, strict=True):
            got, _ = assign_splits(dom.labels, dom.groups, declared, pretrain_classes=held)
            assert int((got == "test").sum()) == want, (protocol, dom.name)
    assert f"{100 / stated['disjoint']:.1f} points" in text


# --------------------------------------------------------------------------------------------
# a tactile manifest folder of real grasps


def write_folder(root: Path, objects: tuple[str, ...], trials: range) -> Path:
    """encoders as CSV, taxels as CSV (odd trials) or NPY (even trials); group = grasp."""
    root.mkdir(parents=True)
    (root / "encoders").mkdir()
    (root / "taxels").mkdir()
    rows = []
    for obj in objects:
        for t in trials:
            data = icub_grasp(f"{obj}_{t}")
            name = f"{obj}_{t}"
            with open(root / "encoders" / f"{name}.csv", "w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow([f"joint{j}" for j in range(7, 16)])
                writer.writerows(data[:, :9].tolist())
            rows.append([f"encoders/{name}.csv", obj, "tactile", name, "", "encoders"])
            if t % 2:
                with open(root / "taxels" / f"{name}.csv", "w", newline="") as fh:
                    writer = csv.writer(fh)
                    writer.writerow([f"taxel{k}" for k in range(60)])
                    writer.writerows(data[:, 14:].tolist())
                rows.append([f"taxels/{name}.csv", obj, "tactile", name, "", "taxels"])
            else:
                np.save(root / "taxels" / f"{name}.npy", data[:, 14:])
                rows.append([f"taxels/{name}.npy", obj, "tactile", name, "", "taxels"])
    with open(root / "manifest.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["path", "label", "modality", "group", "split", "domain"])
        writer.writerows(rows)
    return root


@pytest.mark.slow
def test_bench_exfecam_on_a_tactile_manifest_folder(
    tmp_path, capsys, monkeypatch, one_thread
) -> None:
    monkeypatch.setenv("CLFUSION_CACHE", str(tmp_path / "cache"))
    objects = ("blue_bear", "book", "med_coke", "none")
    data = write_folder(tmp_path / "grasps", objects, range(1, 21))
    out = tmp_path / "out"
    code, stdout, err = _run(
        capsys,
        "bench",
        "--strategy",
        "exfecam",
        "--data",
        str(data),
        "--seeds",
        "2",
        "--experiences",
        "2",
        "--pretrain",
        "shared",
        "--quiet",
        "--out",
        str(out),
    )
    assert code == 0, err
    assert "encoders: no pretrain rows: carved 16 of 80" in err
    # each of the 2 seeds pre-trains its own extractor of each of the 2 domains
    assert err.count("tactile extractor on 16 pretrain rows, pre-trained") == 4
    result = json.loads((out / "results.json").read_text())
    assert result["domains"] == ["encoders", "taxels"]
    assert result["classes"] == sorted(objects)
    assert all(len(s) == 2 for d in result["domains"] for s in result["a_t"][d])
    # 4 real objects by touch in 2 experiences: chance A_T is (50 + 25) / 2 = 37.5%, pure
    # forgetting (100 + 50) / 2 = 75%, both computed from the plan
    assert_learns(result)
    # fused is over all 4 objects: chance 25%, pure forgetting 50%
    plan = result["per_seed"][0]["plan"]
    final_forgetting = 100 * len(plan[-1]["classes"]) / len({c for e in plan for c in e["classes"]})
    assert result["fused"]["mean"] > final_forgetting + (100 - final_forgetting) / 3
    # fused accuracy per experience of the second domain; the last one is the final fused one
    assert list(result["fused_a_t"]) == ["taxels"] and result["noise"] is None
    for per_exp, seed in zip(result["fused_a_t"]["taxels"], result["per_seed"], strict=True):
        assert len(per_exp) == 2 and per_exp[-1] == pytest.approx(seed["fused"])
    assert "fused a_t[taxels]" in stdout


@pytest.mark.parametrize("split_of_odd", ["pretrain", "test"])
def test_a_channel_count_differing_from_its_domain_names_the_row(
    tmp_path, capsys, split_of_odd
) -> None:
    """One encoders file holds the 60 taxels: the error names its manifest row and file, both
    when it is a pre-training row (statistics) and when it is a stream row."""
    data = write_folder(tmp_path / "grasps", ("blue_bear", "none"), range(1, 7))
    odd = icub_grasp("none_3")[:, 14:]
    with open(data / "encoders" / "none_3.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([f"taxel{k}" for k in range(60)])
        writer.writerows(odd.tolist())
    lines = (data / "manifest.csv").read_text().splitlines()
    fixed = [lines[0]]
    for n, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        trial = int(cells[0].rsplit("_", 1)[1].split(".")[0])
        split = {1: "pretrain", 2: "pretrain", 3: "test", 4: "test"}.get(trial, "train")
        if cells[0] == "encoders/none_3.csv":
            split, row = split_of_odd, n
        cells[4] = split
        fixed.append(",".join(cells))
    (data / "manifest.csv").write_text("\n".join(fixed) + "\n")
    code, _, err = _run(
        capsys,
        "bench",
        "--strategy",
        "exfecam",
        "--data",
        str(data),
        "--quiet",
        "--pretrain=shared",
    )
    assert code == 1
    assert f"manifest.csv row {row} (encoders/none_3.csv)" in err
    assert "60 channels" in err and "9 channels" in err and "'encoders'" in err
    assert len(err.strip().splitlines()) == 1


def test_a_bad_cell_in_a_tactile_file_names_the_row(tmp_path, capsys) -> None:
    data = write_folder(tmp_path / "grasps", ("blue_bear", "none"), range(1, 5))
    path = data / "encoders" / "none_2.csv"
    lines = path.read_text().splitlines()
    lines[3] = lines[3].replace(lines[3].split(",")[4], "n/a", 1)
    path.write_text("\n".join(lines) + "\n")
    code, _, err = _run(
        capsys,
        "bench",
        "--strategy",
        "exfecam",
        "--data",
        str(data),
        "--quiet",
        "--pretrain=shared",
    )
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert (
        "encoders/none_2.csv" in err and "row 4, column 5 (joint11): 'n/a' is not a number" in err
    )
