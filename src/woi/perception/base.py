"""The friction predictor interface and a registry of backends by name.

Every backend maps a batch of egocentric RGB images (uint8 N×H×W×3) to μ ∈ [0, 1] per image.
`predict_timed` wraps `predict` with wall-clock timings so the service and benchmarks report the
same numbers. Backends register a factory under a name (`cnn`, `qwen_lora`, `oracle`); the
factories import their heavy dependencies lazily, so `import woi.perception` stays cheap.
"""

from __future__ import annotations

import abc
import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from woi.data.images import ImageError, check_batch

__all__ = ["FrictionPredictor", "Prediction", "ImageError", "register", "make_predictor", "available"]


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

    def predict_timed(self, images: np.ndarray) -> Prediction:
        t0 = time.perf_counter()
        mu = self.predict(images)
        dt = time.perf_counter() - t0
        return Prediction(mu, dt, dt / max(1, mu.shape[0]))


_REGISTRY: dict[str, Callable[..., FrictionPredictor]] = {}
# Backends that register themselves on import; imported only when asked for by name.
_LAZY = {
    "cnn": "woi.perception.cnn",
    "qwen_lora": "woi.perception.qwen_lora",
    "oracle": "woi.perception.oracle",
}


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
