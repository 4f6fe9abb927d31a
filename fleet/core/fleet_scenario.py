"""A fleet run's settings as typed records: what a user writes, and what every process reads.

Two layers (``fleet up``): a YAML file (``--config``), then the flags given on the
command line, which win::

    robots: 3
    map: configs/maps/aws_small_house/aws_small_house.yaml
    robot_radius_m: 0.15
    coverage_width_m: 0.3           # default 2 x robot radius
    starts: [[1.0, 2.0], [3.0, 2.0], [5.0, 2.0]]   # default: spread over the floor
    speed: max                      # or a factor of real time
    seed: 0
    method: geodesic                # decomposition.Method
    rule: zigzag                    # fleet.core.choices.Rule
    max_sim_s: 36000
    edge_pass: true                 # completion along the walls (false: points only)
    sim:
      dt_s: 0.05
      lidar: {beams: 180, fov_deg: 360, range_m: 8.0, noise_std_m: 0.01}
      odometry_noise: {speed_rel: 0.01, turn_rate_rps: 0.005}
      obstacles:
        - {radius_m: 0.2, waypoints: [[1.0, 2.0], [4.0, 2.0]], speed_mps: 0.3,
           appear_s: 10, loop: true}
      faults:
        - {robot: robot_2, at_s: 30, kind: die}     # or kind: stall
    ros2: {keys: rmw_zenoh, domain: 0, distro: jazzy, cmd_vel_stamped: false}  # --ros2

``fleet up`` resolves them into one ``FleetScenario`` (JSON, ``scenario.json`` in the run
directory) that the coordinator, simulator, agents and viewer read.  Both are msgspec
structs: types, ranges and enum values are checked on decoding, unknown keys refused,
and a bad value gets one line naming the key (``ScenarioError``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from decomposition import Method
from fleet.core.choices import FaultKind, RosDistro, RosKeys, Rule
from fleet.core.footprint import MAX_RADIUS_M, MIN_RADIUS_M, RobotSpec

# Bounds: a value outside is a typo or would not finish (see README "Limits").
Finite = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]  # NaN and inf refused
NonNegative = Annotated[float, msgspec.Meta(ge=0, le=1e6)]
Positive = Annotated[float, msgspec.Meta(gt=0, le=1e6)]
RobotId = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]
MAX_ROBOTS = 64
MAX_SPEED = 1000.0  # paced runs faster than this are `speed: max`
Radius = Annotated[float, msgspec.Meta(ge=MIN_RADIUS_M, le=MAX_RADIUS_M)]
Speed = Annotated[float, msgspec.Meta(gt=0, le=MAX_SPEED)] | Literal["max"]
Seed = Annotated[int, msgspec.Meta(ge=0, le=2**32 - 1)]
MaxSimS = Annotated[float, msgspec.Meta(gt=0, le=1e7)]


class ScenarioError(ValueError):
    """A scenario value that cannot be used; the message names the file and key."""


class Settings(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Base of the scenario records: unknown keys are an error, not ignored."""


class LidarSettings(Settings):
    """Every robot's lidar: ``beams`` rays over ``fov_deg`` [deg] up to ``range_m`` [m],
    Gaussian range noise ``noise_std_m`` [m]."""

    beams: Annotated[int, msgspec.Meta(ge=1, le=4096)] = 180
    fov_deg: Annotated[float, msgspec.Meta(gt=0, le=360)] = 360.0
    range_m: Annotated[float, msgspec.Meta(gt=0, le=100)] = 8.0
    noise_std_m: Annotated[float, msgspec.Meta(ge=0, le=1)] = 0.0


class OdometryNoise(Settings):
    """Standard deviations: relative speed noise, turn-rate noise [rad/s]."""

    speed_rel: Annotated[float, msgspec.Meta(ge=0, le=1)] = 0.0
    turn_rate_rps: Annotated[float, msgspec.Meta(ge=0, le=10)] = 0.0


