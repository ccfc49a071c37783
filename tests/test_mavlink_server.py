"""serve_session / `px4mix serve`: addresses, recording, clocks, and parameters that change the simulation."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix import cli
from px4mix.errors import ConfigError
from px4mix.logs import read_log
from px4mix.mavlink.backend import PositionSetpoint
from px4mix.mavlink.clock import LockstepClock, RealTimeClock
from px4mix.mavlink.server import LinkConfig, SessionOptions, make_udp_links, serve_session
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.mavlink.transport import memory_link_pair
from px4mix.mavlink.vehicle import MavlinkVehicle
from px4mix.sim.motors import hover_command
from px4mix.vehicle import preset
from test_mavlink_support import Client, free_udp_port


def test_only_loopback_unless_allowed():
    with pytest.raises(ConfigError, match="not a loopback"):
        make_udp_links(LinkConfig(bind_addr="0.0.0.0"))
    with pytest.raises(ConfigError, match="not a loopback"):
        make_udp_links(LinkConfig(remote_addr="192.168.1.10"))
    links = make_udp_links(LinkConfig(bind_addr="0.0.0.0", allow_non_loopback=True))
    assert [ln.name for ln in links] == ["api", "gcs"] and links[0].fileno() == -1  # nothing opened yet
    with pytest.raises(ConfigError, match="not a UDP port"):
        make_udp_links(LinkConfig(api_port=70000))


def test_serve_cli_prints_every_port_and_records_tlog_and_ulog(tmp_path, capsys):
    api, gcs = free_udp_port(), free_udp_port()
    rc = cli.main(["serve", "--speed", "0", "--duration", "2", "--api-port", str(api), "--gcs-port", str(gcs),
                   "--api-local-port", "0", "--gcs-local-port", "0", "--record", str(tmp_path),
                   "--effects", "ground_effect"])
    out = capsys.readouterr().out
    assert rc == 0
    assert f"sending to udp 127.0.0.1:{api}" in out and f"sending to udp 127.0.0.1:{gcs}" in out
    assert "bound udp 127.0.0.1:" in out and "sysid 1 compid 1" in out and "ground_effect" in out
    tlog = read_log(tmp_path / "session.tlog")
    ulog = read_log(tmp_path / "session.ulg")
    assert ulog.duration_s == pytest.approx(2.0, abs=0.05)
    assert tlog.duration_s > 1.5
    pos = ulog["position_ned"].values
    assert np.allclose(pos[:, 2], -0.08, atol=0.1)  # disarmed on the ground all session
    assert cli.main(["serve", "--bind", "10.1.2.3", "--duration", "1"]) == 6
    assert cli.main(["serve", "--mixer", "model", "--duration", "1"]) == 6


def test_serve_session_with_signing_key_announces_it(tmp_path):
    lines = []
    rep = serve_session(SessionOptions(realtime=False, speed=0, duration_s=0.5, signing_key=bytes(range(32)),
                                       links=LinkConfig(api_port=free_udp_port(), gcs_port=0, api_local_port=0)),
                        announce=lines.append)
    assert any("signing on" in ln for ln in lines) and rep.clock.ticks == 125


def test_realtime_clock_holds_250hz_and_counts_deadlines():
    clk = RealTimeClock(0.004)
    clk.start()
    for _ in range(250):
        clk.wait_next()
    st = clk.stats()
    assert st.sim_s == pytest.approx(1.0)
    assert st.wall_s == pytest.approx(1.0, abs=0.15)  # shared machine: loose bound
    assert st.missed_fraction < 0.5  # loaded shared machine; bench_mavlink.py measures this properly
    clk2 = RealTimeClock(0.004)
    clk2.start()
    for _ in range(20):
        time.sleep(0.006)  # work longer than the period: every tick misses
        clk2.wait_next()
    assert clk2.stats().missed_deadlines >= 19


def test_lockstep_clock_paces_at_speed():
    clk = LockstepClock(0.004, speed=4.0)
    clk.start()
    for _ in range(250):
        clk.wait_next()
    st = clk.stats()
    assert st.sim_s == pytest.approx(1.0) and st.speed == pytest.approx(4.0, rel=0.25)
    with pytest.raises(ConfigError):
        LockstepClock(0.004, speed=-1)


def test_param_set_thr_mdl_fac_changes_the_output_linearisation_not_the_motors():
    """sih_quadx motors are linear (true f = 0). PARAM_SET THR_MDL_FAC=0.5 makes PX4's output driver apply the sqrt
    inverse: in hover the ESC command stays at the physical hover command, while the thrust-linear allocator demand
    drops to f x^2 + (1 - f) x of it, as PX4 with a mis-set THR_MDL_FAC would do."""
    v = preset("sih_quadx")
    a, b = memory_link_pair()
    backend = SimBackend(v)
    veh = MavlinkVehicle(backend, [a])
    client = Client(b)
    backend.set_armed(True)  # the backend flown directly; the vehicle only answers the PARAM_SET

    def hover(seconds):
        for _ in range(int(seconds / 0.004)):
            backend.set_setpoint(PositionSetpoint((0.0, 0.0, -2.0), (0.0, 0.0, 0.0), 0.0))
            backend.step(0.004)

    hover(6.0)
    x_hover = hover_command(v.mass_kg, 4, v.max_thrust_n, 0.0, 9.80665)
    assert np.allclose(backend.esc_cmd, x_hover, atol=2e-3)
    assert np.allclose(backend.px4_mixer.last_demand, x_hover, atol=2e-3)
    client.send(mav.MAVLink_param_set_message(1, 1, b"THR_MDL_FAC", 0.5, mav.MAV_PARAM_TYPE_REAL32))
    veh.receive(6.0)  # only the MAVLink side: the backend keeps being flown directly
    client.poll()
    assert client.of_type("PARAM_VALUE")[-1].param_value == pytest.approx(0.5)
    hover(6.0)
    assert np.allclose(backend.esc_cmd, x_hover, atol=2e-3)  # physics unchanged: same ESC command holds hover
    assert np.allclose(backend.px4_mixer.last_demand, 0.5 * x_hover ** 2 + 0.5 * x_hover, atol=2e-3)


def test_param_set_controller_gain_is_applied():
    backend = SimBackend(preset("sih_quadx"))
    assert backend.set_param("MPC_XY_P", 1.5) and backend.ctrl.g.pos_p_xy == 1.5
    assert backend.set_param("MPC_TILTMAX_AIR", 30.0) and backend.ctrl.g.tilt_max_rad == pytest.approx(np.radians(30))
    with pytest.raises(ConfigError):
        backend.set_param("MC_ROLL_P", -1.0)
    assert backend.set_param("SIH_MASS", 2.0) is False  # stored, no effect on the running simulation


def test_rt_priority_is_validated():
    with pytest.raises(ConfigError, match="1..99"):
        RealTimeClock(0.004, rt_priority=0)
    with pytest.raises(ConfigError, match="1..99"):
        RealTimeClock(0.004, rt_priority=100)


def test_sim_backend_reproduces_simulate_step_for_step():
    """The step-wise adapter against the reference path: px4mix.sim.simulate on a takeoff / hover / waypoint
    mission with ground effect. Feeding the compiled mission setpoints one by one (idle when the simulator idles)
    must give the same trajectory and ESC commands."""
    from px4mix.sim import scenario_from_dict, simulate
    from px4mix.sim.effects import parse_effects
    from px4mix.mavlink.backend import IdleSetpoint

    sc = scenario_from_dict({"vehicle": "quad500", "mission": [
        {"type": "takeoff", "height_m": 1.0, "duration_s": 2.0}, {"type": "hover", "duration_s": 0.5},
        {"type": "waypoints", "points": [[2.0, 1.0, 1.0]], "speed_mps": 2.0, "pause_s": 0.5}],
        "effects": [{"name": "ground_effect"}]})
    ref = simulate(sc, record_log=False)
    tr, track = ref.trace, ref.track
    b = SimBackend(sc.vehicle, effects=parse_effects("ground_effect"), physics=sc.physics)
    dt = 1.0 / sc.physics.controller_rate_hz
    arm_at = 0.5 * sc.physics.idle_s
    ground_sp = b.plant.ground_down[0] - 0.02
    pos, esc = [], []
    for k in range(track.pos_ned_m.shape[0]):
        b.set_armed(k * dt >= arm_at)
        on_ground_sp = bool(b.plant.contact[0]) and track.pos_ned_m[k, 2] >= ground_sp
        sp = PositionSetpoint(tuple(track.pos_ned_m[k]), tuple(track.vel_ned_mps[k]), float(track.yaw_rad[k]),
                              tuple(track.acc_ned_mps2[k]))
        b.set_setpoint(IdleSetpoint(cascade_setpoint=sp) if on_ground_sp else sp)
        b.step(dt)
        pos.append(b.plant.pos[0].copy())
        esc.append(b.esc_cmd[0].copy())
    pos, esc = np.array(pos), np.array(esc)
    assert np.abs(pos - tr["pos_ned_m"]).max() < 1e-9
    assert np.abs(esc - tr["esc_cmd"]).max() < 1e-9
    assert tr["pos_ned_m"][-1, 0] == pytest.approx(2.0, abs=0.1)  # and it did fly the mission
