"""Reading and writing the PNG images of a scene, checked against the camera."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from .atomic import write_bytes_atomic
from .errors import FormatError
from .scene import Camera


def _open(path: Path) -> Image.Image:
    try:
        img = Image.open(path)
        img.load()
    except FileNotFoundError:
        raise FormatError(path, "file", "an existing image file (it is missing)") from None
    except Exception as exc:  # PIL raises many types for corrupt files
        raise FormatError(path, "file", f"a readable PNG image ({exc})") from None
    return img


def _check_size(path: Path, arr: np.ndarray, camera: Camera) -> None:
    h, w = arr.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise FormatError(path, "size", f"{camera.width}×{camera.height} pixels as in scene.json "
                                        f"camera, got {w}×{h}")


def read_rgb(path: Path, camera: Camera) -> np.ndarray:
    img = _open(path)
    arr = np.asarray(img.convert("RGB"), dtype=np.uint8)
    _check_size(path, arr, camera)
    return arr


def _read_u16(path: Path, camera: Camera, what: str) -> np.ndarray:
    img = _open(path)
    if img.mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
        raise FormatError(path, "mode", f"a 16-bit single-channel PNG ({what}), got mode {img.mode}")
    arr = np.asarray(img)
    if arr.ndim != 2:
        raise FormatError(path, "mode", f"a single-channel image ({what})")
    _check_size(path, arr, camera)
    return arr.astype(np.uint16)


def read_depth(path: Path, camera: Camera) -> np.ndarray:
    return _read_u16(path, camera, "depth in millimetres")


def read_instances(path: Path, camera: Camera) -> np.ndarray:
    return _read_u16(path, camera, "instance ids")


def png_bytes(arr: np.ndarray) -> bytes:
    """Encode uint8 RGB or uint16 single-channel arrays losslessly as PNG."""
    if arr.dtype == np.uint16:
        img = Image.fromarray(np.ascontiguousarray(arr, dtype=np.uint16))  # mode I;16
    else:
        img = Image.fromarray(np.ascontiguousarray(arr, dtype=np.uint8))
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False, compress_level=6)
    return buf.getvalue()


def write_png_atomic(path: Path, arr: np.ndarray) -> None:
    write_bytes_atomic(path, png_bytes(arr))
