"""A small plain-torch CNN that regresses μ from an image: the CPU default predictor.

Four stride-2 stages of (conv-BN-ReLU)×2, global average pooling, and a linear head with a sigmoid
so μ stays in [0, 1]. Trained with an L1 loss on the surface μ label (the label is the surface's
nominal μ, so this is effectively recognising the surface and reporting its μ). Photometric
augmentation (brightness, contrast, colour gain), random crops and flips stand in for lighting and
framing we did not render.

With `CNNConfig.uncertainty` the head has a second output, the scale b of a Laplace distribution
around μ, trained by its negative log-likelihood |y − μ| / b + log b: b is large where the model's
errors are large, so it is the predictor's uncertainty, and μ + b·ln(2α) is its α-quantile (the
conservative μ the friction service passes when unsure). Training can mix several manifests
(synthetic renders and real photos), draw each (source, surface) group equally often, and start
from an existing checkpoint.

The checkpoint is a folder: `model.pt` (state dict) + `config.json` (CNNConfig) + `metrics.json`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from woi.perception.base import FrictionPredictor, register
from woi.utils.safe_load import load_model_folder

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "predictor_cnn"


@dataclass
class CNNConfig:
    image_size: int = 96  # input side; other sizes are resized
    channels: tuple[int, ...] = (24, 48, 64, 96)
    dropout: float = 0.1
    uncertainty: bool = False  # a second head output: the Laplace scale b of the error


@dataclass
class CNNTrainConfig:
    epochs: int = 40
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    time_cap_s: float = 900.0  # stop (and keep the best model so far) after this much wall time
    threads: int = 2
    seed: int = 0
    brightness: float = 0.25  # ± multiplicative brightness jitter
    contrast: float = 0.2
    colour_gain: float = 0.08  # ± per-channel gain
    crop_prob: float = 0.0  # chance of a random crop (resized back) per image
    crop_min: float = 0.6  # smallest crop side, as a fraction of the image side
    balance_groups: bool = False  # draw every (source, surface) group equally often
    samples_per_epoch: int = 0  # images drawn per epoch (0 = the training set's size)
    select: str = "val"  # "val": keep the epoch with the best val MAE; "last": keep the last epoch
    log_every: int = 1  # epochs

    def __post_init__(self) -> None:
        if self.select not in ("val", "last"):
            raise ValueError(f"select={self.select!r} must be 'val' or 'last'")
        if not 0 <= self.crop_prob <= 1 or not 0 < self.crop_min <= 1:
            raise ValueError(f"crop_prob={self.crop_prob} must be in [0, 1] and crop_min={self.crop_min} in (0, 1]")


class FrictionCNN(nn.Module):
    def __init__(self, cfg: CNNConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or CNNConfig()   # a fresh default per model: the config is mutable
        layers: list[nn.Module] = []
        c_in = 3
        for c in cfg.channels:
            layers += [
                nn.Conv2d(c_in, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
                nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
            ]
            c_in = c
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Dropout(cfg.dropout), nn.Linear(c_in, 2 if cfg.uncertainty else 1))
        # Normalisation constants live in the module so the checkpoint is self-contained.
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    def forward_dist(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """x: float N×3×H×W in [0, 1] → (μ (N,) in (0, 1), Laplace scale b (N,) > 0 or None)."""
        x = (x - self.mean) / self.std
        out = self.head(self.features(x).mean(dim=(2, 3)))
        mu = torch.sigmoid(out[:, 0])
        if not self.cfg.uncertainty:
            return mu, None
        return mu, nn.functional.softplus(out[:, 1]) + MIN_SCALE

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: float N×3×H×W in [0, 1] → μ (N,) in (0, 1)."""
        return self.forward_dist(x)[0]


MIN_SCALE = 1e-3  # floor of the Laplace scale, so the likelihood stays finite on perfect fits


def to_tensor(images: np.ndarray, size: int) -> torch.Tensor:
    """uint8 N×H×W×3 → float N×3×size×size in [0, 1]."""
    # torch.from_numpy warns on read-only arrays (PIL-decoded frames are): copy those.
    x = torch.from_numpy(np.require(images, requirements=("C", "W"))).permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (size, size):
        x = nn.functional.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return x


