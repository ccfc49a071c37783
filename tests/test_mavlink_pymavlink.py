"""pymavlink over UDP against the simulated vehicle: parameter list, a mission of raw commands, and telemetry
rates under a 1 kHz command flood."""

from __future__ import annotations

import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from px4mix.mavlink.modes import FlightMode  # noqa: E402
from test_mavlink_support import served_vehicle  # noqa: E402

HOME_ALT_M = 488.0


def _connect(port: int):
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common")
    hb = conn.wait_heartbeat(timeout=10)
    assert hb is not None and (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    return conn


def _wait(conn, mtype: str, pred, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < t_end:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is None:
            continue
        last = m
        if pred(m):
            return m
    raise AssertionError(f"timed out waiting for {what}; last {last}")


def _ack(conn, command: int, timeout_s: float = 2.0) -> int:
    return _wait(conn, "COMMAND_ACK", lambda m: m.command == command, timeout_s, f"ACK of {command}").result


def test_pymavlink_parameter_list_and_raw_command_mission():
    with served_vehicle(speed=2.0) as (port, holder):
        conn = _connect(port)
        veh = holder["vehicle"]
        # full parameter list: every index exactly once, count as announced
        conn.mav.param_request_list_send(1, 1)
        seen = {}
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None:
                seen[m.param_index] = m
                if len(seen) == m.param_count:
                    break
        count = next(iter(seen.values())).param_count
        assert count == len(veh.params) and sorted(seen) == list(range(count))
        names = {m.param_id for m in seen.values()}
        assert {"THR_MDL_FAC", "SIH_MASS", "CA_ROTOR0_PX", "MIS_TAKEOFF_ALT", "COM_OF_LOSS_T"} <= names

        # mission of raw COMMAND_LONGs: arm, takeoff to 4 m (param7 AMSL, as PX4 reads it), land
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _ack(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 0
        nan = float("nan")
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan,
                                   HOME_ALT_M + 0.08 + 4.0)
        assert _ack(conn, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF) == 0
        gp = _wait(conn, "GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt - 4000) < 100, 15, "4 m")
        assert abs(gp.relative_alt - 4000) < 100
        _wait(conn, "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == FlightMode.HOLD.custom_mode,
              5, "hold after takeoff")
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, nan, nan, nan, nan)
        assert _ack(conn, mavutil.mavlink.MAV_CMD_NAV_LAND) == 0
        _wait(conn, "EXTENDED_SYS_STATE", lambda m: m.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND,
              20, "landed")
        _wait(conn, "HEARTBEAT", lambda m: not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 10, "disarm")
        lp = _wait(conn, "LOCAL_POSITION_NED", lambda m: True, 2, "position")
        assert abs(lp.z + 0.08) < 0.02 and abs(lp.x) < 0.05 and abs(lp.y) < 0.05
        conn.close()


def test_telemetry_keeps_its_rate_under_a_1khz_command_flood():
    """Real time, 250 Hz loop: 3 s of COMMAND_LONG at 1 kHz from a second client; ATTITUDE_QUATERNION (50 Hz)
    and HEARTBEAT keep their rates at the API client (>= 80 % of 50 Hz, or of the rate measured just before the
    flood when a loaded machine keeps the real-time loop below it), and every flood command is acknowledged."""
    with served_vehicle(realtime=True, speed=None) as (port, holder):
        conn = _connect(port)
        flood = mavutil.mavlink_connection(f"udpout:127.0.0.1:{holder['link'].bind_port}", source_system=254,
                                           dialect="common")
        stop = threading.Event()
        sent = [0]

        def flooder():
            t0 = time.perf_counter()
            while not stop.is_set():
                flood.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
                sent[0] += 1
                delay = t0 + sent[0] / 1000.0 - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)

        th = threading.Thread(target=flooder, daemon=True)
        veh = holder["vehicle"]
        # the rate without the flood first: on a loaded machine the real-time loop itself may fall behind 50 Hz,
        # and what this test checks is that the flood does not take telemetry's share
        base_n, tb = 0, time.monotonic()
        while time.monotonic() - tb < 1.5:
            if conn.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=0.1) is not None:
                base_n += 1
        rate_base = base_n / (time.monotonic() - tb)
        n0 = veh.stats.handled["COMMAND_LONG"]
        th.start()
        counts = {"ATTITUDE_QUATERNION": 0, "HEARTBEAT": 0}
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            m = conn.recv_match(type=list(counts), blocking=True, timeout=0.1)
            if m is not None:
                counts[m.get_type()] += 1
        wall = time.monotonic() - t0
        stop.set()
        th.join(2)
        time.sleep(0.3)
        handled = veh.stats.handled["COMMAND_LONG"] - n0
        flood.close()
        conn.close()
    rate_att = counts["ATTITUDE_QUATERNION"] / wall
    assert sent[0] / wall > 800  # the flood really was ~1 kHz
    assert rate_base > 10.0, f"ATTITUDE_QUATERNION at {rate_base:.1f} Hz before the flood"
    assert rate_att > 0.8 * min(50.0, rate_base), \
        f"ATTITUDE_QUATERNION at {rate_att:.1f} Hz under flood, {rate_base:.1f} Hz before"
    assert counts["HEARTBEAT"] >= 2
    assert handled >= 0.95 * sent[0]  # commands are processed, not dropped
