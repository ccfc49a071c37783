"""MAVProxy 1.8.75 (the real program, headless: commands on stdin, output parsed) against the simulated vehicle over
UDP on 127.0.0.1 in lockstep: `wp load` of a QGC WPL mission with a speed change and a loiter, `wp list` back,
`long DO_SET_MODE` to MISSION, `arm throttle`, the mission flown and ended by RTL at home, `log list` / `log download` of the
flight's ULog (read back with pyulog), then `takeoff 10` (below MIS_TAKEOFF_ALT: climbs to it and warns) and the
ground station killed: the data-link failsafe (NAV_DLL_ACT 2, COM_DL_LOSS_T 15 s) returns and lands."""

from __future__ import annotations

import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.geo import global_from_ned
from px4mix.mavlink.modes import FlightMode
from test_mavlink_support import served_vehicle

MAVPROXY = shutil.which("mavproxy.py") or str(Path(__import__("sys").executable).parent / "mavproxy.py")
pytestmark = pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed (pip install MAVProxy)")
SPEED = 5.0
# MAVProxy heartbeats at 1 Hz of wall time, i.e. every SPEED simulated seconds: the link-loss timeout must be longer
DLL_S = 15


def _wpl(path: Path) -> int:
    """A QGC WPL 110 file: takeoff, 4 waypoints, a speed change, a 2 s loiter, RTL."""
    rows = [(mav.MAV_CMD_NAV_TAKEOFF, 3, 0, 0, 0, 0, 0, 6),
            (mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 1.5, 0, 0, 10, 0, 6),
            (mav.MAV_CMD_DO_CHANGE_SPEED, 2, 1, 3.0, -1, 0, None, None, 0),
            (mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 1.5, 0, 0, 10, 8, 6),
            (mav.MAV_CMD_NAV_LOITER_TIME, 3, 2.0, 0, 0, 0, 4, 8, 6),
            (mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 1.5, 0, 0, 4, 2, 6),
            (mav.MAV_CMD_NAV_WAYPOINT, 3, 0, 1.5, 0, 0, 1, 1, 6),
            (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, 2, 0, 0, 0, 0, None, None, 0)]
    lines = ["QGC WPL 110"]
    for i, r in enumerate(rows):
        cmd, frame, p1, p2, p3, p4 = r[0], r[1], r[2], r[3], r[4], r[5]
        if r[0] == mav.MAV_CMD_NAV_TAKEOFF:
            lat, lon, alt = 0.0, 0.0, r[7]
        elif r[6] is None:
            lat, lon, alt = 0.0, 0.0, 0.0
        else:
            lat, lon, _ = global_from_ned([r[6], r[7], 0.0])
            alt = r[8]
        lines.append(f"{i}\t{int(i == 0)}\t{frame}\t{cmd}\t{p1}\t{p2}\t{p3}\t{p4}\t{lat:.8f}\t{lon:.8f}\t{alt}\t1")
    path.write_text("\n".join(lines) + "\n")
    return len(rows)


class MavProxy:
    def __init__(self, port: int, workdir: Path):
        self.p = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--mav20", f"--state-basedir={workdir}",
             "--default-modules=cmdlong,mode,param,wp,log,arm,rally,fence,misc"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            cwd=workdir)
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            self._q.put(line.rstrip("\n"))

    def send(self, cmd: str) -> None:
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def expect(self, text: str, timeout_s: float = 20.0) -> str:
        t_end = time.monotonic() + timeout_s
        for line in self.lines:
            if text in line:
                self.lines.remove(line)
                return line
        while time.monotonic() < t_end:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            if text in line:
                return line
            self.lines.append(line)
        raise AssertionError(f"MAVProxy never printed {text!r}; last lines: {self.lines[-15:]}")

    def kill(self) -> None:
        self.p.kill()
        self.p.wait(10)


_LAST: dict = {}


