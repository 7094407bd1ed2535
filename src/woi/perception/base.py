"""The friction predictor interface and a registry of backends by name.

Every backend maps a batch of egocentric RGB images (uint8 N×H×W×3) to μ ∈ [0, 1] per image.
`predict_timed` wraps `predict` with wall-clock timings so the service and benchmarks report the
same numbers. `predict_dist` adds an uncertainty per image, the scale b of a Laplace distribution of
the error around μ (NaN for a backend that has none), and `conservative_mu` turns (μ, b) into a low
quantile: the μ to act on when the predictor is unsure. Backends register a factory under a name
(`cnn`, `backbone`, `qwen_lora`, `oracle`); the factories import their heavy dependencies lazily, so
`import woi.perception` stays cheap.
"""

from __future__ import annotations

import abc
import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from woi.data.images import ImageError, check_batch

__all__ = ["FrictionPredictor", "Prediction", "ImageError", "register", "make_predictor", "available",
           "conservative_mu"]


@dataclass
class Prediction:
    mu: np.ndarray  # (N,) float32 in [0, 1]
    seconds: float  # wall time of the whole batch
    per_image_s: float  # seconds / N


class FrictionPredictor(abc.ABC):
    """Batched μ regression from images."""

    name: str = "base"

    @abc.abstractmethod
    def _predict(self, images: np.ndarray) -> np.ndarray:
        """images: checked uint8 N×H×W×3 → (N,) μ."""

    def predict(self, images: np.ndarray) -> np.ndarray:
        """μ ∈ [0, 1] per image, float32 (N,). A single H×W×3 image counts as N=1; a wrong shape or
        dtype raises ImageError with the shape."""
        batch = check_batch(images)
        mu = np.asarray(self._predict(batch), dtype=np.float32).reshape(-1)
        if mu.shape[0] != batch.shape[0]:
            raise RuntimeError(f"{self.name}: returned {mu.shape[0]} values for {batch.shape[0]} images")
        return np.clip(mu, 0.0, 1.0)

    def _predict_dist(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """images: checked batch → (μ, Laplace scale b); backends without an uncertainty give NaN."""
        mu = np.asarray(self._predict(images), dtype=np.float32).reshape(-1)
        return mu, np.full(mu.shape, np.nan, np.float32)

    def predict_dist(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(μ ∈ [0, 1], uncertainty b ≥ 0 or NaN), float32 (N,) each."""
        batch = check_batch(images)
        mu, b = (np.asarray(v, dtype=np.float32).reshape(-1) for v in self._predict_dist(batch))
        if mu.shape[0] != batch.shape[0] or b.shape != mu.shape:
            raise RuntimeError(f"{self.name}: returned {mu.shape[0]} values for {batch.shape[0]} images")
        return np.clip(mu, 0.0, 1.0), b

    def predict_timed(self, images: np.ndarray) -> Prediction:
        t0 = time.perf_counter()
        mu = self.predict(images)
        dt = time.perf_counter() - t0
        return Prediction(mu, dt, dt / max(1, mu.shape[0]))


def conservative_mu(mu, scale, quantile: float = 0.1):
    """The `quantile` point of Laplace(μ, b): μ + b·ln(2·quantile) for quantile < 0.5, clipped to
    [0, 1]. A NaN scale (no uncertainty known) leaves μ as it is."""
    if not 0 < quantile < 0.5:
        raise ValueError(f"quantile={quantile} must be in (0, 0.5)")
    mu, scale = np.asarray(mu, dtype=np.float64), np.asarray(scale, dtype=np.float64)
    low = np.where(np.isfinite(scale), mu + scale * np.log(2 * quantile), mu)
    return np.clip(low, 0.0, 1.0)


# Backends that read a camera image: the CPU ones run in sim2sim and play, the VLM needs a GPU.
CPU_IMAGE_BACKENDS = ("cnn", "backbone")
IMAGE_BACKENDS = (*CPU_IMAGE_BACKENDS, "qwen_lora")

_REGISTRY: dict[str, Callable[..., FrictionPredictor]] = {}
# Backends that register themselves on import (each in its own module woi.perception.<name>); imported only when
# asked for by name.
_LAZY = {name: f"woi.perception.{name}" for name in (*IMAGE_BACKENDS, "oracle")}


def register(name: str) -> Callable:
    """Decorator: register a factory (class or function returning a FrictionPredictor) under name."""

    def deco(factory: Callable[..., FrictionPredictor]):
        _REGISTRY[name] = factory
        return factory

    return deco


def available() -> list[str]:
    return sorted(set(_REGISTRY) | set(_LAZY))


def make_predictor(name: str, **kwargs) -> FrictionPredictor:
    """Build a backend by name, e.g. make_predictor('cnn', checkpoint=...)."""
    if name not in _REGISTRY and name in _LAZY:
        importlib.import_module(_LAZY[name])
    if name not in _REGISTRY:
        raise KeyError(f"unknown predictor backend {name!r}; available: {', '.join(available())}")
    return _REGISTRY[name](**kwargs)
