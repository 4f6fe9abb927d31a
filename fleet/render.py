"""Pictures of plans: the map, the swept floor, the missed floor and the paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from fleet.maps import FREE, OCCUPIED, OccupancyMap

ROBOT_COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189),
                 (255, 127, 14), (23, 190, 207), (227, 119, 194), (140, 86, 75)]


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
    h, w = occ.shape
    if scale is None:
        scale = max(1, min(4, 1600 // max(h, w)))
    rgb = np.full((h, w, 3), 170, dtype=np.uint8)
    rgb[occ.classes == FREE] = (235, 235, 235)
    rgb[occ.classes == OCCUPIED] = (20, 20, 20)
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
