"""Occupancy maps in the ROS ``map_server`` format and their world <-> pixel frames.

A map is a YAML file naming an image (PGM or PNG, grey or colour) plus
``resolution`` [m/px], ``origin`` [x m, y m, yaw rad] of the lower-left pixel's
corner, ``negate``, ``occupied_thresh`` and ``free_thresh``.  Pixels are classified
as map_server does in ``trinary`` mode:

    p = (255 - v) / 255          (p = v / 255 when negate is 1)
    occupied if p > occupied_thresh, free if p < free_thresh, unknown otherwise

Colour images are averaged over their colour channels (as map_server does); a
fully transparent pixel is unknown.  Unknown counts as not free, and everything
outside the image is blocked.

Pixel frame: ``(row, col)`` with row 0 at the top of the image, pixel centres at
``(row + 0.5, col + 0.5)`` in continuous pixel units.  World frame: the map frame of
map_server, where the lower-left corner of the image sits at ``origin`` and the
image is rotated by the origin yaw about that corner.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

FREE = 0
OCCUPIED = 100
UNKNOWN = -1
MAX_MAP_PIXELS = 25_000_000  # 5000 x 5000: a 250 m x 250 m floor at 5 cm
MAX_RESOLUTION_M = 1.0  # coarser pixels cannot show where a robot fits


class MapError(ValueError):
    """A map file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class OccupancyMap:
    """A classified occupancy grid.

    Attributes:
        classes: int8 array (H, W) of FREE, OCCUPIED or UNKNOWN; row 0 is the image top.
        resolution_m: edge length of one pixel [m].
        origin: (x [m], y [m], yaw [rad]) of the lower-left image corner in the map frame.
        source: the YAML file the map came from (or a name for generated maps).
    """

    classes: np.ndarray
    resolution_m: float
    origin: tuple[float, float, float]
    source: str = "<generated>"

    @property
    def shape(self) -> tuple[int, int]:
        return self.classes.shape  # type: ignore[return-value]

    @property
    def free(self) -> np.ndarray:
        """Boolean (H, W) mask of free pixels."""
        return self.classes == FREE

    def pixel_to_world(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous pixel coordinates (row, col) -> map-frame (x, y) [m].

        A pixel centre is at (row + 0.5, col + 0.5).
        """
        height = self.classes.shape[0]
        u = np.asarray(cols, dtype=float) * self.resolution_m
        v = (height - np.asarray(rows, dtype=float)) * self.resolution_m
        ox, oy, yaw = self.origin
        c, s = math.cos(yaw), math.sin(yaw)
        return ox + c * u - s * v, oy + s * u + c * v

    def world_to_pixel(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame (x, y) [m] -> continuous pixel coordinates (row, col)."""
        height = self.classes.shape[0]
        ox, oy, yaw = self.origin
        dx = np.asarray(x, dtype=float) - ox
        dy = np.asarray(y, dtype=float) - oy
        c, s = math.cos(yaw), math.sin(yaw)
        u = c * dx + s * dy
        v = -s * dx + c * dy
        return height - v / self.resolution_m, u / self.resolution_m


def classify_pixels(
    grey: np.ndarray,
    *,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
    opaque: np.ndarray | None = None,
) -> np.ndarray:
    """map_server trinary classification of 8-bit grey values -> FREE/OCCUPIED/UNKNOWN."""
    value = grey.astype(np.float64)
    p = value / 255.0 if negate else (255.0 - value) / 255.0
    classes = np.full(grey.shape, UNKNOWN, dtype=np.int8)
    classes[p > occupied_thresh] = OCCUPIED
    classes[p < free_thresh] = FREE
    if opaque is not None:
        classes[~opaque] = UNKNOWN
    return classes


def _grey_16(img: Image.Image, yaml_path: Path, image_path: Path) -> np.ndarray:
    """A 16-bit grey image as 8-bit values (v * 255 / 65535, rounded), the scale that
    map_server's thresholds expect."""
    arr = np.asarray(img).astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() > 65535):
        raise MapError(f"{yaml_path}: image {image_path} holds values outside 0..65535; "
                       "save the map as 8-bit or 16-bit grey")
    return np.rint(arr * (255.0 / 65535.0)).astype(np.uint8)


