"""Qwen2.5-VL + LoRA backend on a tiny randomly initialised Qwen2.5-VL (real classes, real loading
code through from_pretrained on a local folder, no downloads)."""

import numpy as np
import pytest

transformers = pytest.importorskip("transformers")
pytest.importorskip("peft")

from woi.perception.qwen_lora import QwenLora, QwenLoraConfig, parse_mu  # noqa: E402


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from woi.perception.qwen_tiny import build_tiny_qwen

    return build_tiny_qwen(tmp_path_factory.mktemp("tiny_qwen"))


def _toy_set():
    """Dark images labeled 0.1 (ice-like), bright ones 0.9: learnable from pixels alone."""
    rng = np.random.default_rng(0)
    imgs = np.stack([np.full((60, 70, 3), c, np.uint8) for c in (25, 230, 25, 230)])
    return (imgs + rng.integers(0, 12, imgs.shape)).astype(np.uint8), np.array([0.1, 0.9, 0.1, 0.9])


def _cfg(path, **kw):
    return QwenLoraConfig(model=str(path), rank=4, image_size=56, local_files_only=True, dropout=0.0, **kw)


def test_lora_targets_the_language_models_projections(tiny_model):
    vlm = QwenLora(_cfg(tiny_model), trainable=True)
    names = [n for n, p in vlm.model.named_parameters() if p.requires_grad]
    for proj in ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"):
        assert any(f"{proj}.lora_A" in n and "language_model" in n for n in names), proj
        assert any(f"{proj}.lora_B" in n for n in names)
    assert not any("visual" in n for n in names)  # vision tower frozen unless lora_vision
    assert any("mu_head" in n for n in names)
    a = next(p for n, p in vlm.model.named_parameters() if "q_proj.lora_A" in n)
    assert a.shape[0] == 4  # rank from the config
    assert vlm.model.get_base_model().is_gradient_checkpointing


@pytest.mark.slow  # ~20 s on 2 busy cores: eight backward passes through the (tiny) VLM
def test_training_lowers_the_loss_and_adapter_round_trip(tiny_model, tmp_path):
    import torch

    torch.manual_seed(0)
    vlm = QwenLora(_cfg(tiny_model), trainable=True)
    imgs, mu = _toy_set()
    opt = torch.optim.AdamW(vlm.trainable_parameters(), lr=3e-3)
    losses = []
    for _ in range(8):
        vlm.model.train()
        loss = vlm.loss(imgs, mu)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    before = vlm.predict(imgs)
    assert before[1] > before[0]  # learned bright → higher μ
    vlm.save(tmp_path / "adapter")
    # reload through the registry: a fresh base model from the folder + the saved adapter and head
    from woi.perception.base import make_predictor

    pred = make_predictor("qwen_lora", adapter=tmp_path / "adapter", model=str(tiny_model),
                          cfg=QwenLoraConfig(local_files_only=True))
    after = pred.predict(imgs)
    np.testing.assert_allclose(after, before, atol=1e-6)
    fresh = QwenLora(_cfg(tiny_model)).predict(imgs)  # without the adapter the outputs differ
    assert np.abs(fresh - before).max() > 0.05
    assert pred.vlm.cfg.rank == 4 and pred.vlm.cfg.image_size == 56  # settings came with the adapter


def test_inference_on_real_rendered_images(tiny_model):
    from woi.data.synthetic import SynthConfig, TerrainRenderer
    from woi.perception.qwen_lora import QwenLoraPredictor

    tr = TerrainRenderer(SynthConfig(image_size=64, texture_size=64, scene="own"))
    try:
        tile, _ = tr.show_surface("snowy", 1)
        imgs = np.stack([tr.render(tr.sample_pose(tile, np.random.default_rng(i))) for i in range(3)])
    finally:
        tr.close()
    pred = QwenLoraPredictor(cfg=_cfg(tiny_model), batch_size=2)
    out = pred.predict_timed(imgs)
    assert out.mu.shape == (3,) and np.all((out.mu >= 0) & (out.mu <= 1))
    np.testing.assert_allclose(out.mu, 0.5, atol=1e-6)  # zero-initialised head: exactly mid-range


@pytest.mark.slow  # ~20 s: LM-loss steps plus greedy decoding
def test_text_mode_training_step_lowers_lm_loss(tiny_model):
    import torch

    torch.manual_seed(0)
    vlm = QwenLora(_cfg(tiny_model, mode="text"), trainable=True)
    imgs, mu = _toy_set()
    opt = torch.optim.AdamW(vlm.trainable_parameters(), lr=5e-3)
    first = last = None
    for _ in range(5):
        loss = vlm.loss(imgs, mu)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
        last = loss.item()
    assert last < first
    out = vlm.predict(imgs[:2])  # generate + parse: a number in [0, 1] or NaN (reported as failure)
    assert out.shape == (2,) and all(np.isnan(v) or 0 <= v <= 1 for v in out)


def test_parse_mu():
    assert parse_mu("0.45") == pytest.approx(0.45)
    assert parse_mu("mu is 0 . 3") == 0.0
    assert parse_mu("1.7") == 1.0
    assert np.isnan(parse_mu("slippery"))


def test_missing_adapter_dir_names_it(tiny_model, tmp_path):
    with pytest.raises(FileNotFoundError, match="no_such_adapter"):
        QwenLora(_cfg(tiny_model), adapter=tmp_path / "no_such_adapter")


def test_bad_image_shape_is_rejected_before_the_model(tiny_model):
    from woi.data.images import ImageError
    from woi.perception.qwen_lora import QwenLoraPredictor

    pred = QwenLoraPredictor(cfg=_cfg(tiny_model))
    with pytest.raises(ImageError, match=r"\(4, 4\)"):
        pred.predict(np.zeros((4, 4), np.uint8))


@pytest.mark.slow  # loads the tiny VLM twice and runs a few training steps
def test_cli_train_and_eval_qwen_lora(tiny_model, tmp_path):
    import json

    from woi.cli import main

    ds = tmp_path / "ds"
    assert main(["dataset", "synth", "--out", str(ds), "--per-surface", "3", "--views-per-scene", "1",
                 "--size", "32", "--scene", "own", "--fractions", "0.34", "0.33", "0.33"]) == 0
    m = str(ds / "manifest.jsonl")
    adapter = tmp_path / "adapter"
    assert main(["predictor", "train", "--backend", "qwen_lora", "--manifest", m, "--model", str(tiny_model),
                 "--local-files-only", "--out", str(adapter), "--rank", "2", "--image-size", "28",
                 "--epochs", "1", "--max-steps", "2", "--batch-size", "5"]) == 0
    assert (adapter / "adapter_config.json").is_file()
    assert main(["predictor", "eval", "--backend", "qwen_lora", "--manifest", m, "--model", str(tiny_model),
                 "--local-files-only", "--checkpoint", str(adapter), "--split", "test",
                 "--json", str(tmp_path / "e.json"), "--plot", str(tmp_path / "e.png")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["n"] == 10
