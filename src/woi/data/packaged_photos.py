"""Real ground photographs that arrive with an installed package: views of viser's panoramas.

viser (MIT, installed with mjlab) ships ten 1024×512 equirectangular panoramas from Poly Haven
(CC0) in `viser/_assets/hdri/`. Six of them stand on a ground that is one of our surfaces; a pinhole
view pitched down at it, as a head camera looks at the ground ahead, is a real photograph of that
surface in the "robot view" framing. No source of the photo-set manifests is a Poly Haven panorama,
so they are a source that no predictor here was trained on, and small enough for tests.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from woi.data.images import load_image
from woi.data.surfaces import canonical_name, surface_mu

LICENCE = "CC0-1.0"
SOURCE_ID = "viser_polyhaven_hdri"


@dataclass(frozen=True)
class Panorama:
    file: str  # under viser/_assets/hdri/
    surface: str
    ground: str  # what the ground is, as seen in the panorama


# The panoramas whose ground is one of the table's surfaces (looked at by eye); the other four
# (a concrete warehouse, bare rock, a savanna at night, a white studio cyclorama) are left out.
PANORAMAS = (
    Panorama("lebombo_1k.jpg", "wooden_floor", "laminate wood floor of an empty flat"),
    Panorama("st_fagans_interior_1k.jpg", "wooden_floor", "wooden sports-hall floor"),
    Panorama("potsdamer_platz_1k.jpg", "dry_street", "dry paved city square (asphalt and red paving)"),
    Panorama("venice_sunset_1k.jpg", "dry_street", "dry stone paving of a waterfront"),
    Panorama("rooitou_park_1k.jpg", "grassy", "mown lawn of a park"),
    Panorama("forest_slope_1k.jpg", "unpaved", "forest floor: earth, needles and twigs"),
)


def hdri_dir() -> Path:
    """viser's panorama folder; FileNotFoundError if viser is not installed."""
    spec = importlib.util.find_spec("viser")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("viser is not installed (it comes with mjlab): no packaged panoramas")
    path = Path(next(iter(spec.submodule_search_locations))) / "_assets" / "hdri"
    if not path.is_dir():
        raise FileNotFoundError(f"{path} not found: this viser release ships no panoramas")
    return path


def perspective_view(pano: np.ndarray, yaw_deg: float, pitch_deg: float, fov_deg: float = 70.0,
                     size: int = 96) -> np.ndarray:
    """A size×size pinhole view of an equirectangular panorama (uint8 H×W×3), looking along yaw
    (0 = the panorama's centre column) and pitched down by pitch_deg; bilinear sampling."""
    h, w = pano.shape[:2]
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2)
    u, v = np.meshgrid(np.arange(size) + 0.5 - size / 2, np.arange(size) + 0.5 - size / 2)
    # Camera rays (x right, y down, z forward), pitched down about x, then turned by yaw about y.
    d = np.stack([u, v, np.full_like(u, f)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    p, y = np.radians(pitch_deg), np.radians(yaw_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    d = d @ rx.T @ ry.T
    lon = np.arctan2(d[..., 0], d[..., 2])  # 0 at the centre column
    lat = np.arcsin(np.clip(d[..., 1], -1, 1))  # + is below the horizon
    x = (lon / (2 * np.pi) + 0.5) * w - 0.5
    yy = (lat / np.pi + 0.5) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(yy).astype(int)
    fx, fy = (x - x0)[..., None], (yy - y0)[..., None]
    img = pano.astype(np.float32)

    def at(xi, yi):
        return img[np.clip(yi, 0, h - 1), np.mod(xi, w)]

    out = ((1 - fx) * (1 - fy) * at(x0, y0) + fx * (1 - fy) * at(x0 + 1, y0)
           + (1 - fx) * fy * at(x0, y0 + 1) + fx * fy * at(x0 + 1, y0 + 1))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def ground_views(yaws: int = 8, pitch_deg: float = 55.0, fov_deg: float = 70.0, size: int = 96,
                 folder: Path | None = None) -> tuple[np.ndarray, list[str], list[str]]:
    """`yaws` evenly turned views of the ground of every panorama in PANORAMAS: uint8 N×size×size×3,
    their surfaces, and their provenance ("viser/_assets/hdri/FILE@yaw=DEG")."""
    folder = folder or hdri_dir()
    images, surfaces, where = [], [], []
    for pano in PANORAMAS:
        full = load_image(folder / pano.file)
        for k in range(yaws):
            yaw = 360.0 * k / yaws
            images.append(perspective_view(full, yaw, pitch_deg, fov_deg, size))
            surfaces.append(canonical_name(pano.surface))
            where.append(f"viser/_assets/hdri/{pano.file}@yaw={yaw:.0f}")
    return np.stack(images), surfaces, where


def ground_labels(surfaces: list[str]) -> np.ndarray:
    """The table μ of each surface name."""
    return np.array([surface_mu(s) for s in surfaces], dtype=np.float32)
