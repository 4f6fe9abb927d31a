"""Run settings: the YAML file, then the flags; every bad value one line before any start."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from decomposition import Method
from fleet.cli import app
from fleet.core.choices import FaultKind, Rule
from fleet.core.fleet_scenario import (
    FleetScenario,
    RobotStart,
    ScenarioError,
    layered_config,
    load_fleet_scenario,
)


def test_flags_win_over_the_file_and_the_rest_comes_from_the_file():
    file_data = {"robots": 2, "seed": 5, "rule": "heuristic", "speed": 20,
                 "sim": {"faults": [{"robot": "robot_2", "at_s": 30}]}}
    cfg = layered_config(file_data, "c.yaml", {"robots": 1, "seed": None, "speed": "max"})
    assert (cfg.robots, cfg.seed, cfg.rule, cfg.speed) == (1, 5, Rule.HEURISTIC, "max")
    assert cfg.sim.faults[0].kind is FaultKind.DIE and cfg.method is Method.GEODESIC
    assert layered_config({}, None, {}).robots == 3  # the defaults
    assert layered_config({}, None, {"speed": "20"}).speed == 20.0  # --speed 20


def test_yaml_1_1_numbers_written_as_strings_are_numbers():
    assert layered_config({"robot_radius_m": "1.5e-1"}, "c.yaml", {}).robot_radius_m == 0.15


@pytest.mark.parametrize(("file_data", "flags", "message"), [
    ({"rule": "bogus"}, {}, "c.yaml: rule: invalid enum value 'bogus'; choose one of zigzag"),
    ({"seed": "abc"}, {}, "c.yaml: seed: expected int, got str"),
    ({"max_sim_s": -5}, {}, "c.yaml: max_sim_s: expected float > 0.0"),
    ({"method": "bogus"}, {}, "choose one of geodesic, darp"),
    ({"sim": {"lidar": {"beams": 10}, "bogus": 1}}, {}, "c.yaml: sim: object contains unknown "
                                                        "field bogus"),
    ({"speed": float("inf")}, {}, "c.yaml: speed: must be a factor of real time"),
    ({"robots": 4}, {"robots": 0}, "--robots 0: expected int >= 1"),
    ({}, {"speed": "inf"}, "--speed 'inf': must be a factor of real time, 0 < speed <= 1000"),
    ({}, {"robot_radius_m": 1e-6}, "--robot-radius 1e-06: expected float >= 0.02"),
    ({"starts": [[1, 2], [3, "x"]]}, {}, "c.yaml: starts[1][1]: expected float, got str"),
    ({"ros2": {"keys": "dds"}}, {}, "c.yaml: ros2.keys: invalid enum value 'dds'; choose one "
                                    "of rmw_zenoh, ros2dds"),
    ({"ros2": {"domain": 300}}, {}, "c.yaml: ros2.domain: expected int <= 232"),
    ({"ros2": {"distro": "iron"}}, {}, "choose one of humble, jazzy"),
    ({"ros2": {"reverse_max_m": -1}}, {}, "c.yaml: ros2.reverse_max_m: expected float >= 0"),
])
def test_bad_settings_name_the_file_or_flag_and_the_key(file_data, flags, message):
    with pytest.raises(ScenarioError) as caught:
        layered_config(file_data, "c.yaml", flags)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_the_resolved_scenario_round_trips_and_refuses_strangers(tmp_path):
    scenario = FleetScenario(fleet="f1", map="/m.yaml", robots={"robot_1": RobotStart(
        start=(1.0, 2.0, 0.5))}, speed=10.0, rule=Rule.YANG_LUO)
    path = tmp_path / "scenario.json"
    scenario.save(path)
    assert load_fleet_scenario(path) == scenario
    path.write_text(path.read_text().replace('"seed": 0', '"seed": 0, "colour": 1'))
    with pytest.raises(ScenarioError, match="unknown field colour"):
        load_fleet_scenario(path)
    path.write_text('{"fleet": "f1", "map": "m", "robots": {}}')
    with pytest.raises(ScenarioError, match="robots: expected object of length >= 1"):
        load_fleet_scenario(path)


@pytest.mark.parametrize(("config", "args", "message"), [
    ("rule: bogus\n", [], "rule: invalid enum value 'bogus'"),
    ("seed: abc\n", [], "seed: expected int, got str"),
    ("max_sim_s: x\n", [], "max_sim_s: expected float, got str"),
    ("sim:\n  dt_s: 0.05\n  colour: red\n", [], "sim: object contains unknown field colour"),
    ("robots: 2\n", ["--speed", "inf"], "--speed 'inf': must be a factor of real time"),
    ("- just a list\n", [], "a config file is a YAML mapping"),
    ("robots: [\n", [], "cannot read the config"),
])
def test_fleet_up_refuses_bad_settings_before_starting_anything(tmp_path, config, args,
                                                                 message):
    path = tmp_path / "c[bold].yaml"  # markup-like text in a path is printed as it is
    path.write_text(config)
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["up", "--config", str(path), "--out", str(out), *args])
    assert result.exit_code == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr
    assert result.exception is None or isinstance(result.exception, SystemExit)  # no crash
    if "cannot read" not in message and "mapping" not in message:
        assert "c[bold].yaml" in result.stderr or "--speed" in message
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()  # nothing written