def _until(pred, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return
        time.sleep(0.05)
    mp, veh = _LAST.get("mp"), _LAST.get("veh")
    raise AssertionError(f"timed out waiting for {what}; MAVProxy: {mp.lines[-10:] if mp else ''}; "
                         f"vehicle: {list(veh.statustexts)[-5:] if veh else ''}")


@pytest.mark.slow
def test_mavproxy_mission_log_download_and_data_link_failsafe(tmp_path):
    n_items = _wpl(tmp_path / "mission.txt")
    with served_vehicle(speed=SPEED, log_dir=tmp_path / "vehicle_logs") as (port, holder):
        veh = holder["vehicle"]
        c = veh.commander
        mp = MavProxy(port, tmp_path)
        _LAST.update(mp=mp, veh=veh)
        try:
            mp.expect("online system 1", 30)
            mp.expect("parameters", 30)  # "Received N parameters": MAVProxy sets only names it has fetched
            for name, value in (("RTL_RETURN_ALT", 7), ("RTL_DESCEND_ALT", 3), ("NAV_ACC_RAD", 2),
                                ("NAV_DLL_ACT", 2), ("COM_DL_LOSS_T", DLL_S)):
                mp.send(f"param set {name} {value}")
            _until(lambda: veh.params["COM_DL_LOSS_T"] == DLL_S and veh.params["NAV_DLL_ACT"] == 2, 20, "params")
            mp.send(f"wp load {tmp_path / 'mission.txt'}")
            mp.expect(f"Loaded {n_items} waypoints in", 30)
            _until(lambda: len(c.mission.items) == n_items, 10, "mission stored")
            mp.send("wp list")
            mp.expect(f"Saved {n_items} waypoints to", 30)
            # MAVProxy 1.8.75's `mode MISSION` against PX4 hands pymavlink's px4_map tuple to set_mode_px4 where
            # it expects a number and sends nothing; its `long` command sends the same DO_SET_MODE PX4 expects
            mp.send("long DO_SET_MODE 1 4 4")  # custom mode, AUTO, MISSION
            _until(lambda: c.mode == FlightMode.MISSION, 10, "mission mode")
            mp.send("arm throttle")
            _until(lambda: c.armed, 10, "armed")
            _until(lambda: c.mode == FlightMode.RTL, 90, "RTL at the end of the mission")
            _until(lambda: not c.armed, 60, "landed and disarmed")
            assert [r.seq for r in c.mission.reached] == list(range(n_items))
            for r in c.mission.reached:
                if r.target_ned_m:
                    assert np.hypot(*(np.array(r.position_ned_m) - r.target_ned_m)[:2]) <= r.acceptance_m + 1e-6
            assert np.hypot(*(veh.state.position_ned_m - c.home_ned_m)[:2]) < 1.0

            holder["log_store"].wait()
            mp.send("log list")
            line = mp.expect("Log 0  numLogs 1", 20)
            size = int(line.split("size ")[1].split()[0])
            assert size == holder["log_store"].entries[0].size
            mp.send(f"log download 0 {tmp_path / 'flight.ulg'}")
            mp.expect("Finished downloading", 120)
            assert (tmp_path / "flight.ulg").read_bytes() == holder["log_store"].entries[0].path.read_bytes()

            # `takeoff 10`: 10 m AMSL is below home; PX4 climbs to MIS_TAKEOFF_ALT and says so
            mp.send("long DO_SET_MODE 1 4 3")  # AUTO.LOITER (hold)
            mp.send("arm throttle")
            _until(lambda: c.armed, 10, "armed again")
            mp.send("takeoff 10")
            mp.expect("Using minimum takeoff altitude", 20)
            _until(lambda: c.mode == FlightMode.HOLD and c.in_air
                   and abs(veh.state.position_ned_m[2] - (c.home_ned_m[2] - 2.5)) < 0.2, 30, "hold at 2.5 m")
        finally:
            mp.kill()  # the data link goes down with the ground station
        _until(lambda: c.mode == FlightMode.RTL, 30, "data-link failsafe RTL")
        t_fs = next(t for t, k, _ in c.failsafes.events if k == "dll")
        assert t_fs - c.failsafes.gcs_heartbeat_s == pytest.approx(DLL_S, abs=0.01)  # COM_DL_LOSS_T after the last one
        assert any(t == "Failsafe: Connection to ground station lost: returning" for _, _, t in veh.statustexts)
        _until(lambda: not c.armed, 60, "RTL landed")
        assert np.hypot(*(veh.state.position_ned_m - c.home_ned_m)[:2]) < 1.0
    from pyulog import ULog

    ulog = ULog(str(tmp_path / "flight.ulg"), ["vehicle_local_position"])
    lp = ulog.get_dataset("vehicle_local_position").data
    assert (-(lp["z"] - lp["z"][0])).max() == pytest.approx(7.0, abs=0.5)  # RTL_RETURN_ALT
    assert lp["x"].max() == pytest.approx(10.0, abs=1.5) and lp["y"].max() == pytest.approx(8.0, abs=1.5)
