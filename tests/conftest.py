"""Shared fixtures: paths to the bundled and shared maps, small generated maps, and
zenoh sessions on loopback."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
SHARED_MAPS = Path(os.environ.get("FLEET_SHARED_MAPS", REPO.parent / "shared" / "maps"))
BUNDLED_MAP = REPO / "configs" / "maps" / "aws_small_house" / "aws_small_house.yaml"
SMALL_MAP = REPO / "configs" / "maps" / "turtlebot3_world" / "turtlebot3_world.yaml"


def shared_map(name: str) -> Path:
    path = SHARED_MAPS / name / f"{name}.yaml"
    assert path.exists(), f"shared map {path} missing; set FLEET_SHARED_MAPS"
    return path


def shared_map_names() -> list[str]:
    return sorted(p.name for p in SHARED_MAPS.iterdir() if (p / f"{p.name}.yaml").exists())


def write_map(directory: Path, grey: np.ndarray, *, name: str = "m", resolution: float = 0.05,
              origin=(0.0, 0.0, 0.0), extra: str = "", suffix: str = "pgm") -> Path:
    """Write a grey image and a map_server YAML for it; return the YAML path."""
    image = directory / f"{name}.{suffix}"
    Image.fromarray(grey.astype(np.uint8)).save(image)
    yaml_path = directory / f"{name}.yaml"
    yaml_path.write_text(
        f"image: {image.name}\nresolution: {resolution}\norigin: {list(origin)}\n"
        f"negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n{extra}"
    )
    return yaml_path


def room(height: int, width: int, wall: int = 2) -> np.ndarray:
    """Grey image of an empty rectangular room: free 254 inside black walls."""
    grey = np.zeros((height, width), dtype=np.uint8)
    grey[wall:-wall, wall:-wall] = 254
    return grey


@pytest.fixture
def tmp_map(tmp_path):
    def make(grey: np.ndarray, **kw) -> Path:
        return write_map(tmp_path, grey, **kw)

    return make


@pytest.fixture
def loopback_clients():
    """Two client sessions to a router of this process, on a free loopback port."""
    import zenoh

    from fleet import bus

    endpoint = f"tcp/127.0.0.1:{bus.free_port()}"
    router = zenoh.open(bus.session_config("router", listen=[endpoint]))
    clients = [zenoh.open(bus.session_config("client", connect=[endpoint])) for _ in range(2)]
    yield clients
    for s in [*clients, router]:
        s.close()
