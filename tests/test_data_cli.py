"""`woi dataset` through the real dispatcher."""

import json

import pytest

from woi.cli import main


def test_synth_stats_split_export(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["dataset", "synth", "--out", str(out), "--per-surface", "4", "--views-per-scene", "2",
                 "--size", "32", "--fractions", "0.5", "0.25", "0.25"]) == 0
    assert main(["dataset", "stats", str(out / "manifest.jsonl"), "--sheet", str(tmp_path / "sheet.png")]) == 0
    text = capsys.readouterr().out
    assert "marshy" in text and "all" in text
    assert (tmp_path / "sheet.png").stat().st_size > 1000
    assert main(["dataset", "split", str(out / "manifest.jsonl"), "--out", str(tmp_path / "re.csv"),
                 "--fractions", "1", "0", "0"]) == 0
    assert main(["dataset", "export", str(tmp_path / "re.csv"), "--out", str(tmp_path / "flat"),
                 "--format", "jsonl"]) == 0
    rows = [json.loads(line) for line in (tmp_path / "flat.jsonl").read_text().splitlines()]
    assert len(rows) == 40 and {r["split"] for r in rows} == {"train"}
    datasets = pytest.importorskip("datasets")
    assert main(["dataset", "export", str(out / "manifest.jsonl"), "--out", str(tmp_path / "hf")]) == 0
    dd = datasets.load_from_disk(str(tmp_path / "hf"))
    assert sum(len(v) for v in dd.values()) == 40 and dd["train"][0]["image"].size == (32, 32)


def test_build_reports_missing_args(tmp_path, capsys):
    assert main(["dataset", "build", "--out", str(tmp_path)]) == 2
    assert "--videos" in capsys.readouterr().err