def augment(x: torch.Tensor, cfg: CNNTrainConfig, gen: torch.Generator) -> torch.Tensor:
    n = x.shape[0]
    b = 1 + (torch.rand(n, 1, 1, 1, generator=gen) * 2 - 1) * cfg.brightness
    c = 1 + (torch.rand(n, 1, 1, 1, generator=gen) * 2 - 1) * cfg.contrast
    g = 1 + (torch.rand(n, 3, 1, 1, generator=gen) * 2 - 1) * cfg.colour_gain
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - mean) * c + mean) * b * g
    flip = torch.rand(n, generator=gen) < 0.5
    x[flip] = x[flip].flip(-1)
    if cfg.crop_prob > 0:
        x = random_crop(x, cfg.crop_prob, cfg.crop_min, gen)
    return x.clamp(0, 1)


def random_crop(x: torch.Tensor, prob: float, min_side: float, gen: torch.Generator) -> torch.Tensor:
    """With probability `prob` per image, a random square-ish crop of side ≥ min_side, resized back."""
    n, _, h, w = x.shape
    out = x.clone()
    for i in torch.nonzero(torch.rand(n, generator=gen) < prob).flatten().tolist():
        s = min_side + (1 - min_side) * float(torch.rand(1, generator=gen))
        ch, cw = max(2, int(h * s)), max(2, int(w * s))
        top = int(torch.randint(0, h - ch + 1, (1,), generator=gen))
        left = int(torch.randint(0, w - cw + 1, (1,), generator=gen))
        out[i] = nn.functional.interpolate(x[i:i + 1, :, top:top + ch, left:left + cw], size=(h, w),
                                           mode="bilinear", align_corners=False)[0]
    return out


def load_checkpoint(path: str | Path = DEFAULT_CHECKPOINT) -> FrictionCNN:
    raw, state = load_model_folder(path, "model.pt", "woi CNN checkpoint")   # data only: no code runs while read
    model = FrictionCNN(CNNConfig(**{**raw, "channels": tuple(raw["channels"])}))
    model.load_state_dict(state)
    return model.eval()


def init_from(model: FrictionCNN, checkpoint: str | Path) -> FrictionCNN:
    """Copy a checkpoint's weights into `model` (same channels): a μ-only head fills the μ output and
    the scale output starts at b ≈ 0.05, so fine-tuning starts from the checkpoint's predictions."""
    src = load_checkpoint(checkpoint)
    if tuple(src.cfg.channels) != tuple(model.cfg.channels):
        raise ValueError(f"checkpoint {checkpoint}: channels {src.cfg.channels} differ from {model.cfg.channels}")
    state = src.state_dict()
    w, b = state.pop("head.1.weight"), state.pop("head.1.bias")
    model.load_state_dict(state, strict=False)
    n = min(w.shape[0], model.head[1].weight.shape[0])
    with torch.no_grad():
        model.head[1].weight[:n] = w[:n]
        model.head[1].bias[:n] = b[:n]
        if model.cfg.uncertainty and w.shape[0] == 1:
            model.head[1].weight[1].zero_()
            model.head[1].bias[1] = float(np.log(np.expm1(0.05)))  # softplus⁻¹(0.05)
    return model


