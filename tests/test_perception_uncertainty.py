"""The CNN's uncertainty head, the conservative μ, fine-tuning from a checkpoint, mixed training sets."""

import warnings

import numpy as np
import pytest
import torch

from woi.perception.base import conservative_mu, make_predictor
from woi.perception.cnn import (
    CNNConfig,
    CNNTrainConfig,
    FrictionCNN,
    init_from,
    laplace_nll,
    save_checkpoint,
    to_tensor,
    train_cnn,
)


def test_conservative_mu_is_the_laplace_low_quantile():
    # Laplace CDF at μ + b·ln(2q) is q for q < 0.5.
    mu, b, q = 0.6, 0.1, 0.1
    low = conservative_mu(mu, b, q)
    assert low == pytest.approx(mu + b * np.log(2 * q))
    assert 0.5 * np.exp((low - mu) / b) == pytest.approx(q)
    np.testing.assert_allclose(conservative_mu([0.05, 0.9], [0.2, np.nan], 0.1), [0.0, 0.9])  # clip; no b: μ
    with pytest.raises(ValueError, match="quantile"):
        conservative_mu(0.5, 0.1, 0.7)


def test_uncertainty_head_predict_dist_and_fine_tune_start(tmp_path):
    torch.manual_seed(0)
    plain = FrictionCNN(CNNConfig(image_size=32, channels=(8, 16)))
    save_checkpoint(plain, tmp_path / "plain")
    unsure = init_from(FrictionCNN(CNNConfig(image_size=32, channels=(8, 16), uncertainty=True)), tmp_path / "plain")
    save_checkpoint(unsure, tmp_path / "unsure")
    imgs = np.random.default_rng(0).integers(0, 255, (4, 32, 32, 3), dtype=np.uint8)
    p0, p1 = make_predictor("cnn", checkpoint=tmp_path / "plain"), make_predictor("cnn", checkpoint=tmp_path / "unsure")
    mu0, b0 = p0.predict_dist(imgs)
    mu1, b1 = p1.predict_dist(imgs)
    assert np.isnan(b0).all()  # a μ-only checkpoint reports no uncertainty
    np.testing.assert_allclose(mu1, mu0, atol=1e-6)  # fine-tuning starts from the checkpoint's μ
    np.testing.assert_allclose(b1, 0.05, atol=2e-3)
    np.testing.assert_allclose(p1.predict(imgs), mu1, atol=1e-6)
    with pytest.raises(ValueError, match="channels"):
        init_from(FrictionCNN(CNNConfig(image_size=32, channels=(8, 8))), tmp_path / "plain")


def test_laplace_loss_learns_larger_scale_where_errors_are_larger():
    y = torch.tensor([0.5, 0.5])
    mu = torch.tensor([0.5, 0.2])
    b = torch.tensor([0.05, 0.05], requires_grad=True)
    laplace_nll(mu, b, y).backward()
    assert b.grad[1] < 0 < b.grad[0]  # descent raises b where |y − μ| is large and lowers it where small


def test_read_only_frames_convert_without_a_warning():
    frame = np.zeros((2, 16, 16, 3), np.uint8)
    frame.setflags(write=False)  # as PIL-decoded images arrive
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        x = to_tensor(frame, 16)
    assert x.shape == (2, 3, 16, 16)


def test_train_on_mixed_groups_balances_and_keeps_last(tmp_path):
    rng = np.random.default_rng(0)
    # two groups: many dark images labelled 0.1, few bright images labelled 0.9
    dark = rng.integers(0, 40, (60, 32, 32, 3), dtype=np.uint8)
    bright = rng.integers(215, 255, (6, 32, 32, 3), dtype=np.uint8)
    x = torch.from_numpy(np.concatenate([dark, bright]))
    y = torch.tensor([0.1] * 60 + [0.9] * 6)
    groups = ["a|icy"] * 60 + ["b|ceramic_floor"] * 6
    cfg = CNNTrainConfig(epochs=6, batch_size=16, lr=3e-3, samples_per_epoch=64, balance_groups=True, select="last",
                         crop_prob=0.5, threads=1)
    logs = []
    best = train_cnn(None, tmp_path / "ck", cfg, CNNConfig(image_size=32, channels=(8, 16), uncertainty=True),
                     log=logs.append, train_data=(x, y, groups))
    assert best["epoch"] == 5 and any("2 (source, surface) groups" in m for m in logs)
    pred = make_predictor("cnn", checkpoint=tmp_path / "ck")
    mu, b = pred.predict_dist(np.concatenate([dark[:4], bright[:4]]))
    assert mu[4:].mean() > mu[:4].mean() + 0.3 and np.all(b > 0)
    with pytest.raises(ValueError, match="select"):
        CNNTrainConfig(select="best")