class ObstacleSettings(Settings):
    """A moving disc: appears at ``appear_s`` [s], walks ``waypoints`` [m] at
    ``speed_mps`` [m/s], back to the start when ``loop``."""

    radius_m: Annotated[float, msgspec.Meta(gt=0, le=10)]
    waypoints: Annotated[list[tuple[Finite, Finite]], msgspec.Meta(min_length=1,
                                                                      max_length=10_000)]
    speed_mps: Annotated[float, msgspec.Meta(ge=0, le=10)] = 0.0
    appear_s: NonNegative = 0.0
    loop: bool = False


class FaultSettings(Settings):
    """At ``at_s`` [s] the body of ``robot`` dies or stalls."""

    robot: RobotId
    at_s: NonNegative
    kind: FaultKind = FaultKind.DIE


class SimSettings(Settings):
    """The simulator's world beyond the map: step, sensors, noise, obstacles, faults;
    and how long [wall s] it waits for the agents to join before their robots count as
    lost (``join_timeout_s``)."""

    dt_s: Annotated[float, msgspec.Meta(ge=0.001, le=1.0)] = 0.05
    join_timeout_s: Annotated[float, msgspec.Meta(gt=0, le=3600)] = 60.0
    lidar: LidarSettings | None = None
    odometry_noise: OdometryNoise = OdometryNoise()
    obstacles: Annotated[list[ObstacleSettings], msgspec.Meta(max_length=1000)] = []
    faults: Annotated[list[FaultSettings], msgspec.Meta(max_length=1000)] = []


class Ros2Settings(Settings):
    """Robots reached over ROS 2 (``fleet up --ros2``): each robot's ``odom``, ``scan``
    and ``cmd_vel`` under the namespace ``/<robot id>``, on zenoh keys as ``keys`` maps
    them (``fleet.ros2.keys``), with the type hashes of ``distro``; ``cmd_vel_stamped``:
    the robots take TwistStamped rather than Twist; ``reverse_max_m``: legs behind a
    robot up to this long are backed up (``fleet.core.controller``; 0, the default:
    never, as for robots whose scan does not see behind them)."""

    keys: RosKeys = RosKeys.RMW_ZENOH
    domain: Annotated[int, msgspec.Meta(ge=0, le=232)] = 0
    distro: RosDistro = RosDistro.JAZZY
    cmd_vel_stamped: bool = False
    reverse_max_m: Annotated[float, msgspec.Meta(ge=0, le=10)] = 0.0


class RunChoices(Settings):
    """What the user's settings and the resolved scenario share."""

    robot_radius_m: Radius = 0.15
    coverage_width_m: Positive | None = None
    seed: Seed = 0
    method: Method = Method.GEODESIC
    rule: Rule = Rule.ZIGZAG
    max_sim_s: MaxSimS = 36_000.0
    # Once the cells are covered, sweep the wall band along the free space's boundary
    # (False: lone visit points only; faster, about 1-4 pp less floor on the 1 cm grid).
    edge_pass: bool = True
    sim: SimSettings = SimSettings()
    ros2: Ros2Settings | None = None  # None: the simulator's own robot interface


class FleetConfig(RunChoices):
    """What a user sets for ``fleet up`` (file, then flags); see the module docstring."""

    robots: Annotated[int, msgspec.Meta(ge=1, le=MAX_ROBOTS)] = 3
    map: str | None = None  # None: the bundled map
    starts: list[tuple[Finite, Finite]] | None = None
    speed: Speed = "max"


class RobotStart(Settings):
    start: tuple[Finite, Finite, Finite]  # x [m], y [m], theta [rad]


