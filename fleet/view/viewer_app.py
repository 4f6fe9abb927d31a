"""Starting a Rerun viewer for `--viewer`: a native window where a display exists,
otherwise the web viewer served on loopback (its URL is printed).

Both listen on loopback only (``--bind 127.0.0.1``); the SDK's own serve helpers bind
every interface, so the `rerun` command is started instead, in its own process group
(``rerun`` is a wrapper process: stopping it means stopping the group).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import quote

from fleet.bus import free_port

VIEWER_START_S = 20.0


def rerun_command() -> str:
    """The `rerun` CLI of this environment (next to the interpreter, else on PATH)."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise OSError("the `rerun` command is not installed; run `make setup`")
    return found


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def wait_for_port(port: int, deadline_s: float) -> bool:
    until = time.monotonic() + deadline_s
    while time.monotonic() < until:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def start_viewer(web: bool | None = None) -> tuple[subprocess.Popen, str, str | None]:
    """Start a viewer; returns (process, gRPC URL to log to, web URL or None).

    ``web`` None picks the web viewer when there is no display.
    """
    web = not has_display() if web is None else web
    grpc_port = free_port()
    cmd = [rerun_command(), "--bind", "127.0.0.1", "--port", str(grpc_port)]
    web_url = None
    if web:
        web_port = free_port()
        cmd += ["--serve-web", "--web-viewer-port", str(web_port)]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    if not wait_for_port(grpc_port, VIEWER_START_S):
        stop_viewer(proc)
        raise OSError(f"the Rerun viewer did not open port {grpc_port} in {VIEWER_START_S:.0f} s")
    if web:
        web_url = f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe='')}"
    return proc, grpc_url, web_url


def stop_viewer(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGTERM the viewer's process group, SIGKILL what is left after ``grace_s``."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    until = time.monotonic() + grace_s
    while time.monotonic() < until and _group_alive(proc):
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _group_alive(proc: subprocess.Popen) -> bool:
    proc.poll()  # reap the wrapper, else its zombie keeps the group alive
    try:
        os.killpg(proc.pid, 0)
    except ProcessLookupError:
        return False
    return True
