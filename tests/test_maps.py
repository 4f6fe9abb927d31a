"""Map loading: map_server semantics, frames and every bad-input case."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import BUNDLED_MAP, room, shared_map, write_map
from PIL import Image

from fleet.core.maps import FREE, OCCUPIED, UNKNOWN, MapError, classify_pixels, load_map


def test_trinary_thresholds_follow_map_server():
    grey = np.array([[0, 100, 205, 254, 255]], dtype=np.uint8)
    classes = classify_pixels(grey, negate=False, occupied_thresh=0.65, free_thresh=0.196)
    # p = (255 - v) / 255: 1.0, 0.61, 0.196, 0.004, 0.0
    assert classes.tolist() == [[OCCUPIED, UNKNOWN, UNKNOWN, FREE, FREE]]


def test_negate_inverts_values():
    grey = np.array([[0, 255]], dtype=np.uint8)
    classes = classify_pixels(grey, negate=True, occupied_thresh=0.65, free_thresh=0.196)
    assert classes.tolist() == [[FREE, OCCUPIED]]


def test_depot_free_thresh_reads_unknown_grey_as_free():
    occ = load_map(shared_map("nav2_depot"))
    grey = np.asarray(Image.open(shared_map("nav2_depot").with_suffix(".pgm")))
    assert (occ.classes[grey == 205] == FREE).all()


def test_colour_png_is_averaged_and_transparent_is_unknown(tmp_path):
    rgba = np.zeros((4, 4, 4), dtype=np.uint8)
    rgba[..., :3] = 254
    rgba[..., 3] = 255
    rgba[0, 0] = (0, 0, 0, 255)
    rgba[1, 1] = (254, 254, 254, 0)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "c.png")
    (tmp_path / "c.yaml").write_text(
        "image: c.png\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    occ = load_map(tmp_path / "c.yaml")
    assert occ.classes[0, 0] == OCCUPIED
    assert occ.classes[1, 1] == UNKNOWN
    assert occ.classes[2, 2] == FREE


def test_bundled_map_loads_with_expected_size_and_origin():
    occ = load_map(BUNDLED_MAP)
    assert occ.shape == (500, 500)
    assert occ.resolution_m == pytest.approx(0.05)
    assert occ.origin == (-12.5, -12.5, 0.0)
    assert 0.2 < occ.free.mean() < 0.3


def test_world_pixel_round_trip_and_origin_convention():
    occ = load_map(BUNDLED_MAP)
    # The lower-left corner of the image is the origin.
    x, y = occ.pixel_to_world(np.array(500.0), np.array(0.0))
    assert (float(x), float(y)) == pytest.approx((-12.5, -12.5))
    # Pixel (row 0, col 0) centre is near the top-left corner.
    x, y = occ.pixel_to_world(np.array(0.5), np.array(0.5))
    assert (float(x), float(y)) == pytest.approx((-12.475, 12.475))
    rng = np.random.default_rng(3)
    r, c = rng.uniform(0, 500, 50), rng.uniform(0, 500, 50)
    rr, cc = occ.world_to_pixel(*occ.pixel_to_world(r, c))
    assert np.allclose(rr, r) and np.allclose(cc, c)


def test_origin_yaw_rotates_about_the_corner():
    occ = load_map(shared_map("mit_stata_basement"))
    rng = np.random.default_rng(4)
    r, c = rng.uniform(0, 1300, 20), rng.uniform(0, 1730, 20)
    rr, cc = occ.world_to_pixel(*occ.pixel_to_world(r, c))
    assert np.allclose(rr, r) and np.allclose(cc, c)
    x, y = occ.pixel_to_world(np.array(1300.0), np.array(10.0))  # 10 px along the bottom edge
    assert float(x) == pytest.approx(25.9 + np.cos(3.14) * 10 * 0.0504)
    assert float(y) == pytest.approx(48.5 + np.sin(3.14) * 10 * 0.0504)


GOOD = {"image": "m.pgm", "resolution": 0.05, "origin": "[0, 0, 0]", "negate": 0,
        "occupied_thresh": 0.65, "free_thresh": 0.196}


def yaml_text(**changes) -> str:
    values = {**GOOD, **changes}
    return "".join(f"{k}: {v}\n" for k, v in values.items() if v is not None)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"image": None}, "missing key 'image'"),
        ({"resolution": None}, "missing key 'resolution'"),
        ({"origin": None}, "missing key 'origin'"),
        ({"occupied_thresh": None}, "missing key 'occupied_thresh'"),
        ({"free_thresh": None}, "missing key 'free_thresh'"),
        ({"resolution": -1}, "'resolution' must be in (0, 1] m/px"),
        ({"resolution": "abc"}, "'resolution' must be a finite number"),
        ({"origin": "[0, 0]"}, "'origin' must be [x, y, yaw]"),
        ({"free_thresh": 1.5}, "thresholds must lie in [0, 1]"),
        ({"occupied_thresh": -0.1}, "thresholds must lie in [0, 1]"),
        ({"free_thresh": 0.8}, "exceeds occupied_thresh"),
        ({"negate": 2}, "'negate' must be 0 or 1"),
        ({"image": "nothere.pgm"}, "does not exist"),
        ({"mode": "raw"}, "not supported"),
    ],
)
def test_bad_yaml_values_are_one_line_errors(tmp_path, changes, message):
    Image.fromarray(room(20, 20)).save(tmp_path / "m.pgm")
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text(**changes))
    with pytest.raises(MapError) as info:
        load_map(path)
    text = str(info.value)
    assert message in text and str(path) in text and "\n" not in text


def test_missing_file_unreadable_yaml_and_image(tmp_path):
    with pytest.raises(MapError, match="does not exist"):
        load_map(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: [unclosed\n")
    with pytest.raises(MapError, match="not valid YAML"):
        load_map(bad)
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(MapError, match="expected a YAML mapping"):
        load_map(tmp_path / "list.yaml")
    (tmp_path / "m.pgm").write_bytes(b"not an image at all")
    (tmp_path / "m.yaml").write_text(yaml_text())
    with pytest.raises(MapError, match="cannot be read"):
        load_map(tmp_path / "m.yaml")


def test_map_without_free_space_is_rejected(tmp_path):
    path = write_map(tmp_path, np.zeros((10, 10), dtype=np.uint8))
    with pytest.raises(MapError, match="no free space"):
        load_map(path)


@pytest.mark.parametrize(
    ("start", "message"),
    [("100,100", "outside the map"), ("-12.45,-12.45", "inside an obstacle"),
     ("sideways", "start must be")],
)
def test_cli_rejects_bad_start_without_traceback(tmp_path, start, message):
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "plan", "--map", str(BUNDLED_MAP), "--start", start,
         "--out", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_cli_rejects_start_too_close_to_a_wall(tmp_path):
    path = write_map(tmp_path, room(40, 40, wall=5))
    # Pixel (6, 6) is free but 1 px from the wall: too close for a 0.15 m robot.
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "plan", "--map", str(path), "--start", "0.32,1.68",
         "--out", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "too close to an obstacle" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cli_reports_missing_map_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "plan", "--map", str(tmp_path / "none.yaml")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "none.yaml: map file does not exist" in proc.stderr
    assert "Traceback" not in proc.stderr
