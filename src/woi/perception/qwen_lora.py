"""Qwen2.5-VL-7B-Instruct + LoRA friction predictor (§3.2 of the paper), via transformers + peft.

The base VLM is frozen; LoRA adds ΔW = B·A (B ∈ R^{d×r}, A ∈ R^{r×k}, rank r from
`QwenLoraConfig.rank`) to the language model's attention (q/k/v/o) and MLP (gate/up/down)
projections (the vision tower's too with `lora_vision=True`).

Output mode — regression head by default, parsed text as a flag (`mode="text"`):
  * "regression": the last layer's hidden state at the final prompt token goes through a linear
    head and a sigmoid → μ ∈ (0, 1), trained with an L1 loss on μ. Chosen as the default because
    it optimises the metric we report directly, needs one forward pass and no decoding (what a 1 Hz
    on-robot loop wants), and always yields a valid number in range — no parse failures and no
    quantisation of μ to a few digit tokens. The head is saved with the adapter through peft
    (`modules_to_save=["mu_head"]`).
  * "text": the model is taught to answer the prompt with μ written as "0.45"; training uses the
    LM loss on the answer tokens and inference decodes greedily and parses the first number (NaN if
    none, which the 1 Hz service reports as a failed prediction). Keeps the pretrained LM head,
    so the model can also be queried zero-shot, at the price of decoding and parsing.

Inputs: images are resized to `image_size` squared (a multiple of 28: Qwen2.5-VL's 14-px patches
merged 2×2), so every image gives the same number of vision tokens and a batch needs no padding.
The tokenizer and image processor are loaded separately rather than through
`Qwen2_5_VLProcessor`: that class insists on a video processor, which needs torchvision, and we
only use images; the image-token expansion it does is reproduced in `encode`.
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from woi.perception.base import FrictionPredictor, register

LORA_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
WOI_CONFIG = "woi_qwen_lora.json"  # our config, saved beside peft's adapter files


@dataclass
class QwenLoraConfig:
    model: str = "Qwen/Qwen2.5-VL-7B-Instruct"  # hub id or local folder (from_pretrained)
    rank: int = 16
    alpha: float = 32.0
    dropout: float = 0.05
    target_modules: tuple[str, ...] = LORA_TARGETS
    lora_vision: bool = False  # also adapt the vision tower's MLPs
    mode: str = "regression"  # "regression" (head) or "text" (parse generated digits)
    image_size: int = 224  # square side in pixels, multiple of 28 → (224/28)² = 64 vision tokens
    prompt: str = "What is the friction coefficient of the ground ahead?"
    dtype: str = "auto"  # "auto" (bf16 on CUDA, fp32 on CPU), "bfloat16", "float32"
    device: str = "auto"  # "auto" → cuda if available
    gradient_checkpointing: bool = True
    local_files_only: bool = False  # True: never touch the network (offline machines, tests)
    max_new_tokens: int = 6  # text mode

    def __post_init__(self) -> None:
        if self.rank < 1:
            raise ValueError(f"rank={self.rank} must be >= 1")
        if self.mode not in ("regression", "text"):
            raise ValueError(f"mode={self.mode!r} must be 'regression' or 'text'")
        if self.image_size % 28:
            raise ValueError(f"image_size={self.image_size} must be a multiple of 28")
        self.target_modules = tuple(self.target_modules)


@dataclass
class QwenTrainConfig:
    epochs: int = 3
    batch_size: int = 4
    lr: float = 1e-4  # LoRA matrices
    head_lr: float = 1e-3  # regression head
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    time_cap_s: float = 3600.0
    max_steps: int | None = None
    seed: int = 0
    log_every: int = 10  # steps


def _torch_setup(cfg: QwenLoraConfig):
    import torch

    device = ("cuda" if torch.cuda.is_available() else "cpu") if cfg.device == "auto" else cfg.device
    if cfg.dtype == "auto":
        dtype = torch.bfloat16 if device.startswith("cuda") and torch.cuda.is_bf16_supported() else torch.float32
    else:
        dtype = {"bfloat16": torch.bfloat16, "float32": torch.float32, "float16": torch.float16}[cfg.dtype]
    return device, dtype


def parse_mu(text: str) -> float:
    """First number in `text`, clipped to [0, 1]; NaN if there is none."""
    m = re.search(r"\d*\.\d+|\d+", text)
    return float(min(1.0, max(0.0, float(m.group())))) if m else float("nan")


class QwenLora:
    """The resident model: tokenizer, image processor, base VLM with LoRA (and head)."""

    def __init__(self, cfg: QwenLoraConfig | None = None, adapter: str | Path | None = None,
                 trainable: bool = False):
        import torch
        from peft import LoraConfig, PeftModel, get_peft_model
        from transformers import AutoImageProcessor, AutoTokenizer, Qwen2_5_VLForConditionalGeneration

        cfg = cfg or QwenLoraConfig()
        if adapter is not None:
            adapter = Path(adapter)
            if not (adapter / "adapter_config.json").is_file():
                raise FileNotFoundError(f"LoRA adapter not found: {adapter} (no adapter_config.json in it)")
            saved = adapter / WOI_CONFIG
            if saved.is_file():  # the adapter's own settings win, except where the base model lives
                d = json.loads(saved.read_text())
                d.update(model=cfg.model, device=cfg.device, dtype=cfg.dtype, local_files_only=cfg.local_files_only)
                cfg = QwenLoraConfig(**d)
        self.cfg = cfg
        self.device, self.dtype = _torch_setup(cfg)
        kw = {"local_files_only": cfg.local_files_only}
        self.tokenizer = AutoTokenizer.from_pretrained(cfg.model, **kw)
        self.image_processor = AutoImageProcessor.from_pretrained(cfg.model, **kw)
        base = Qwen2_5_VLForConditionalGeneration.from_pretrained(cfg.model, dtype=self.dtype, **kw)
        hidden = base.config.text_config.hidden_size
        # The regression head lives on the base model so peft saves and restores it with the adapter.
        base.mu_head = torch.nn.Linear(hidden, 1, dtype=torch.float32)
        torch.nn.init.zeros_(base.mu_head.weight)
        torch.nn.init.zeros_(base.mu_head.bias)  # sigmoid(0) = 0.5: start mid-range
        if cfg.gradient_checkpointing and trainable:
            base.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
            base.config.use_cache = False
        if adapter is not None:
            self.model = PeftModel.from_pretrained(base, str(adapter), is_trainable=trainable)
        else:
            scope = r".*" if cfg.lora_vision else r".*language_model.*"
            targets = scope + r"\.(" + "|".join(cfg.target_modules) + r")$"
            lcfg = LoraConfig(r=cfg.rank, lora_alpha=cfg.alpha, lora_dropout=cfg.dropout, target_modules=targets,
                              modules_to_save=["mu_head"] if cfg.mode == "regression" else None, bias="none")
            self.model = get_peft_model(base, lcfg)
        self.model.to(self.device)
        self.model.train(trainable)
        self.image_token = getattr(self.tokenizer, "image_token", None) or "<|image_pad|>"
        self.merge = int(getattr(self.image_processor, "merge_size", 2))

    # -- inputs --
    def prompt_text(self, n_image_tokens: int) -> str:
        return ("<|im_start|>user\n<|vision_start|>" + self.image_token * n_image_tokens + "<|vision_end|>"
                + self.cfg.prompt + "<|im_end|>\n<|im_start|>assistant\n")

    def encode(self, images: np.ndarray, answers: list[str] | None = None) -> dict:
        """uint8 N×H×W×3 → model inputs on device (answers appended for text-mode training)."""
        from PIL import Image

        s = self.cfg.image_size
        pil = [Image.fromarray(im).resize((s, s), Image.BICUBIC) for im in images]
        vis = self.image_processor(images=pil, size={"shortest_edge": s * s, "longest_edge": s * s},
                                   return_tensors="pt")
        n_tok = int(vis["image_grid_thw"][0].prod()) // (self.merge**2)
        texts = [self.prompt_text(n_tok)] * len(pil)
        if answers is not None:
            texts = [t + a + "<|im_end|>" for t, a in zip(texts, answers)]
        tok = self.tokenizer(texts, return_tensors="pt", padding=True)
        out = {**tok, "pixel_values": vis["pixel_values"].to(self.dtype), "image_grid_thw": vis["image_grid_thw"]}
        if answers is not None:
            prompt_len = len(self.tokenizer(self.prompt_text(n_tok))["input_ids"])
            labels = tok["input_ids"].clone()
            labels[:, :prompt_len] = -100
            labels[tok["attention_mask"] == 0] = -100
            out["labels"] = labels
        return {k: (v.to(self.device) if hasattr(v, "to") else v) for k, v in out.items()}

    def _autocast(self):
        import torch

        on = self.dtype == torch.bfloat16
        return torch.autocast(device_type="cuda" if self.device.startswith("cuda") else "cpu",
                              dtype=torch.bfloat16, enabled=on)

    # -- outputs --
    def mu_regression(self, inputs: dict):
        """μ (N,) from the head on the last prompt token's last hidden state."""
        import torch

        base = self.model.get_base_model()
        with self._autocast():
            # The inner Qwen2_5_VLModel (LoRA layers are injected in place) skips the LM head.
            hs = base.model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                            pixel_values=inputs["pixel_values"],
                            image_grid_thw=inputs["image_grid_thw"]).last_hidden_state
        last = hs[:, -1].float()  # no padding: every sequence ends at its final prompt token
        return torch.sigmoid(base.mu_head(last)).squeeze(-1)

    def loss(self, images: np.ndarray, mu):
        import torch

        mu = torch.as_tensor(mu, dtype=torch.float32, device=self.device)
        if self.cfg.mode == "regression":
            return torch.nn.functional.l1_loss(self.mu_regression(self.encode(images)), mu)
        inputs = self.encode(images, answers=[f"{float(m):.2f}" for m in mu])
        with self._autocast():
            return self.model(**inputs).loss

    def predict(self, images: np.ndarray) -> np.ndarray:
        import torch

        self.model.eval()
        with torch.inference_mode():
            inputs = self.encode(images)
            if self.cfg.mode == "regression":
                return self.mu_regression(inputs).cpu().numpy()
            with self._autocast():
                out = self.model.generate(**inputs, max_new_tokens=self.cfg.max_new_tokens, do_sample=False)
            texts = self.tokenizer.batch_decode(out[:, inputs["input_ids"].shape[1]:], skip_special_tokens=True)
            return np.array([parse_mu(t) for t in texts], np.float32)

    def trainable_parameters(self):
        return [p for p in self.model.parameters() if p.requires_grad]

    def save(self, out_dir: str | Path) -> Path:
        out = Path(out_dir)
        self.model.save_pretrained(str(out))
        (out / WOI_CONFIG).write_text(json.dumps(asdict(self.cfg), indent=2))
        return out


