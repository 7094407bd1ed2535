"""Surface table, manifest I/O + validation, splits by source."""

import json

import numpy as np
import pytest

from woi.data.images import save_image
from woi.data.manifest import Manifest, ManifestError, SplitConfig, make_row, read_manifest, split_by_source
from woi.data.surfaces import SURFACE_NAMES, SURFACES, Surface, canonical_name, get_surface


def test_table_has_the_papers_ten_surfaces_with_sources_and_spreads():
    assert len(SURFACES) == 10
    for s in SURFACES:
        assert 0 <= s.mu_low <= s.mu <= s.mu_high <= 1
        assert len(s.source) > 10
    assert get_surface("icy").mu < get_surface("snowy").mu < get_surface("dry_street").mu
    assert canonical_name("Dry Street") == "dry_street"
    with pytest.raises(KeyError, match="lava"):
        get_surface("lava")
    with pytest.raises(ValueError, match="mu"):
        Surface("x", 1.3, 0.1, 1.5, "bad")


def _dataset(tmp_path, n_sources=6, frames=3):
    rows = []
    for s in ("icy", "grassy"):
        for k in range(n_sources):
            for f in range(frames):
                rel = f"img/{s}_{k}_{f}.png"
                save_image(tmp_path / rel, np.full((8, 8, 3), 10 * k + f, np.uint8))
                rows.append(make_row(rel, s, f"{s}-video{k}", licence="CC0", meta={"frame": f}))
    return Manifest(rows, tmp_path)


@pytest.mark.parametrize("suffix", [".jsonl", ".csv"])
def test_manifest_round_trip(tmp_path, suffix):
    m = _dataset(tmp_path)
    split_by_source(m.rows, SplitConfig(0.6, 0.2, 0.2, seed=3))
    path = m.write(tmp_path / f"manifest{suffix}")
    back = read_manifest(path)
    assert [r.to_dict() for r in back.rows] == [r.to_dict() for r in m.rows]


def test_split_is_by_source_never_by_frame_and_covers_each_surface(tmp_path):
    m = _dataset(tmp_path, n_sources=10)
    split_by_source(m.rows, SplitConfig(0.6, 0.2, 0.2, seed=1))
    by_source = {}
    for r in m.rows:
        by_source.setdefault(r.source_id, set()).add(r.split)
    assert all(len(v) == 1 for v in by_source.values())
    for s in ("icy", "grassy"):
        assert {r.split for r in m.rows if r.surface == s} == {"train", "val", "test"}
    m.validate()
    # a different seed changes the assignment (it is not a fixed pattern)
    first = [r.split for r in m.rows]
    split_by_source(m.rows, SplitConfig(0.6, 0.2, 0.2, seed=2))
    assert [r.split for r in m.rows] != first


def test_validation_names_the_row_and_missing_file(tmp_path):
    m = _dataset(tmp_path)
    (tmp_path / m.rows[4].image).unlink()
    with pytest.raises(ManifestError, match=r"row 4 .*missing.*icy_1_1\.png"):
        m.validate()
    m2 = _dataset(tmp_path / "b")
    m2.rows[0].split, m2.rows[1].split = "train", "test"  # same source (icy-video0) in two splits
    with pytest.raises(ManifestError, match="icy-video0"):
        m2.validate()
    m2.rows[0].split = m2.rows[1].split = ""
    m2.rows[2].mu = 1.7
    with pytest.raises(ManifestError, match="mu=1.7"):
        m2.validate()


def test_bad_manifest_lines_name_file_and_line(tmp_path):
    p = tmp_path / "m.jsonl"
    p.write_text(json.dumps({"image": "a.png", "surface": "icy", "mu": 0.1, "source_id": "v"}) + "\n{oops\n")
    with pytest.raises(ManifestError, match=r"m\.jsonl:2"):
        read_manifest(p)
    p.write_text(json.dumps({"image": "a.png", "surface": "icy"}) + "\n")
    with pytest.raises(ManifestError, match=r"missing field.*mu"):
        read_manifest(p)


def test_split_config_rejects_bad_fractions():
    with pytest.raises(ValueError, match="sum to 1"):
        SplitConfig(0.5, 0.2, 0.2)


def test_hf_export(tmp_path):
    pytest.importorskip("datasets")
    from woi.data.manifest import to_hf_dataset

    m = _dataset(tmp_path)
    split_by_source(m.rows, SplitConfig(0.6, 0.2, 0.2))

    dd = to_hf_dataset(m)
    assert set(dd) == {"train", "val", "test"}
    assert sum(len(v) for v in dd.values()) == len(m)
    ex = dd["train"][0]
    assert ex["image"].size == (8, 8)
    assert dd["train"].features["surface"].names == list(SURFACE_NAMES)
