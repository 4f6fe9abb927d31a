"""Map fuzzing: seeded mutations of a real map's YAML and image either load into a sane
map or give one MapError line; none hangs, none grows the process beyond a bound."""

from __future__ import annotations

import contextlib
import resource
import shutil

import numpy as np
import pytest
import yaml
from conftest import SMALL_MAP
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleet.core.maps import FREE, OCCUPIED, UNKNOWN, MapError, load_map

KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode")
VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12),
                   st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
                   st.lists(st.floats(allow_nan=True), max_size=4),
                   st.sampled_from(["1e-9", "5e-2", "-1e0", "[/]", "nan", "inf", "0x10"]))
MEMORY_BOUND_MB = 2048  # peak resident size of the test process


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def image_mutation(data: bytes, draw) -> bytes:
    how = draw(st.integers(0, 7))  # 4..7: unchanged
    if how == 0:  # cut
        return data[:draw(st.integers(0, len(data)))]
    if how == 1:  # flip some bytes (also in the header)
        out = bytearray(data)
        for at in draw(st.lists(st.integers(0, len(data) - 1), min_size=1, max_size=8)):
            out[at] = draw(st.integers(0, 255))
        return bytes(out)
    if how == 2:  # a PGM header claiming another size or depth
        body = data.split(b"\n", 3)[-1]
        w, h = draw(st.integers(0, 10**6)), draw(st.integers(0, 10**6))
        depth = draw(st.sampled_from([1, 255, 256, 65535, 70000]))
        return f"P5\n{w} {h}\n{depth}\n".encode() + body
    if how == 3:
        return draw(st.binary(max_size=64))
    return data


@pytest.fixture(scope="module")
def loaded() -> list:
    """The mutated maps that loaded, across the fuzz test's examples."""
    return []


@settings(max_examples=120, deadline=10_000, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_real_maps_load_sanely_or_fail_in_one_line(tmp_path, loaded, data):
    folder = tmp_path / "m"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    meta = yaml.safe_load(SMALL_MAP.read_text())
    image = SMALL_MAP.parent / meta["image"]
    for _ in range(data.draw(st.sampled_from([0, 0, 1, 1, 2, 3]))):
        key = data.draw(st.sampled_from(KEYS))
        if data.draw(st.booleans()):
            meta.pop(key, None)
        else:
            meta[key] = data.draw(VALUES)
    if isinstance(meta.get("image"), str) and meta["image"]:
        name = meta["image"].replace("/", "_").replace("\x00", "_") or "x"
        meta["image"] = name
        with contextlib.suppress(OSError):  # a name the file system refuses: then missing
            (folder / name).write_bytes(image_mutation(image.read_bytes(), data.draw))
    path = folder / "map.yaml"
    text = yaml.safe_dump(meta) if data.draw(st.integers(0, 5)) else data.draw(
        st.sampled_from(["", ":", "[", "{a: 1", "- 1\n- 2", "image: [1, 2]"]))
    path.write_text(text)
    try:
        occ = load_map(path)
    except MapError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
    else:
        loaded.append(path)
        assert occ.classes.dtype == np.int8 and occ.classes.ndim == 2
        assert set(np.unique(occ.classes)) <= {FREE, OCCUPIED, UNKNOWN}
        assert (occ.classes == FREE).any()
        assert 0 < occ.resolution_m <= 1.0 and all(np.isfinite(occ.origin))
    assert peak_mb() < MEMORY_BOUND_MB


def test_the_map_fuzzer_reaches_both_outcomes(loaded):
    """The mutations are not all fatal: some mutated maps still load (run after the
    fuzz test above, in file order)."""
    assert len(loaded) >= 10