def test_calibrate_scale_follows_the_errors_and_leaves_mu(tmp_path):
    from woi.perception.cnn import calibrate_scale, predict_tensor

    torch.manual_seed(0)
    model = FrictionCNN(CNNConfig(image_size=32, channels=(8, 16), uncertainty=True)).eval()
    rng = np.random.default_rng(1)
    dark = torch.from_numpy(rng.integers(0, 40, (40, 32, 32, 3), dtype=np.uint8))
    bright = torch.from_numpy(rng.integers(215, 255, (40, 32, 32, 3), dtype=np.uint8))
    x = torch.cat([dark, bright])
    mu0 = torch.from_numpy(predict_tensor(model, x))
    # the model is right on dark images and 0.3 off on bright ones
    y = torch.cat([mu0[:40], (mu0[40:] + 0.3).clamp(0, 1)])
    info = calibrate_scale(model, x, y, steps=400)
    assert info["nll_after"] < info["nll_before"]
    np.testing.assert_allclose(predict_tensor(model, x), mu0.numpy(), atol=1e-6)
    _, b = model.forward_dist(to_tensor(x.numpy(), 32))
    assert b[40:].mean() > 3 * b[:40].mean()
    with pytest.raises(ValueError, match="uncertainty"):
        calibrate_scale(FrictionCNN(CNNConfig(image_size=32, channels=(8,))), x, y)


def test_metrics_score_spearman_sources_and_the_service_mu():
    from woi.perception.evaluate import metrics

    true = np.array([0.1, 0.1, 0.22, 0.88, 0.97, 0.74])
    pred = np.array([0.5, 0.2, 0.3, 0.8, 0.9, 0.7])
    scale = np.array([0.2, 0.02, np.nan, 0.3, 0.01, 0.05])
    res = metrics(pred, true, ["icy", "icy", "snowy", "wooden_floor", "ceramic_floor", "dry_street"],
                  source=["a", "a", "a", "b", "b", "b"], scale=scale, quantile=0.1, unsure_scale=0.1)
    assert res.spearman > 0.8 and set(res.per_source) == {"a", "b"}
    assert res.per_source["a"]["per_surface"]["icy"]["n"] == 2
    # only the unsure images (b > 0.1) get the low quantile; a NaN b leaves μ alone
    expected = np.array([0.5 + 0.2 * np.log(0.2), 0.2, 0.3, 0.8 + 0.3 * np.log(0.2), 0.9, 0.7]).clip(0, 1)
    np.testing.assert_allclose(res.service, expected)
    assert res.safety["slippery_safe_frac"] == pytest.approx(2 / 3)  # 0.5 on ice reads grippy
    assert res.service_safety["slippery_safe_frac"] == 1.0 and res.service_safety["unsure_frac"] == pytest.approx(2 / 6)
    assert res.service_safety["grippy_mean_shortfall"] > res.safety["grippy_mean_shortfall"]
    assert {"mu_service", "scale"} <= set(res.predictions()[0])


def test_loso_row_reports_a_held_out_source_and_marks_what_it_lacks():
    from woi.perception.evaluate import LOSO_HEADER, loso_row, metrics  # noqa: PLC0415

    true = np.array([0.1, 0.1, 0.9, 0.9])
    surface = ["icy", "icy", "wooden_floor", "wooden_floor"]
    held_out = metrics(np.array([0.2, 0.5, 0.8, 0.6]), true, surface).to_dict()
    row = loso_row("some_source", held_out, 0.0123)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert len(cells) == LOSO_HEADER.splitlines()[1].count("---")
    assert cells[:3] == ["some_source", "4", f"{held_out['mae']:.3f}"]
    assert "icy 0.250" in cells[4] and cells[5].startswith("50 %")   # one of the two ice photos read <= 0.35
    assert cells[7] == "–" and cells[8] == "0.0123"                  # no uncertainty measured: no unsure share