class FleetScenario(RunChoices, kw_only=True):
    """The resolved run every fleet process reads (``scenario.json``).

    ``speed`` None runs the simulator in lockstep as fast as possible, a number paces it
    at that factor of real time."""

    fleet: Annotated[str, msgspec.Meta(min_length=1, max_length=64,
                                       pattern=r"^[A-Za-z0-9_-]+$")]
    map: str
    robots: Annotated[dict[RobotId, RobotStart], msgspec.Meta(min_length=1,
                                                              max_length=MAX_ROBOTS)]
    speed: Annotated[float, msgspec.Meta(gt=0, le=MAX_SPEED)] | None = None
    out: str = "runs/fleet"

    @property
    def robot(self) -> RobotSpec:
        return RobotSpec(self.robot_radius_m, self.coverage_width_m)

    @property
    def robot_ids(self) -> list[str]:
        return sorted(self.robots)

    def start(self, robot: str) -> tuple[float, float, float]:
        return self.robots[robot].start

    def save(self, path: Path) -> None:
        path.write_text(msgspec.json.format(msgspec.json.encode(self).decode()) + "\n")


CHOICES = {"rule": Rule, "method": Method, "kind": FaultKind, "keys": RosKeys,
           "distro": RosDistro}


def _problem(exc: msgspec.ValidationError) -> tuple[str, str]:
    """msgspec's ``Expected `int`, got `str` - at `$.seed``` as (``seed``, ``expected
    int, got str``), with the choices where the value must be one of a few."""
    text = str(exc).replace("`", "")
    if " - at " not in text:
        return "top level", text[0].lower() + text[1:]
    detail, _, where = text.rpartition(" - at ")
    path = where.removeprefix("$").lstrip(".") or "top level"
    detail = detail[0].lower() + detail[1:]
    leaf = path.rsplit(".", 1)[-1].split("[")[0]
    if leaf in CHOICES and "enum" in detail:
        detail += f"; choose one of {', '.join(str(c) for c in CHOICES[leaf])}"
    elif leaf == "speed":
        detail = f"must be a factor of real time, 0 < speed <= {MAX_SPEED:g}, or max"
    return path, detail


def decode_settings(data: object, kind: type[msgspec.Struct], source: str) -> msgspec.Struct:
    """``data`` (plain dicts and lists) as ``kind``; ScenarioError naming ``source`` and key.

    YAML 1.1 reads ``1e-9`` as a string, so numbers written as strings are accepted
    (``strict=False``); anything else must have its type."""
    try:
        return msgspec.convert(data, kind, strict=False)
    except msgspec.ValidationError as exc:
        path, detail = _problem(exc)
        raise ScenarioError(f"{source}: {path}: {detail}") from None


def read_config_file(path: Path) -> dict:
    """A ``fleet up`` YAML file as a mapping (checked later, merged with the flags)."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: config file does not exist") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ScenarioError(f"{path}: cannot read the config "
                            f"({str(exc).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a config file is a YAML mapping of settings")
    return data


FLAGS = {"robot_radius_m": "--robot-radius", "coverage_width_m": "--coverage-width"}


def layered_config(file_data: dict, file_name: str | None, flags: dict) -> FleetConfig:
    """The file's settings, then the flags given (None: not given), as one FleetConfig.

    An error names the flag when the bad value came from one, else the file."""
    given = {k: v for k, v in flags.items() if v is not None}
    for key, value in given.items():
        try:
            msgspec.convert({key: value}, FleetConfig, strict=False)
        except msgspec.ValidationError as exc:
            _, detail = _problem(exc)
            flag = FLAGS.get(key, "--" + key.replace("_", "-"))
            raise ScenarioError(f"{flag} {value!r}: {detail}") from None
    return decode_settings({**file_data, **given}, FleetConfig, file_name or "settings")


def load_fleet_scenario(path: str | Path) -> FleetScenario:
    """Read a resolved scenario JSON file; ScenarioError with a one-line reason."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{path}: scenario file does not exist") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: scenario cannot be read ({exc})") from None
    try:
        return msgspec.json.decode(data, type=FleetScenario)
    except msgspec.ValidationError as exc:
        where, detail = _problem(exc)
        raise ScenarioError(f"{path}: {where}: {detail}") from None
    except msgspec.DecodeError as exc:
        raise ScenarioError(f"{path}: not a scenario JSON file ({exc})") from None
