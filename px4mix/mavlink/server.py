"""``serve``: the vehicle loop wiring a backend, links, a clock and recorders together.

Each tick: receive (bounded per link), commander + backend step at the control rate, due telemetry out.
The loop ends after ``duration_s`` of simulated time, when ``stop`` is set, or on Ctrl-C; it never ends
because of what arrives on a link.
"""

from __future__ import annotations

import ipaddress
import logging
import threading
from dataclasses import dataclass, field
from typing import Callable, Sequence

from px4mix.errors import ConfigError
from px4mix.mavlink.backend import VehicleBackend
from px4mix.mavlink.clock import ClockStats, LockstepClock, RealTimeClock
from px4mix.mavlink.signing import MessageSigner
from px4mix.mavlink.transport import Link, UdpLink
from px4mix.mavlink.vehicle import MavlinkVehicle, Recorder, VehicleStats

log = logging.getLogger(__name__)

CONTROL_RATE_HZ = 250.0  # PX4 SIH / rate-loop rate the vehicle runs at

# PX4 SITL ports (ROMFS px4-rc.mavlinksitl): API link binds 14580 -> 14540, GCS link binds 18570 -> 14550.
API_REMOTE_PORT = 14540
API_LOCAL_PORT = 14580
GCS_REMOTE_PORT = 14550
GCS_LOCAL_PORT = 18570


@dataclass(frozen=True)
class LinkConfig:
    bind_addr: str = "127.0.0.1"
    api_port: int = API_REMOTE_PORT  # where the API client (MAVSDK) listens
    gcs_port: int = GCS_REMOTE_PORT  # where the ground station listens
    api_local_port: int = API_LOCAL_PORT
    gcs_local_port: int = GCS_LOCAL_PORT
    remote_addr: str = "127.0.0.1"  # where the clients are
    allow_non_loopback: bool = False


def make_udp_links(cfg: LinkConfig) -> list[UdpLink]:
    """The API and GCS links (not opened). Any non-loopback address needs ``allow_non_loopback``."""
    for what, addr in (("bind", cfg.bind_addr), ("remote", cfg.remote_addr)):
        try:
            ip = ipaddress.ip_address(addr)
        except ValueError:
            raise ConfigError(f"--{what} '{addr}' is not an IPv4 address") from None
        if not ip.is_loopback and not cfg.allow_non_loopback:
            raise ConfigError(f"--{what} {addr} is not a loopback address; pass --allow-remote to expose the vehicle")
    for name, port in (("api-port", cfg.api_port), ("gcs-port", cfg.gcs_port), ("api-local-port", cfg.api_local_port),
                       ("gcs-local-port", cfg.gcs_local_port)):
        if not 0 <= int(port) <= 65535:
            raise ConfigError(f"--{name} {port} is not a UDP port")
    links = [UdpLink("api", cfg.bind_addr, cfg.api_local_port, (cfg.remote_addr, cfg.api_port))]
    if cfg.gcs_port:
        links.append(UdpLink("gcs", cfg.bind_addr, cfg.gcs_local_port, (cfg.remote_addr, cfg.gcs_port)))
    return links


@dataclass
class ServeReport:
    clock: ClockStats
    vehicle: VehicleStats
    links: dict = field(default_factory=dict)

    def summary(self) -> str:
        c, v = self.clock, self.vehicle
        return (f"{c.sim_s:.1f} s simulated in {c.wall_s:.1f} s ({c.speed:.2f}x), {c.ticks} ticks, "
                f"missed deadlines {c.missed_deadlines} ({100 * c.missed_fraction:.2f} %), "
                f"rx {v.messages} msgs ({v.bad_data} bad, {v.unknown_ids} unknown, {v.other_target} other target, "
                f"{v.signing_rejected} signing rejected)")


def make_clock(realtime: bool, speed: float | None, rate_hz: float = CONTROL_RATE_HZ):
    if realtime:
        return RealTimeClock(1.0 / rate_hz)
    return LockstepClock(1.0 / rate_hz, speed)