def _read_grey(image_path: Path, yaml_path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        with warnings.catch_warnings():  # our own, lower limit follows
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            img = Image.open(image_path)
        with img:
            width, height = img.size
            if width * height > MAX_MAP_PIXELS:
                raise MapError(f"{yaml_path}: image {image_path} is {width} x {height} pixels, "
                               f"more pixels than the {MAX_MAP_PIXELS:,} this program takes; "
                               "crop it or use a coarser resolution")
            img.load()
            mode = img.mode
            if mode in ("I", "I;16", "I;16B", "I;16L", "I;16N"):
                return _grey_16(img, yaml_path, image_path), None
            if mode == "F":
                raise MapError(f"{yaml_path}: image {image_path} is a floating-point image; "
                               "save the map as 8-bit or 16-bit grey")
            if mode in ("1", "L", "P"):
                if mode == "P":
                    img = img.convert("RGBA")
                    mode = "RGBA"
                else:
                    arr = np.asarray(img.convert("L") if mode != "L" else img)
                    return arr.astype(np.uint8), None
            arr = np.asarray(img.convert("RGBA" if "A" in mode else "RGB"))
    except FileNotFoundError:
        raise MapError(f"{yaml_path}: image file {image_path} does not exist") from None
    except Image.DecompressionBombError:
        raise MapError(f"{yaml_path}: image {image_path} has more pixels than the "
                       f"{MAX_MAP_PIXELS:,} this program takes; crop it or use a coarser "
                       "resolution") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        if isinstance(exc, MapError):
            raise
        raise MapError(f"{yaml_path}: image {image_path} cannot be read "
                       f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                       ) from None
    colour = arr[..., :3].astype(np.float64).mean(axis=2)
    opaque = arr[..., 3] > 0 if arr.shape[-1] == 4 else None
    return np.rint(colour).astype(np.uint8), opaque


def _as_number(value: object) -> object:
    """YAML 1.1 reads ``1e-9`` (no dot) as a string: take such strings as numbers."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _number(meta: dict, key: str, yaml_path: Path) -> float:
    if key not in meta:
        raise MapError(f"{yaml_path}: missing key '{key}'")
    value = _as_number(meta[key])
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapError(f"{yaml_path}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def load_map(yaml_path: str | Path) -> OccupancyMap:
    """Load a ROS map_server YAML map; raise MapError with a one-line reason on bad input."""
    yaml_path = Path(yaml_path)
    try:
        text = yaml_path.read_text()
    except FileNotFoundError:
        raise MapError(f"{yaml_path}: map file does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{yaml_path}: map file cannot be read ({exc})") from None
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise MapError(f"{yaml_path}: not valid YAML ({first})") from None
    if not isinstance(meta, dict):
        raise MapError(f"{yaml_path}: expected a YAML mapping with image, resolution, origin, ...")

    if "image" not in meta:
        raise MapError(f"{yaml_path}: missing key 'image'")
    if not isinstance(meta["image"], str) or not meta["image"]:
        raise MapError(f"{yaml_path}: 'image' must be a file name, got {meta['image']!r}")
    resolution = _number(meta, "resolution", yaml_path)
    if not 0 < resolution <= MAX_RESOLUTION_M:
        raise MapError(f"{yaml_path}: 'resolution' must be in (0, {MAX_RESOLUTION_M:g}] m/px "
                       f"(the edge of one pixel), got {resolution}")
    if "origin" not in meta:
        raise MapError(f"{yaml_path}: missing key 'origin'")
    origin = meta["origin"]
    if isinstance(origin, list | tuple):
        origin = [_as_number(v) for v in origin]
    if (
        not isinstance(origin, list | tuple)
        or len(origin) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)
        or not all(math.isfinite(v) for v in origin)
    ):
        raise MapError(f"{yaml_path}: 'origin' must be [x, y, yaw] numbers, got {origin!r}")
    occupied_thresh = _number(meta, "occupied_thresh", yaml_path)
    free_thresh = _number(meta, "free_thresh", yaml_path)
    if not 0.0 <= free_thresh <= 1.0 or not 0.0 <= occupied_thresh <= 1.0:
        raise MapError(
            f"{yaml_path}: thresholds must lie in [0, 1], got free_thresh {free_thresh}, "
            f"occupied_thresh {occupied_thresh}"
        )
    if free_thresh > occupied_thresh:
        raise MapError(
            f"{yaml_path}: free_thresh {free_thresh} exceeds occupied_thresh {occupied_thresh}"
        )
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapError(f"{yaml_path}: 'negate' must be 0 or 1, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        raise MapError(f"{yaml_path}: map mode {mode!r} is not supported (use trinary or scale)")

    image_path = Path(meta["image"])
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    grey, opaque = _read_grey(image_path, yaml_path)
    if grey.ndim != 2 or grey.size == 0:
        raise MapError(f"{yaml_path}: image {image_path} is empty")
    classes = classify_pixels(
        grey,
        negate=bool(negate),
        occupied_thresh=occupied_thresh,
        free_thresh=free_thresh,
        opaque=opaque,
    )
    if not (classes == FREE).any():
        raise MapError(f"{yaml_path}: the map has no free space (check thresholds and negate)")
    return OccupancyMap(
        classes=classes,
        resolution_m=resolution,
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        source=str(yaml_path),
    )
