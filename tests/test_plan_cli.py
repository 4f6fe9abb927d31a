"""`fleet plan` and `fleet bench-plan` end to end, checked from the run record alone."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest
from checkers import read_csv, recompute
from conftest import BUNDLED_MAP, SMALL_MAP

from fleet.core.maps import load_map


def run_fleet(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def house_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("house")
    proc = run_fleet("plan", "--map", str(BUNDLED_MAP), "--robot-radius", "0.15",
                     "--start", "center", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_plan_writes_a_complete_run_record(house_run):
    out, proc = house_run
    record = json.loads((out / "run.json").read_text())
    assert record["format"] == "fleet-run/1"
    assert record["completed"] is True
    assert record["robot_radius_m"] == 0.15 and record["coverage_width_m"] == 0.3
    metrics = record["metrics"]
    for key in ("coverage_pct", "cell_coverage_pct", "path_length_m", "turns", "rotation_rad",
                "overlap_pct", "redundancy", "makespan_s", "planning_s"):
        assert key in metrics and key in metrics["robots"]["robot_1"]
    assert metrics["cell_coverage_pct"] == 100.0
    assert metrics["planning_s"] > 0.0
    assert (out / "coverage.png").stat().st_size > 1000
    assert "coverage_pct" in proc.stdout
    for key in ("floor_m2", "fine_coverage_pct", "lower_bound_s", "makespan_over_lower_bound",
                "fine_redundancy", "rotation_rad_per_m2"):  # against the continuous truth
        assert metrics[key] > 0.0, key
    assert metrics["lower_bound_s"] == pytest.approx(metrics["floor_m2"] / (0.3 * 0.3))
    assert metrics["fine_coverage_pct"] < metrics["coverage_pct"]  # pixel centres flatter
    assert metrics["fine_coverage_pct"] >= 99.0  # the edge pass sweeps the wall band
    assert "makespan / T*" in proc.stdout


@pytest.mark.parametrize("strict", [False, True])
def test_run_record_claims_hold_when_recomputed_from_csv(house_run, strict):
    out, _ = house_run
    record = json.loads((out / "run.json").read_text())
    occ = load_map(record["map"])
    traj = read_csv(out / "trajectories.csv")["robot_1"]
    check = recompute(occ, traj, record["robot_radius_m"], record["coverage_width_m"], strict)
    metrics = record["metrics"]
    assert check["collisions"] == 0
    assert check["coverage_pct"] >= 95.0
    assert abs(check["coverage_pct"] - metrics["coverage_pct"]) <= 1.0
    assert check["path_length_m"] == pytest.approx(metrics["path_length_m"], rel=1e-3)
    assert check["max_dt_s"] <= 0.1 + 1e-6
    assert traj[-1, 0] == pytest.approx(metrics["makespan_s"], abs=1e-3)
    # The wall band is swept by the edge pass, and lanes beside it overlap it (0.13
    # without the pass, at 97.1 % of the floor on the 1 cm grid against 99.6 %).
    assert metrics["redundancy"] <= 0.45


def test_bench_plan_prints_one_row_per_run(tmp_path):
    maps = tmp_path / "maps" / "tb3"
    maps.mkdir(parents=True)
    for f in SMALL_MAP.parent.iterdir():
        shutil.copy(f, maps / f.name)
    (tmp_path / "maps" / "notes.yaml").write_text("just: notes\n")
    table = tmp_path / "bench.md"
    proc = run_fleet("bench-plan", str(tmp_path / "maps"), "--rules", "zigzag,heuristic",
                     "--output", str(table))
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in table.read_text().splitlines() if ln.startswith("| turtlebot3")]
    assert len(lines) == 4  # 2 starts x 2 rules
    header = table.read_text().splitlines()[0]
    assert "coverage %" in header and "wall s" in header
    for line in lines:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert float(cells[4]) >= 95.0  # coverage %
        assert float(cells[5]) == 100.0  # cells %


def test_bench_plan_rejects_a_folder_without_maps(tmp_path):
    proc = run_fleet("bench-plan", str(tmp_path))
    assert proc.returncode == 2
    assert "no map YAML files found" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_rule_is_a_clean_error(tmp_path):
    proc = run_fleet("plan", "--rule", "spiral", "--out", str(tmp_path / "r"))
    assert proc.returncode == 2
    assert "'spiral' is not one of" in proc.stderr and "Traceback" not in proc.stderr
