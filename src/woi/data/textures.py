"""Procedural textures (numpy) for the 10 surface types, varied per seed.

Each generator draws its colours, feature scale and noise amplitude from the seed, so two seeds of
one surface look like two different places of the same kind (two asphalt roads, two wooden
floors). `material_for` gives the matching look parameters for MuJoCo (specular, shininess,
reflectance): wet and icy surfaces are shiny and mirror the sky a little, dry ones are matte.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from woi.data.surfaces import SURFACE_NAMES, canonical_name


@dataclass(frozen=True)
class TextureConfig:
    size: int = 256  # texture side in pixels (square)
    hue_jitter: float = 0.08  # ± fraction of each base colour channel varied per seed
    scale_range: tuple[float, float] = (0.7, 1.4)  # multiplier on each surface's feature size


@dataclass(frozen=True)
class MaterialLook:
    specular: float
    shininess: float
    reflectance: float


def _noise(rng: np.random.Generator, size: int, cells: float, octaves: int = 4) -> np.ndarray:
    """Fractal value noise in [0, 1]: bilinear upsampled random grids, halving amplitude per octave."""
    from PIL import Image

    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        n = max(2, int(round(cells * 2**o)))
        grid = rng.random((n, n), dtype=np.float32)
        up = np.asarray(Image.fromarray(grid, mode="F").resize((size, size), Image.BICUBIC))
        out += amp * up
        total += amp
        amp *= 0.5
    out /= total
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-6)


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a * (1 - t[..., None]) + b * t[..., None]


def _col(rng: np.random.Generator, rgb: tuple[float, float, float], jitter: float) -> np.ndarray:
    c = np.asarray(rgb, np.float32) * (1 + rng.uniform(-jitter, jitter, 3))
    return np.clip(c * rng.uniform(0.85, 1.15), 0, 1)


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    return x, y


def _dry_street(rng, s, cfg, k):
    base = _col(rng, (0.36, 0.36, 0.38), cfg.hue_jitter)
    grain = rng.random((s, s), dtype=np.float32)
    n = _noise(rng, s, 6 * k)
    img = base * (0.75 + 0.35 * n[..., None]) * (0.8 + 0.4 * grain[..., None])
    pebbles = rng.random((s, s)) > 0.985  # light aggregate stones
    img[pebbles] = np.clip(img[pebbles] * 1.8, 0, 1)
    return img


def _rainy_street(rng, s, cfg, k):
    img = _dry_street(rng, s, cfg, k) * 0.55  # wet asphalt is darker
    puddle = _noise(rng, s, 3 * k) > rng.uniform(0.5, 0.65)
    sky = _col(rng, (0.45, 0.5, 0.58), cfg.hue_jitter)
    img[puddle] = 0.5 * img[puddle] + 0.5 * sky  # puddles mirror an overcast sky
    return img


def _wooden_floor(rng, s, cfg, k):
    x, y = _grid(s)
    planks = int(rng.integers(4, 8) * k)
    light = _col(rng, (0.72, 0.5, 0.3), cfg.hue_jitter)
    dark = light * rng.uniform(0.55, 0.75)
    idx = np.floor(y * planks).astype(int)
    tone = rng.uniform(0.8, 1.15, planks + 1)[idx]
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (x * rng.uniform(2, 5) + 8 * _noise(rng, s, 4)) * 3)
    img = _mix(dark, light, grain) * tone[..., None]
    seam = (y * planks) % 1.0 < 0.04
    img[seam] *= 0.35
    return img


def _ceramic_floor(rng, s, cfg, k):
    x, y = _grid(s)
    n_tiles = max(2, int(rng.integers(3, 6) * k))
    base = _col(rng, (0.86, 0.84, 0.8), cfg.hue_jitter)
    ix, iy = np.floor(x * n_tiles).astype(int), np.floor(y * n_tiles).astype(int)
    tint = rng.uniform(0.92, 1.05, (n_tiles + 1, n_tiles + 1))[iy, ix]
    img = base * tint[..., None] * (0.95 + 0.05 * _noise(rng, s, 8)[..., None])
    grout = ((x * n_tiles) % 1 < 0.03) | ((y * n_tiles) % 1 < 0.03)
    img[grout] = _col(rng, (0.45, 0.43, 0.4), cfg.hue_jitter)
    return img


def _icy(rng, s, cfg, k):
    base = _col(rng, (0.75, 0.85, 0.93), cfg.hue_jitter)
    n = _noise(rng, s, 3 * k)
    img = base * (0.8 + 0.25 * n[..., None])
    ridge = np.abs(_noise(rng, s, 5 * k, octaves=3) - 0.5) < 0.012  # thin cracks
    img[ridge] = img[ridge] * 1.15 + 0.1
    dark = _noise(rng, s, 2) > 0.7  # clear patches showing dark ground
    img[dark] *= 0.7
    return img


def _grassy(rng, s, cfg, k):
    a = _col(rng, (0.22, 0.45, 0.15), cfg.hue_jitter)
    b = _col(rng, (0.45, 0.6, 0.2), cfg.hue_jitter)
    n = _noise(rng, s, 5 * k)
    blades = rng.random((s, s), dtype=np.float32)
    img = _mix(a, b, n) * (0.6 + 0.6 * blades[..., None])
    return img


def _sandy(rng, s, cfg, k):
    x, y = _grid(s)
    base = _col(rng, (0.85, 0.74, 0.52), cfg.hue_jitter)
    ang = rng.uniform(0, np.pi)
    ripples = 0.5 + 0.5 * np.sin(
        2 * np.pi * ((x * np.cos(ang) + y * np.sin(ang)) * rng.uniform(6, 12) * k + 2 * _noise(rng, s, 3))
    )
    grain = rng.random((s, s), dtype=np.float32)
    return base * (0.8 + 0.15 * ripples[..., None]) * (0.9 + 0.2 * grain[..., None])


def _snowy(rng, s, cfg, k):
    base = _col(rng, (0.93, 0.95, 0.98), 0.03)
    shade = _col(rng, (0.7, 0.77, 0.9), cfg.hue_jitter)
    n = _noise(rng, s, 2.5 * k)
    img = _mix(shade, base, np.clip(n * 1.4, 0, 1))
    sparkle = rng.random((s, s)) > 0.995
    img[sparkle] = 1.0
    return img


def _unpaved(rng, s, cfg, k):
    base = _col(rng, (0.5, 0.4, 0.3), cfg.hue_jitter)
    n = _noise(rng, s, 6 * k)
    img = base * (0.7 + 0.5 * n[..., None])
    # pebbles: discs of random grey-brown
    yy, xx = np.mgrid[0:s, 0:s]
    for _ in range(int(rng.integers(40, 90) / max(k, 0.5))):
        cx, cy, r = rng.integers(0, s), rng.integers(0, s), rng.uniform(2, 7) * k
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        img[disc] = _col(rng, (0.55, 0.52, 0.48), 0.2)
    return img


def _marshy(rng, s, cfg, k):
    mud = _col(rng, (0.28, 0.24, 0.15), cfg.hue_jitter)
    moss = _col(rng, (0.3, 0.38, 0.15), cfg.hue_jitter)
    n = _noise(rng, s, 4 * k)
    img = _mix(mud, moss, n) * (0.8 + 0.3 * rng.random((s, s), dtype=np.float32)[..., None])
    water = _noise(rng, s, 2.5 * k) > rng.uniform(0.55, 0.7)
    img[water] = 0.4 * img[water] + 0.6 * _col(rng, (0.2, 0.24, 0.22), 0.1)  # dark standing water
    return img


_GENERATORS = {
    "dry_street": _dry_street,
    "rainy_street": _rainy_street,
    "wooden_floor": _wooden_floor,
    "ceramic_floor": _ceramic_floor,
    "icy": _icy,
    "grassy": _grassy,
    "sandy": _sandy,
    "snowy": _snowy,
    "unpaved": _unpaved,
    "marshy": _marshy,
}
assert set(_GENERATORS) == set(SURFACE_NAMES)

# Base look per surface; per-seed jitter is applied in `material_for`.
_LOOKS = {
    "dry_street": MaterialLook(0.1, 0.1, 0.0),
    "rainy_street": MaterialLook(0.8, 0.8, 0.25),
    "wooden_floor": MaterialLook(0.35, 0.4, 0.05),
    "ceramic_floor": MaterialLook(0.6, 0.7, 0.1),
    "icy": MaterialLook(0.9, 0.9, 0.3),
    "grassy": MaterialLook(0.05, 0.1, 0.0),
    "sandy": MaterialLook(0.05, 0.1, 0.0),
    "snowy": MaterialLook(0.2, 0.2, 0.0),
    "unpaved": MaterialLook(0.05, 0.1, 0.0),
    "marshy": MaterialLook(0.6, 0.6, 0.15),
}


def make_texture(surface: str, seed: int, cfg: TextureConfig = TextureConfig()) -> np.ndarray:
    """A uint8 size×size×3 texture of `surface`; the same (surface, seed) always gives the same image."""
    name = canonical_name(surface)
    rng = np.random.default_rng([seed, SURFACE_NAMES.index(name)])
    k = float(rng.uniform(*cfg.scale_range))
    img = _GENERATORS[name](rng, cfg.size, cfg, k)
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def material_for(surface: str, seed: int) -> MaterialLook:
    """The MuJoCo material look of `surface` with a little per-seed variation."""
    name = canonical_name(surface)
    rng = np.random.default_rng([seed, SURFACE_NAMES.index(name), 7])
    base = _LOOKS[name]
    j = rng.uniform(0.8, 1.2, 3)
    return MaterialLook(
        float(np.clip(base.specular * j[0], 0, 1)),
        float(np.clip(base.shininess * j[1], 0, 1)),
        float(np.clip(base.reflectance * j[2], 0, 1)),
    )
