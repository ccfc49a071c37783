"""ACRO from MANUAL_CONTROL on the real simulator backend: the sticks command body rates through PX4's
superexpo (half roll stick is ~80 deg/s, not half of 720), the collective is the throttle, and centred
sticks hold the attitude reached (no self-levelling, unlike STABILIZED)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from px4mix.frames import euler_from_quat
from px4mix.mavlink.manual import superexpo
from px4mix.mavlink.modes import FlightMode
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.vehicle import preset
from test_mavlink_failsafe import _fly_sticks, _takeoff, _vehicle


def test_superexpo_is_px4s():
    assert superexpo(1.0, 0.69, 0.7) == pytest.approx(1.0) and superexpo(-1.0, 0.69, 0.7) == pytest.approx(-1.0)
    assert superexpo(0.0, 0.69, 0.7) == 0.0
    # (1 - e) v + e v^3, times (1 - g) / (1 - |v| g): 0.25 -> 0.0883 * 0.3 / 0.825
    assert superexpo(0.25, 0.69, 0.7) == pytest.approx((0.31 * 0.25 + 0.69 * 0.25 ** 3) * 0.3 / 0.825, rel=1e-12)


def test_acro_sticks_command_body_rates_and_centred_sticks_hold_the_attitude():
    veh, client = _vehicle(SimBackend(preset("sih_quadx")))
    _takeoff(veh, client, 6.0)
    c = veh.commander
    hover = veh.params.get("MPC_THR_HOVER", 0.5)
    thr = int(round(1000 * hover))
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 5, 0)  # PX4 main mode 5: ACRO
    _fly_sticks(veh, client, 0.3, z=thr)
    assert c.mode == FlightMode.ACRO
    # half roll stick: superexpo(0.5) * 720 deg/s, held 0.3 s
    want_dps = 720.0 * superexpo(0.5, 0.69, 0.7)
    rates = []
    for _ in range(6):
        _fly_sticks(veh, client, 0.05, y=500, z=thr)
        rates.append(math.degrees(veh.state.angular_velocity_frd_radps[0]))
    assert want_dps == pytest.approx(80.2, abs=0.1)
    assert np.median(rates[2:]) == pytest.approx(want_dps, rel=0.15)  # the rate loop tracks it
    roll = math.degrees(euler_from_quat(veh.state.q_wxyz)[0])
    assert 15.0 < roll < 30.0  # ~80 deg/s for 0.3 s, minus the rate loop's rise
    # centred sticks: the rate goes to zero and the bank stays (STABILIZED would level it)
    _fly_sticks(veh, client, 0.25, z=thr)  # the rate loop stops the roll within ~0.1 s
    roll_stopped = math.degrees(euler_from_quat(veh.state.q_wxyz)[0])
    _fly_sticks(veh, client, 0.5, z=thr)
    roll_after = math.degrees(euler_from_quat(veh.state.q_wxyz)[0])
    assert abs(math.degrees(veh.state.angular_velocity_frd_radps[0])) < 3.0
    assert roll_stopped > roll and roll_after > 15.0 and roll_after == pytest.approx(roll_stopped, abs=2.0)
    client.command(mav.MAV_CMD_DO_SET_MODE, 1, 7, 0)  # STABILIZED with centred sticks: back to level
    _fly_sticks(veh, client, 1.5)
    assert abs(math.degrees(euler_from_quat(veh.state.q_wxyz)[0])) < 2.0
    # the heartbeat shows ACRO as PX4 encodes it (main mode 5 << 16)
    assert FlightMode.ACRO.custom_mode == 5 << 16 and FlightMode.from_main_sub(5, 0) == FlightMode.ACRO