def save_checkpoint(model: FrictionCNN, path: str | Path, metrics: dict | None = None) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), path / "model.pt")
    (path / "config.json").write_text(json.dumps(asdict(model.cfg), indent=2))
    if metrics is not None:
        (path / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return path


@register("cnn")
class CNNPredictor(FrictionPredictor):
    name = "cnn"

    def __init__(self, checkpoint: str | Path | None = None, threads: int | None = None):
        self.model = load_checkpoint(checkpoint or DEFAULT_CHECKPOINT)
        if threads:
            torch.set_num_threads(threads)

    @torch.inference_mode()
    def _predict(self, images: np.ndarray) -> np.ndarray:
        return self.model(to_tensor(images, self.model.cfg.image_size)).numpy()

    @torch.inference_mode()
    def _predict_dist(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu, b = self.model.forward_dist(to_tensor(images, self.model.cfg.image_size))
        return mu.numpy(), (b.numpy() if b is not None else np.full(mu.shape, np.nan, np.float32))


# ---- training ------------------------------------------------------------------------------


def load_rows(manifest, rows, size: int, desc: str = "load") -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    """The given rows' images as one uint8 tensor (they are small), their μ and surfaces."""
    from tqdm import tqdm

    from woi.data.images import load_image

    if not rows:
        raise ValueError(f"{desc}: no rows to load")
    imgs = np.stack([load_image(manifest.path_of(r), size=(size, size))
                     for r in tqdm(rows, desc=desc, leave=False)])
    mu = torch.tensor([r.mu for r in rows], dtype=torch.float32)
    return torch.from_numpy(imgs), mu, [r.surface for r in rows]


def load_split(manifest, split: str, size: int) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    """All images of a split as one uint8 tensor (they are small), their μ and surfaces."""
    rows = manifest.subset(split).rows
    if not rows:
        raise ValueError(f"manifest has no rows in split {split!r}")
    return load_rows(manifest, rows, size, desc=f"load {split}")


@torch.inference_mode()
def predict_tensor(model: FrictionCNN, imgs: torch.Tensor, batch: int = 256) -> np.ndarray:
    model.eval()
    out = [model(to_tensor(imgs[i:i + batch].numpy(), model.cfg.image_size)) for i in range(0, len(imgs), batch)]
    return torch.cat(out).numpy()


def laplace_nll(mu: torch.Tensor, b: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood of y under Laplace(μ, b), without the constant log 2."""
    return (torch.abs(y - mu) / b + torch.log(b)).mean()


def _gather(parts, size: int, split: str):
    """Concatenate parts, (manifest, rows) or (manifest, rows, label): images, μ, and a group per
    image, (label, surface) where a label is given (one group per surface of a whole rendered set),
    else (source, surface)."""
    xs, ys, groups = [], [], []
    for manifest, rows, *label in parts:
        if not rows:
            continue
        x, y, _ = load_rows(manifest, rows, size, desc=f"load {split}")
        xs.append(x)
        ys.append(y)
        groups += [f"{label[0] if label else r.source_id}|{r.surface}" for r in rows]
    if not xs:
        raise ValueError(f"no rows for the {split} set")
    return torch.cat(xs), torch.cat(ys), groups


def train_cnn(manifest, out_dir: str | Path, cfg: CNNTrainConfig | None = None,
              model_cfg: CNNConfig | None = None, log=print, train_parts=None, val_parts=None,
              init_checkpoint: str | Path | None = None, train_data=None) -> dict:
    """Train, select on val (MAE) or keep the last epoch, save to out_dir.

    By default the manifest's train split trains and its val split selects. `train_parts` /
    `val_parts` instead give lists of (manifest, rows[, label]) to mix, e.g. synthetic renders and real
    photos of every source but a held-out one; `train_data` = (uint8 N×H×W×3 tensor, μ, groups) gives
    images already loaded (at the model's size), so several runs on one set load it once.
    `init_checkpoint` starts from a trained model."""
    cfg, model_cfg = cfg or CNNTrainConfig(), model_cfg or CNNConfig()
    from tqdm import tqdm

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    gen = torch.Generator().manual_seed(cfg.seed)
    if train_parts is None and train_data is None:
        train_parts = [(manifest, manifest.subset("train").rows)]
        if not train_parts[0][1]:
            raise ValueError("manifest has no rows in split 'train'")
    if val_parts is None and manifest is not None:
        val_parts = [(manifest, manifest.subset("val").rows)]
    xtr, ytr, gtr = train_data if train_data is not None else _gather(train_parts, model_cfg.image_size, "train")
    has_val = bool(val_parts) and any(rows for _, rows in val_parts)
    if cfg.select == "val" and not has_val:
        raise ValueError("select='val' needs val rows (the manifest's val split, or val_parts)")
    xva, yva, _ = _gather(val_parts, model_cfg.image_size, "val") if has_val else (None, None, None)
    model = FrictionCNN(model_cfg)
    if init_checkpoint is not None:
        init_from(model, init_checkpoint)
    # Each (source, surface) group drawn equally often, so a big scraped class does not drown a small one.
    names, inverse = np.unique(np.asarray(gtr), return_inverse=True)
    counts = np.bincount(inverse)
    weights = torch.from_numpy(1.0 / counts[inverse]) if cfg.balance_groups else torch.ones(len(xtr))
    per_epoch = cfg.samples_per_epoch or len(xtr)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * ((per_epoch + cfg.batch_size - 1) // cfg.batch_size)
    best = {"val_mae": float("inf"), "epoch": -1}
    t0 = time.time()
    step = 0
    log(f"train {len(xtr)} images in {len(names)} (source, surface) groups; {per_epoch} drawn per epoch"
        + (f"; val {len(xva)}" if has_val else ""))

    def set_lr() -> None:
        # Warm-up then cosine decay over whichever runs out first, the steps or the time cap, so a
        # run cut short by a busy machine still ends at a low learning rate.
        progress = min(1.0, max(step / steps, (time.time() - t0) / cfg.time_cap_s))
        scale = progress / 0.05 if progress < 0.05 else 0.5 * (1 + np.cos(np.pi * (progress - 0.05) / 0.95))
        for g in opt.param_groups:
            g["lr"] = cfg.lr * max(scale, 0.01)

    for epoch in range(cfg.epochs):
        model.train()
        if cfg.balance_groups or per_epoch != len(xtr):
            perm = torch.multinomial(weights.double(), per_epoch, replacement=True, generator=gen)
        else:
            perm = torch.randperm(len(xtr), generator=gen)
        total = 0.0
        for i in tqdm(range(0, per_epoch, cfg.batch_size), desc=f"epoch {epoch}", leave=False):
            idx = perm[i:i + cfg.batch_size]
            set_lr()
            x = augment(to_tensor(xtr[idx].numpy(), model_cfg.image_size), cfg, gen)
            mu, b = model.forward_dist(x)
            loss = laplace_nll(mu, b, ytr[idx]) if b is not None else nn.functional.l1_loss(mu, ytr[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            total += nn.functional.l1_loss(mu.detach(), ytr[idx]).item() * len(idx)
        val_mae = float(np.abs(predict_tensor(model, xva) - yva.numpy()).mean()) if has_val else float("nan")
        elapsed = time.time() - t0
        if epoch % cfg.log_every == 0:
            log(f"epoch {epoch} train_l1 {total / per_epoch:.4f} val_mae {val_mae:.4f} t {elapsed:.0f}s")
        done = elapsed > cfg.time_cap_s or step >= steps or epoch == cfg.epochs - 1
        if (cfg.select == "val" and val_mae < best["val_mae"]) or (cfg.select == "last" and done):
            best = {"val_mae": val_mae, "epoch": epoch}
            save_checkpoint(model, out_dir, {**best, "train_config": asdict(cfg), "elapsed_s": elapsed,
                                             "train_images": len(xtr), "groups": names.tolist(),
                                             "init_checkpoint": str(init_checkpoint) if init_checkpoint else None})
        if elapsed > cfg.time_cap_s or step >= steps:
            log(f"time cap {cfg.time_cap_s}s reached after epoch {epoch}" if elapsed > cfg.time_cap_s
                else f"all {steps} steps done after epoch {epoch}")
            break
    log(f"kept epoch {best['epoch']} (val_mae {best['val_mae']:.4f})")
    return best


@torch.inference_mode()
def pooled_features(model: FrictionCNN, imgs: torch.Tensor, batch: int = 256) -> torch.Tensor:
    """The pooled feature vector per image (the head's input), N×C."""
    model.eval()
    out = []
    for i in range(0, len(imgs), batch):
        x = (to_tensor(imgs[i:i + batch].numpy(), model.cfg.image_size) - model.mean) / model.std
        out.append(model.features(x).mean(dim=(2, 3)))
    return torch.cat(out)


def calibrate_scale(model: FrictionCNN, imgs: torch.Tensor, mu_true: torch.Tensor, steps: int = 1500,
                    lr: float = 0.05) -> dict:
    """Refit only the scale output of the head (μ untouched) by Laplace likelihood on a calibration
    set: cheap (one forward pass per image), and it makes b follow where the errors are, e.g. small
    on renders the model fits, larger on photos it fits badly. Returns the NLL before and after."""
    if not model.cfg.uncertainty:
        raise ValueError("calibrate_scale needs a model with CNNConfig.uncertainty")
    feats = pooled_features(model, imgs).clone()  # out of inference mode, so autograd may use it
    lin = model.head[1]
    with torch.no_grad():
        mu = torch.sigmoid(feats @ lin.weight[0] + lin.bias[0])
    w = lin.weight[1].detach().clone().requires_grad_(True)
    b0 = lin.bias[1].detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([w, b0], lr=lr)

    def nll():
        return laplace_nll(mu, nn.functional.softplus(feats @ w + b0) + MIN_SCALE, mu_true)

    with torch.no_grad():
        before = float(nll())
    for _ in range(steps):
        opt.zero_grad()
        loss = nll()
        loss.backward()
        opt.step()
    with torch.no_grad():
        lin.weight[1] = w
        lin.bias[1] = b0
        after = float(nll())
    return {"nll_before": before, "nll_after": after, "n": len(imgs)}
