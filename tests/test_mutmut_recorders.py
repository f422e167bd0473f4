"""What mutation testing of ``clfusion/experiment/recorders.py`` found untested
(docs/reliability.md, "Mutation testing"): ``experiences.csv`` byte for byte after each
experience, a metric plugin's cells, and the rows a resumed run keeps. The expected files are
written out by hand."""

from __future__ import annotations

from types import SimpleNamespace

from clfusion.experiment.recorders import ExperienceTable

#: the stream's class names: the table writes names, not indices (one holds a space)
NAMES = [f"c{i}" for i in range(10)] + ["blue bear"]
HEADER = "strategy,seed,experience,domain,domain_index,classes,a_t,accuracy_row,memory_bytes"


def _after(table: ExperienceTable, seed: int, index: int, **extra) -> None:
    table.clfusion_after_experience(
        run={"strategy": "exfecam", "seed": seed},
        experience={"index": index, "domain": "voice", "domain_index": 1, "classes": [3, 10]},
        metrics={"a_t": 87.5, "accuracy_row": [100.0, 2 / 3 * 100], **extra},
        strategy=SimpleNamespace(memory_bytes=lambda: 4096.0),
    )


def test_each_experience_rewrites_the_whole_file_with_four_decimals(tmp_path):
    table = ExperienceTable(tmp_path, NAMES)
    _after(table, 0, 0)
    row = "exfecam,0,0,voice,1,c3|blue bear,87.5000,100.0000 66.6667,4096"
    assert (tmp_path / "experiences.csv").read_text(encoding="utf-8") == f"{HEADER}\n{row}\n"
    _after(table, 0, 1, bwt=-1.25, fwt=None)
    _after(table, 1, 0, bwt=float("nan"), fwt=3)
    want = (
        f"{HEADER},bwt,fwt\n"
        f"{row},,\n"
        "exfecam,0,1,voice,1,c3|blue bear,87.5000,100.0000 66.6667,4096,-1.2500,\n"
        "exfecam,1,0,voice,1,c3|blue bear,87.5000,100.0000 66.6667,4096,,3.0000\n"
    )
    assert (tmp_path / "experiences.csv").read_text(encoding="utf-8") == want


def test_resume_keeps_the_finished_experiences_and_the_metric_columns(tmp_path):
    first = ExperienceTable(tmp_path, NAMES)
    for seed, index in ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0)):
        _after(first, seed, index, bwt=1.0)
    again = ExperienceTable(tmp_path, NAMES)
    again.resume(seeds_done=1, current_seed_done=1)  # seed 0 whole, experience 0 of seed 1
    assert [(r["seed"], r["experience"]) for r in again.rows] == [
        ("0", "0"),
        ("0", "1"),
        ("1", "0"),
    ]
    assert again.extra == ["bwt"]
    _after(again, 1, 1, bwt=2.0)
    lines = (tmp_path / "experiences.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0] == f"{HEADER},bwt"
    assert [line.split(",")[1:3] for line in lines[1:]] == [
        ["0", "0"],
        ["0", "1"],
        ["1", "0"],
        ["1", "1"],
    ]
    assert lines[-1].endswith(",4096,2.0000")


def test_resume_without_a_file_starts_empty(tmp_path):
    table = ExperienceTable(tmp_path, NAMES)
    table.resume(seeds_done=3, current_seed_done=2)
    assert table.rows == [] and table.extra == []
