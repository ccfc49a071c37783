"""Test helpers for the MAVLink vehicle: a pymavlink client on a link, and a kinematic test double backend.

The kinematic backend is only for protocol-level unit tests (commands, parameters, streams, failsafes);
everything that claims the vehicle flies uses px4mix.mavlink.sim_backend on the real simulator.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from px4mix.frames import quat_from_euler
from px4mix.mavlink.backend import (AttitudeSetpoint, BackendState, IdleSetpoint, MotorSetpoint, PositionSetpoint,
                                    RatesSetpoint)
from px4mix.vehicle import preset


class KinematicBackend:
    """First-order position follower (tau 0.3 s, speed-limited); ground at down = 0."""

    def __init__(self, vehicle=None):
        self.vehicle = vehicle or preset("sih_quadx")
        self.applied: dict[str, float] = {}
        self.reset()

    @property
    def mixer_name(self) -> str:
        return "kinematic-test-double"

    def reset(self) -> None:
        self.s = BackendState(motor_commands=np.zeros(self.vehicle.rotor_count))
        self.sp = IdleSetpoint()
        self.armed = False

    def set_armed(self, armed: bool) -> None:
        self.armed = armed

    def set_setpoint(self, sp) -> None:
        self.sp = sp

    def params(self):
        return {"PXM_MIXER_KIND": 0}

    def set_param(self, name, value) -> bool:
        self.applied[name] = value
        return name == "THR_MDL_FAC"

    def step(self, dt: float) -> None:
        s = self.s
        s.t_s += dt
        sp = self.sp
        vel = np.zeros(3)
        if self.armed and isinstance(sp, PositionSetpoint):
            p_sp = np.array(sp.position_ned_m, dtype=float)
            v_ff = np.nan_to_num(np.array(sp.velocity_ned_mps, dtype=float))
            vel = np.where(np.isnan(p_sp), v_ff, (np.nan_to_num(p_sp) - s.position_ned_m) / 0.3 + v_ff)
            vel = np.clip(vel, -5.0, 5.0)
            if math.isfinite(sp.yaw_rad):
                s.q_wxyz = quat_from_euler(np.array([0.0, 0.0, sp.yaw_rad]))
        elif self.armed and isinstance(sp, (AttitudeSetpoint, RatesSetpoint)):
            vel = np.array([0.0, 0.0, -(sp.thrust - 0.5) * 4.0])
            if isinstance(sp, AttitudeSetpoint):
                s.q_wxyz = np.array(sp.q_wxyz)
        s.position_ned_m = s.position_ned_m + vel * dt
        if s.position_ned_m[2] >= 0.0:
            s.position_ned_m[2] = 0.0
            vel[2] = min(vel[2], 0.0)
        s.velocity_ned_mps = vel
        s.on_ground = s.position_ned_m[2] >= -1e-3
        if isinstance(sp, MotorSetpoint):
            s.motor_commands = np.array(sp.commands)
        else:
            s.motor_commands = np.full(self.vehicle.rotor_count, 0.5 if self.armed else 0.0)

    def state(self) -> BackendState:
        return self.s


class Client:
    """A pymavlink-speaking client on one end of a link (sysid 255, compid 190 like a GCS)."""

    def __init__(self, link, sysid: int = 255, compid: int = 190):
        self.link = link
        self.out = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.out.file = self
        self.inp = mav.MAVLink(None)
        self.inp.robust_parsing = True
        self.received: list = []
        self._last = b""

    def write(self, data: bytes) -> None:  # pymavlink "file"
        self._last = bytes(data)

    def pack(self, msg) -> bytes:
        self.out.send(msg)
        return self._last

    def send(self, msg) -> None:
        self.link.send(self.pack(msg))

    def poll(self) -> list:
        new = []
        for data, _ in self.link.recv(100000):
            for m in self.inp.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    new.append(m)
        self.received.extend(new)
        return new

    def of_type(self, name: str) -> list:
        return [m for m in self.received if m.get_type() == name]

    def command(self, cmd: int, *params: float, target_system: int = 1, target_component: int = 1) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(target_system, target_component, cmd, 0, *p))

    def statustexts(self) -> list[str]:
        """STATUSTEXTs received, chunks of one text (same non-zero id) joined back together."""
        out, parts = [], {}
        for m in self.of_type("STATUSTEXT"):
            text = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            if m.id == 0:
                out.append(text)
            else:
                if m.chunk_seq == 0:
                    parts[m.id] = len(out)
                    out.append("")
                out[parts.get(m.id, len(out) - 1)] += text
        return out

    def acks(self, cmd: int) -> list[int]:
        return [m.result for m in self.of_type("COMMAND_ACK") if m.command == cmd]


def run(vehicle, seconds: float, client: Client | None = None, dt: float = 0.004, t0=None) -> None:
    """Tick the vehicle for ``seconds`` of sim time (continuing its own clock), polling the client each tick."""
    t = getattr(vehicle, "_test_clock_s", 0.0)
    for _ in range(int(round(seconds / dt))):
        vehicle.tick(t, dt)
        t += dt
        if client is not None:
            client.poll()
    vehicle._test_clock_s = t


# --- a real vehicle (simulator backend) served over UDP on 127.0.0.1 in a background thread -------------------

import contextlib  # noqa: E402
import socket  # noqa: E402
import threading  # noqa: E402


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@contextlib.contextmanager
def served_vehicle(speed: float | None = 2.0, vehicle_name: str = "sih_quadx", realtime: bool = False,
                   signer=None, max_wall_s: float = 120.0, log_dir=None, **backend_kwargs):
    """Yield (client_port, holder) with holder['vehicle'] the MavlinkVehicle once it starts; the vehicle sends to
    127.0.0.1:client_port (the client listens there, as MAVSDK's udpin does)."""
    from px4mix.mavlink.server import make_clock, serve
    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.mavlink.transport import UdpLink

    port = free_udp_port()
    link = UdpLink("api", "127.0.0.1", 0, ("127.0.0.1", port)).open()
    log_store = None
    if log_dir is not None:  # armed-period ULogs served over MAVLink, as `px4mix serve` does
        from px4mix.mavlink.logfiles import LogStore

        log_store = LogStore(log_dir)
        backend_kwargs["record"] = True
    backend = SimBackend(preset(vehicle_name), **backend_kwargs)
    stop = threading.Event()
    holder: dict = {"link": link, "backend": backend, "port": port, "log_store": log_store}
    started = threading.Event()

    def on_start(v):
        holder["vehicle"] = v
        started.set()

    def target():
        holder["report"] = serve(backend, [link], clock=make_clock(realtime, speed), stop=stop, signer=signer,
                                 on_start=on_start, log_store=log_store)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    started.wait(10)
    try:
        yield port, holder
    finally:
        stop.set()
        th.join(10)
        link.close()
        assert not th.is_alive(), "vehicle loop did not stop"


def exact_baseline_artifact(vehicle):
    """The paper's sqrt baseline (eq. 10) solved exactly for a vehicle: per-rotor thrust T = P u (P the allocation
    pseudo-inverse), ESC command x = k0 + sqrt(k0^2 + T / (f T_max)) inverts rel_thrust = f x^2 + (1 - f) x.
    Needs THR_MDL_FAC f > 0 (quad500: 0.3). A model that flies the vehicle without any fitting, for loopback tests."""
    from px4mix.frames import GRAVITY_MPS2
    from px4mix.models.artifact import FORMAT, FORMAT_VERSION, MixerArtifact

    f, t_max = vehicle.thr_mdl_fac, vehicle.max_thrust_n
    assert f > 0
    P = vehicle.allocation_matrix()
    mu = np.array([vehicle.mass_kg * GRAVITY_MPS2, 0.0, 0.0, 0.0])
    sd = np.array([0.5 * vehicle.mass_kg * GRAVITY_MPS2, 0.3, 0.3, 0.05])
    k0 = -(1.0 - f) / (2.0 * f)
    A = P * sd[None, :] / (f * t_max)
    k1 = k0 ** 2 + P @ mu / (f * t_max)
    n = vehicle.rotor_count
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": "baseline", "n_motors": n, "features": [],
            "feature_map": "none",
            "normalisation": {"wrench_mean": mu.tolist(), "wrench_std": sd.tolist(), "feature_mean": [], "feature_std": []},
            "output": {"scale": 1.0, "offset": 0.0, "range": [0.0, 1.0], "units": "normalised ESC command"},
            "vehicle": {"name": vehicle.name}, "name": "exact_baseline"}
    return MixerArtifact(meta, {"A": A, "k0": np.full(n, k0), "k1": k1})


async def until(fn, pred, timeout_s: float, what: str):
    """Poll an async getter (e.g. a MAVSDK telemetry read) until pred(value) holds; return the value."""
    import asyncio
    import time

    t_end = time.monotonic() + timeout_s
    value = None
    while time.monotonic() < t_end:
        value = await fn()
        if pred(value):
            return value
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}; last value {value}")
