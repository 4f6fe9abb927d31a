"""Pictures of plans: the map, the swept floor, the missed floor and the paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from fleet.core.maps import FREE, OCCUPIED, OccupancyMap

ROBOT_COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189),
                 (255, 127, 14), (23, 190, 207), (227, 119, 194), (140, 86, 75)]


def _map_background(occ: OccupancyMap, scale: int | None) -> tuple[np.ndarray, int]:
    """Map pixels as RGB (free light, occupied black, unknown grey) and the drawing scale."""
    h, w = occ.shape
    if scale is None:
        scale = max(1, min(4, 1600 // max(h, w)))
    rgb = np.full((h, w, 3), 170, dtype=np.uint8)
    rgb[occ.classes == FREE] = (235, 235, 235)
    rgb[occ.classes == OCCUPIED] = (20, 20, 20)
    return rgb, scale


def coverage_picture(
    occ: OccupancyMap,
    floor: np.ndarray,
    swept: np.ndarray,
    paths_px: list[np.ndarray],
    scale: int | None = None,
) -> Image.Image:
    """RGB picture: walls black, unknown grey, swept floor green, missed floor red, paths.

    ``paths_px`` are polylines in pixel units (row, col), one per robot.
    """
    rgb, scale = _map_background(occ, scale)
    h, w = occ.shape
    rgb[floor & swept] = (170, 225, 170)
    rgb[floor & ~swept] = (240, 60, 60)
    img = Image.fromarray(rgb).resize((w * scale, h * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    for k, path in enumerate(paths_px):
        if len(path) < 2:
            continue
        pts = [(float(c) * scale, float(r) * scale) for r, c in path]
        draw.line(pts, fill=ROBOT_COLOURS[k % len(ROBOT_COLOURS)], width=max(1, scale // 2))
        r, c = path[0]
        draw.ellipse([c * scale - 3 * scale, r * scale - 3 * scale,
                      c * scale + 3 * scale, r * scale + 3 * scale], outline=(0, 0, 0),
                     width=2)
    return img


def save_picture(img: Image.Image, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)


def regions_picture(occ: OccupancyMap, floor: np.ndarray, block_of_pixel: np.ndarray,
                    lattice_labels: np.ndarray, starts_px: np.ndarray,
                    scale: int | None = None) -> Image.Image:
    """RGB picture of regions: each robot's floor in its colour, starts as rings.

    ``block_of_pixel`` (H, W, 2) holds the coverage-lattice (row, col) of each map pixel;
    ``starts_px`` the robots' starts in map pixels (row, col).
    """
    rgb, scale = _map_background(occ, scale)
    h, w = occ.shape
    br, bc = block_of_pixel[..., 0], block_of_pixel[..., 1]
    rows, cols = lattice_labels.shape
    inside = (br >= 0) & (br < rows) & (bc >= 0) & (bc < cols)
    label = np.full((h, w), -1)
    label[inside] = lattice_labels[br[inside], bc[inside]]
    palette = np.array([tuple(int(v * 0.6 + 255 * 0.4) for v in c) for c in ROBOT_COLOURS])
    show = floor & (label >= 0)
    rgb[show] = palette[label[show] % len(palette)]
    img = Image.fromarray(rgb).resize((w * scale, h * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    for k, (r, c) in enumerate(starts_px):
        x, y, rad = c * scale, r * scale, 4 * scale
        draw.ellipse([x - rad, y - rad, x + rad, y + rad],
                     outline=ROBOT_COLOURS[k % len(ROBOT_COLOURS)], width=max(2, scale))
    return img
