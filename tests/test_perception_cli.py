"""`woi predictor train|eval|fit-noise` end to end on a tiny synthetic set."""

import json

from woi.cli import main


def test_train_eval_fit_noise(tmp_path, capsys):
    ds = tmp_path / "ds"
    assert main(["dataset", "synth", "--out", str(ds), "--per-surface", "6", "--views-per-scene", "2",
                 "--size", "32", "--fractions", "0.34", "0.33", "0.33"]) == 0
    m = str(ds / "manifest.jsonl")
    ck = tmp_path / "ck"
    assert main(["predictor", "train", "--backend", "cnn", "--manifest", m, "--out", str(ck), "--epochs", "1",
                 "--log", str(tmp_path / "train.log")]) == 0
    assert "val_mae" in (tmp_path / "train.log").read_text()
    assert main(["predictor", "eval", "--backend", "cnn", "--manifest", m, "--checkpoint", str(ck),
                 "--split", "test", "--plot", str(tmp_path / "eval.png"), "--json", str(tmp_path / "eval.json")]) == 0
    out = capsys.readouterr().out
    assert "MAE" in out and "icy" in out
    res = json.loads((tmp_path / "eval.json").read_text())
    assert res["n"] == 20 and set(res["per_surface"]) >= {"icy", "marshy"}
    assert (tmp_path / "eval.png").stat().st_size > 5000
    nm = tmp_path / "nm.json"
    assert main(["predictor", "fit-noise", "--backend", "cnn", "--manifest", m, "--checkpoint", str(ck),
                 "--out", str(nm)]) == 0
    d = json.loads(nm.read_text())
    assert d["schema"] == "woi.noise_model/1" and d["fitted_on"]["split"] == "val" and len(d["surfaces"]) == 10