@register("qwen_lora")
class QwenLoraPredictor(FrictionPredictor):
    """Keeps the VLM resident; `predict` runs batched inference."""

    name = "qwen_lora"

    def __init__(self, adapter: str | Path | None = None, model: str | None = None,
                 cfg: QwenLoraConfig | None = None, batch_size: int = 8):
        cfg = cfg or QwenLoraConfig()
        if model is not None:
            cfg = QwenLoraConfig(**{**asdict(cfg), "model": model})
        self.vlm = QwenLora(cfg, adapter=adapter, trainable=False)
        self.batch_size = batch_size

    def _predict(self, images: np.ndarray) -> np.ndarray:
        return np.concatenate([self.vlm.predict(images[i:i + self.batch_size])
                               for i in range(0, len(images), self.batch_size)])


def train_qwen_lora(manifest, out_dir: str | Path, cfg: QwenLoraConfig | None = None,
                    tcfg: QwenTrainConfig | None = None, log=print) -> dict:
    """LoRA fine-tuning on the manifest's train split; the adapter with the best val MAE is saved."""
    cfg, tcfg = cfg or QwenLoraConfig(), tcfg or QwenTrainConfig()
    import torch
    from tqdm import tqdm

    from woi.data.images import load_image

    torch.manual_seed(tcfg.seed)
    vlm = QwenLora(cfg, trainable=True)
    head = [p for n, p in vlm.model.named_parameters() if p.requires_grad and "mu_head" in n]
    lora = [p for n, p in vlm.model.named_parameters() if p.requires_grad and "mu_head" not in n]
    opt = torch.optim.AdamW([{"params": lora, "lr": tcfg.lr}, {"params": head, "lr": tcfg.head_lr}],
                            weight_decay=tcfg.weight_decay)
    train, val = manifest.subset("train").rows, manifest.subset("val").rows
    rng = np.random.default_rng(tcfg.seed)
    best = {"val_mae": math.inf, "epoch": -1, "steps": 0}
    t0, step = time.time(), 0
    for epoch in range(tcfg.epochs):
        vlm.model.train()
        order = rng.permutation(len(train))
        for i in tqdm(range(0, len(order), tcfg.batch_size), desc=f"epoch {epoch}", leave=False):
            rows = [train[j] for j in order[i:i + tcfg.batch_size]]
            imgs = np.stack([load_image(manifest.path_of(r)) for r in rows])
            loss = vlm.loss(imgs, [r.mu for r in rows])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(lora + head, tcfg.grad_clip)
            opt.step()
            step += 1
            if step % tcfg.log_every == 0:
                log(f"step {step} loss {loss.item():.4f} t {time.time() - t0:.0f}s")
            if (tcfg.max_steps and step >= tcfg.max_steps) or time.time() - t0 > tcfg.time_cap_s:
                break
        preds = np.concatenate([vlm.predict(np.stack([load_image(manifest.path_of(r)) for r in val[i:i + 8]]))
                                for i in range(0, len(val), 8)]) if val else np.array([])
        val_mae = float(np.nanmean(np.abs(preds - np.array([r.mu for r in val])))) if val else math.nan
        log(f"epoch {epoch} val_mae {val_mae:.4f}")
        if not val or val_mae < best["val_mae"]:
            best = {"val_mae": val_mae, "epoch": epoch, "steps": step}
            vlm.save(out_dir)
        if (tcfg.max_steps and step >= tcfg.max_steps) or time.time() - t0 > tcfg.time_cap_s:
            break
    return best
