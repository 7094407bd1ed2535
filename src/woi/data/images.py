"""Reading and checking RGB images, with errors that name the offending file or array."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class ImageError(ValueError):
    """An image that cannot be used: unreadable file or wrong array shape / dtype."""


def load_image(path: str | Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Load an image file as uint8 H×W×3 RGB, optionally resized to size=(H, W).

    A missing, truncated or non-image file raises ImageError naming the file.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"image file not found: {path}")
    try:
        with Image.open(path) as im:
            im.load()  # force a full decode so truncated files fail here, not later
            im = im.convert("RGB")
            if size is not None:
                im = im.resize((size[1], size[0]), Image.BILINEAR)
            arr = np.asarray(im, dtype=np.uint8)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as err:
        raise ImageError(f"corrupt or unreadable image {path}: {err}") from err
    return arr


def save_image(path: str | Path, image: np.ndarray) -> None:
    """Write a uint8 H×W×3 array as PNG/JPEG (by suffix)."""
    from PIL import Image

    check_image(image, name=str(path))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Check one uint8 H×W×3 array; raise ImageError naming `name` and the shape otherwise."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageError(f"{name}: expected shape H×W×3, got {image.shape}")
    if image.dtype != np.uint8:
        raise ImageError(f"{name}: expected dtype uint8, got {image.dtype}")
    return image


def check_batch(images: np.ndarray, name: str = "images") -> np.ndarray:
    """Check a batch uint8 N×H×W×3 (a single H×W×3 image is promoted to N=1)."""
    if isinstance(images, (list, tuple)):
        shapes = {getattr(im, "shape", None) for im in images}
        if len(shapes) != 1:
            raise ImageError(f"{name}: images of different shapes {sorted(map(str, shapes))}")
        images = np.stack(images)
    if not isinstance(images, np.ndarray):
        raise ImageError(f"{name}: expected a numpy array, got {type(images).__name__}")
    if images.ndim == 3:
        images = images[None]
    if images.ndim != 4 or images.shape[3] != 3:
        raise ImageError(f"{name}: expected shape N×H×W×3 uint8, got {images.shape}")
    if images.dtype != np.uint8:
        raise ImageError(f"{name}: expected dtype uint8, got {images.dtype}")
    if images.shape[0] == 0 or images.shape[1] == 0 or images.shape[2] == 0:
        raise ImageError(f"{name}: empty batch {images.shape}")
    return images
