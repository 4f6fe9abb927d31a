"""A fleet on mutual TLS with the coordinator's access list (issue 13, item 5): real
certificates from `fleet certs`, a real coordinator process, real zenoh clients.

Who may connect (a certificate of the fleet's CA) and who may say what (each process
only its own keys) are the router's checks; they are tested with clients that hold one
identity's files and try another's keys.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import SMALL_MAP
from test_fleet_runtime import check_record, no_process_left, scenario_for

from fleet import bus
from fleet.coordinator.access import fleet_access
from fleet.run.certs import CertError, fleet_identities, make_certs

pytestmark = pytest.mark.skipif(subprocess.run(["which", "openssl"], capture_output=True)
                                .returncode != 0, reason="needs the openssl command")


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    make_certs(directory, fleet_identities(["robot_1", "robot_2", "stranger"]))
    return directory


def subject(cert: Path) -> str:
    return subprocess.run(["openssl", "x509", "-in", str(cert), "-noout", "-subject", "-ext",
                           "subjectAltName"], capture_output=True, text=True).stdout


def test_certs_name_each_identity_and_share_one_ca(certs, tmp_path):
    for ident in ["coordinator", "sim", "supervisor", "viewer", "robot_1", "robot_2"]:
        text = subject(certs / f"{ident}.pem")
        assert f"CN = {ident}\n" in text and "DNS:localhost" in text and "127.0.0.1" in text
        verify = subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"),
                                 str(certs / f"{ident}.pem")], capture_output=True, text=True)
        assert verify.returncode == 0, verify.stderr
        assert oct((certs / f"{ident}.key").stat().st_mode & 0o777) == "0o600"
    ca = (certs / "ca.pem").read_bytes()
    extra = tmp_path / "more"
    make_certs(extra, ["robot_1"], hosts=["10.0.0.7", "fleet.example"])
    make_certs(extra, ["robot_9"])  # added later: same CA
    assert "IP Address:10.0.0.7" in subject(extra / "robot_1.pem")
    assert "DNS:fleet.example" in subject(extra / "robot_1.pem")
    assert subprocess.run(["openssl", "verify", "-CAfile", str(extra / "ca.pem"),
                           str(extra / "robot_9.pem")], capture_output=True).returncode == 0
    assert (certs / "ca.pem").read_bytes() == ca
    with pytest.raises(CertError, match="letters, digits"):
        make_certs(tmp_path / "bad", ["robot 1"])


def test_the_access_list_gives_each_robot_only_its_own_keys():
    acl = fleet_access("f", ["robot_1", "robot_2"])
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    allowed: dict[str, set[str]] = {}
    for policy in acl["policies"]:
        for s in policy["subjects"]:
            names = next(x["cert_common_names"] for x in acl["subjects"] if x["id"] == s)
            for n in names:
                allowed.setdefault(n, set()).update(
                    k for r in policy["rules"] if rules[r]["flows"] == ["ingress"]
                    and rules[r]["messages"] in (["put"], ["liveliness_token"])
                    for k in rules[r]["key_exprs"])
    assert allowed["robot_1"] == {"fleet/f/robot/robot_1/route", "fleet/f/robot/robot_1/intent",
                                  "fleet/f/alive/agent/robot_1"}
    assert allowed["supervisor"] == set()
    assert not any("sim/ack" in k or "coverage" in k or "assign" in k
                   for keys in allowed.values() for k in keys)


def client_config(endpoint: str, tls: bus.Tls | None):
    conf = bus.session_config("client", connect=[endpoint], tls=tls)
    conf.insert_json5("connect/timeout_ms", "1000")
    return conf


@contextlib.contextmanager
def coordinator(tmp_path: Path, certs: Path):
    out = tmp_path / "run"
    out.mkdir()
    scenario = scenario_for(out, k=2, map_path=SMALL_MAP)
    path = out / "scenario.json"
    scenario.save(path)
    endpoint = f"tls/localhost:{bus.free_port()}"
    with (out / "coordinator.log").open("w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "fleet.cli", "coordinator", "--scenario",
                                 str(path), "--listen", endpoint, "--tls", str(certs)],
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield scenario.fleet, endpoint, out
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


def open_with_retry(endpoint: str, tls: bus.Tls, deadline_s: float = 60.0):
    """A session with a fleet identity; the router may still be starting."""
    t0 = time.monotonic()
    while True:
        try:
            return zenoh.open(client_config(endpoint, tls))
        except zenoh.ZError:
            if time.monotonic() - t0 > deadline_s:
                raise


def test_only_fleet_certificates_connect_and_each_speaks_only_for_itself(tmp_path, certs):
    other_ca = tmp_path / "other"
    make_certs(other_ca, ["robot_1"])
    block = zenoh.CongestionControl.BLOCK
    with coordinator(tmp_path, certs) as (f, endpoint, out), contextlib.ExitStack() as stack:
        watcher = stack.enter_context(open_with_retry(endpoint, bus.tls_identity(certs, "sim")))
        heard: list[tuple[str, bytes]] = []  # what others sent (the coordinator's own aside)
        marker = threading.Event()

        def on_sample(sample) -> None:
            payload = sample.payload.to_bytes()
            if payload in (b"forged", b"own", b"marker"):
                heard.append((str(sample.key_expr), payload))
            if payload == b"marker":
                marker.set()

        tokens: list[str] = []
        watcher.declare_subscriber(bus.key(f, "**"), on_sample)
        watcher.liveliness().declare_subscriber(
            bus.key(f, "alive", "agent", "*"), lambda s: tokens.append(str(s.key_expr)),
            history=True)
        # No certificate, or one of another CA: the TLS handshake refuses it.
        for tls in (None, bus.tls_identity(other_ca, "robot_1")):
            with pytest.raises(zenoh.ZError):
                zenoh.open(client_config(endpoint, tls))
        # robot_1's certificate: its own keys pass, robot_2's and the coordinator's do not.
        r1 = stack.enter_context(open_with_retry(endpoint, bus.tls_identity(certs, "robot_1")))
        forbidden = [bus.robot_key(f, "robot_2", "route"), bus.robot_key(f, "robot_2", "intent"),
                     bus.robot_key(f, "robot_1", "event"), bus.key(f, "sim", "ack"),
                     bus.key(f, "sim", "trajectory"), bus.key(f, "coverage", "map"),
                     bus.assign_key(f, "robot_1"), bus.key(f, "done")]
        for key in forbidden:
            r1.put(key, b"forged", congestion_control=block)
        r1.liveliness().declare_token(bus.alive_key(f, "agent", "robot_2"))
        r1.liveliness().declare_token(bus.alive_key(f, "agent", "robot_1"))
        r1.put(bus.robot_key(f, "robot_1", "route"), b"own", congestion_control=block)
        r1.put(bus.robot_key(f, "robot_1", "intent"), b"marker", congestion_control=block)
        assert marker.wait(30.0), heard
        assert heard == [(bus.robot_key(f, "robot_1", "route"), b"own"),
                         (bus.robot_key(f, "robot_1", "intent"), b"marker")]
        # A certificate of the fleet's CA that the access list does not know: it connects
        # but may neither say nor hear anything.
        stranger = stack.enter_context(open_with_retry(endpoint,
                                                       bus.tls_identity(certs, "stranger")))
        overheard: list[bytes] = []
        stranger.declare_subscriber(bus.key(f, "**"),
                                    lambda s: overheard.append(s.payload.to_bytes()))
        stranger.put(bus.robot_key(f, "robot_1", "route"), b"forged", congestion_control=block)
        marker.clear()
        r1.put(bus.robot_key(f, "robot_1", "intent"), b"marker", congestion_control=block)
        assert marker.wait(30.0)
        time.sleep(0.5)  # what the stranger could have had is already at the watcher
        assert overheard == [b"forged"]  # its own put, delivered in its own session only
        assert [p for _, p in heard] == [b"own", b"marker", b"marker"]
        assert set(tokens) == {bus.alive_key(f, "agent", "robot_1")}  # never robot_2's
        log = (out / "coordinator.log").read_text()
        assert "robot_2" not in log and "Traceback" not in log


def test_fleet_up_over_tls_covers_the_floor(tmp_path, certs):
    """The whole fleet on TLS with the access list: every process shows its own
    certificate and publishes only its own keys, and the run is a normal run."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "up", "--robots", "2", "--map", str(SMALL_MAP),
         "--out", str(out), "--no-recording", "--tls", str(certs)],
        capture_output=True, text=True, timeout=600, start_new_session=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = check_record(out)
    assert result["record"]["completed"] is True and result["coverage"] >= 95.0
    assert "ready on tls/localhost:" in (out / "coordinator.log").read_text()
    assert "(mutual TLS, access list)" in (out / "coordinator.log").read_text()
    logs = "".join(p.read_text() for p in out.glob("*.log"))
    assert "Traceback" not in logs and "dropped a message" not in logs
    assert no_process_left(str(out / "scenario.json"))


def test_tls_without_certificates_is_a_one_line_error(tmp_path):
    empty = tmp_path / "none"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", "up", "--robots", "2", "--map",
                           str(SMALL_MAP), "--out", str(tmp_path / "run"), "--tls", str(empty)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "fleet certs" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "coordinator.log").exists()  # nothing was started


@pytest.mark.parametrize("args", [["up", "--ros2"], ["certs"]])
def test_tls_with_ros2_robots_or_an_unwritable_directory_is_a_one_line_error(tmp_path, certs,
                                                                             args):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    cmd = ([*args, "--robots", "2", "--map", str(SMALL_MAP), "--out", str(tmp_path / "run"),
            "--tls", str(certs)] if args[0] == "up" else [*args, str(blocker / "certs")])
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", *cmd], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") <= 3 and "Traceback" not in proc.stderr
    assert ("ROS 2" in proc.stderr) if args[0] == "up" else ("error" in proc.stderr)