def serve(backend: VehicleBackend, links: Sequence[Link], *, clock=None, duration_s: float | None = None,
          signer: MessageSigner | None = None, recorder: Recorder | None = None,
          on_tick: Callable[[MavlinkVehicle, float], None] | None = None, stop: threading.Event | None = None,
          vehicle: MavlinkVehicle | None = None, on_start: Callable[[MavlinkVehicle], None] | None = None) -> ServeReport:
    """Run the vehicle until ``duration_s`` simulated seconds, ``stop`` or KeyboardInterrupt.

    UDP links are opened here (and closed at the end) if they are not open yet. ``on_tick(vehicle, t_s)`` runs
    after each tick in the loop's thread (used by loopback-test's client and by the benchmarks).
    """
    clock = clock or RealTimeClock(1.0 / CONTROL_RATE_HZ)
    opened = []
    for link in links:
        if isinstance(link, UdpLink) and link.fileno() < 0:
            link.open()
            opened.append(link)
    veh = vehicle or MavlinkVehicle(backend, links, signer=signer, recorder=recorder)
    if on_start is not None:
        on_start(veh)
    dt = clock.period_s
    try:
        clock.start()
        while True:
            t = clock.now_s
            if duration_s is not None and t >= duration_s - 1e-9:
                break
            if stop is not None and stop.is_set():
                break
            veh.tick(t, dt)
            if on_tick is not None:
                on_tick(veh, t)
            clock.wait_next()
    except KeyboardInterrupt:
        log.info("interrupted at t=%.2f s", clock.now_s)
    finally:
        for link in opened:
            link.close()
    return ServeReport(clock.stats(), veh.stats, {ln.name: ln.stats for ln in links})


# --- a whole session from user-level options (what `px4mix serve` calls) ---------------------------------------

def make_mixer(kind: str, path: str | None, vehicle):
    """(mixer or None for PX4's allocation, MixerKind) from ``--mixer px4 | model DIR | c EXPORT_DIR``."""
    from px4mix.mavlink.modes import MixerKind

    try:
        mk = MixerKind(kind)
    except ValueError:
        raise ConfigError(f"--mixer must be px4, model DIR or c EXPORT_DIR, got '{kind}'") from None
    if mk == MixerKind.PX4:
        if path:
            raise ConfigError("--mixer px4 takes no directory")
        return None, mk
    if not path:
        raise ConfigError(f"--mixer {kind} needs a directory")
    if mk == MixerKind.MODEL:
        from px4mix.models.mixer import ModelMixer

        return ModelMixer(path), mk
    try:
        from px4mix.export.ctypes_mixer import CMixer
    except ImportError as e:
        raise ConfigError(f"--mixer c needs px4mix.export.ctypes_mixer.CMixer, which is not available: {e}") from None
    return CMixer(path), mk


@dataclass
class SessionRecorder:
    """Writes every received and sent message to a .tlog (px4mix.logs.tlog_writer.TlogWriter), atomically."""

    path: object
    _ctx: object = None
    _writer: object = None

    def __enter__(self) -> "SessionRecorder":
        from px4mix.logs.tlog_writer import TlogWriter

        self._ctx = TlogWriter.create(self.path, dialect="common")
        self._writer = self._ctx.__enter__()
        return self

    def __call__(self, t_s: float, direction: str, msg) -> None:
        if direction == "rx":
            self._writer.write_packet(bytes(msg.get_msgbuf()), t_s, mtype=msg.get_type())
        else:
            self._writer.write(msg, t_s)

    def __exit__(self, *exc) -> None:
        self._ctx.__exit__(*exc)


def write_session_ulog(path, backend, params: dict | None = None, *, tlog_path=None) -> dict:
    """The session's simulator trace as a PX4 ULog (plus truth sidecar) through the simulator's own recorder
    (px4mix.sim.recorder.write_outputs); returns the written paths."""
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import Scenario
    from px4mix.sim.simulator import SimResult, truth_dict

    trace = backend.trace_arrays()
    if not trace or len(trace.get("t_s", ())) < 2:
        raise ConfigError("no recorded trace: create the SimBackend with record=True and run it")
    vehicle = backend.vehicle if params is None else backend.vehicle.with_params(**params)
    sc = Scenario(name="mavlink_session", vehicle=vehicle, mission=({"type": "hover", "duration_s": 1.0},),
                  effects=tuple(backend.effects), seed=backend.seed, physics=backend.physics,
                  description="px4mix serve / loopback-test session", source="px4mix.mavlink")
    result = SimResult(sc, trace, truth_dict(sc, backend.effects, backend.seed, backend.mixer_name), track=None)
    return write_outputs(result, path, tlog_path=tlog_path)
