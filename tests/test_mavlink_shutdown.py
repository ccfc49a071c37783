"""`px4mix serve --record` ends cleanly on SIGTERM (while armed: the armed period's ULog is written too) and on
SIGINT even when started in the background with SIGINT ignored; the recordings are complete and readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from px4mix.logs import read_log  # noqa: E402
from test_mavlink_support import free_udp_port  # noqa: E402


def _serve(tmp_path, port, ignore_sigint=False):
    cmd = [sys.executable, "-m", "px4mix", "serve", "--speed", "2", "--api-port", str(port), "--gcs-port", "0",
           "--api-local-port", "0", "--record", str(tmp_path)]
    pre = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=pre)
    lines = []
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end:
        line = p.stdout.readline()
        lines.append(line)
        if "armed-period logs in" in line:
            return p, lines
    p.kill()
    raise AssertionError(f"serve did not start: {lines}")


def test_sigterm_while_armed_completes_every_recording(tmp_path):
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    p, lines = _serve(tmp_path, port)
    try:
        assert conn.wait_heartbeat(timeout=10) is not None
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, float("nan"))
        m = conn.recv_match(type="GLOBAL_POSITION_INT", condition="GLOBAL_POSITION_INT.relative_alt > 1500",
                            blocking=True, timeout=20)
        assert m is not None
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=60)
    finally:
        conn.close()
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, out
    assert "simulated in" in out and "recorded" in out
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*.tmp"))
    session = read_log(tmp_path / "session.ulg")
    armed = read_log(tmp_path / "log" / "log_000.ulg")
    assert read_log(tmp_path / "session.tlog").duration_s > 1.0
    assert armed.duration_s < session.duration_s
    assert armed["position_ned"].values[:, 2].min() < -1.5  # the armed log holds the climb


def test_sigint_ends_a_background_serve_that_ignores_it(tmp_path):
    p, _ = _serve(tmp_path, free_udp_port(), ignore_sigint=True)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 0, out
    assert read_log(tmp_path / "session.ulg").duration_s > 0.5
