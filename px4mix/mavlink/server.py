"""``serve``: the vehicle loop wiring a backend, links, a clock and recorders together.

Each tick: receive (bounded per link), commander + backend step at the control rate, due telemetry out.
The loop ends after ``duration_s`` of simulated time, when ``stop`` is set, or on Ctrl-C; it never ends
because of what arrives on a link.
"""

from __future__ import annotations

import dataclasses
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
    for name, port, lo in (("api-port", cfg.api_port, 1), ("gcs-port", cfg.gcs_port, 0),
                           ("api-local-port", cfg.api_local_port, 0), ("gcs-local-port", cfg.gcs_local_port, 0)):
        if not lo <= int(port) <= 65535:
            raise ConfigError(f"--{name} {port} is not a UDP port ({lo}..65535{'; 0 = no GCS link' if lo == 0 and name == 'gcs-port' else ''})")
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


def make_clock(realtime: bool, speed: float | None, rate_hz: float = CONTROL_RATE_HZ, rt_priority: int | None = None):
    if realtime:
        return RealTimeClock(1.0 / rate_hz, rt_priority=rt_priority)
    return LockstepClock(1.0 / rate_hz, speed)


def serve(backend: VehicleBackend, links: Sequence[Link], *, clock=None, duration_s: float | None = None,
          signer: MessageSigner | None = None, recorder: Recorder | None = None,
          on_tick: Callable[[MavlinkVehicle, float], None] | None = None, stop: threading.Event | None = None,
          vehicle: MavlinkVehicle | None = None, on_start: Callable[[MavlinkVehicle], None] | None = None,
          log_store=None) -> ServeReport:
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
    veh = vehicle or MavlinkVehicle(backend, links, signer=signer, recorder=recorder, log_store=log_store)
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
        if veh.commander.armed and veh.log_store is not None:  # the armed period ends with the session
            veh.log_store.close_period(veh, clock.now_s)
        if veh.log_store is not None:
            veh.log_store.wait()
        veh.flush_links()  # what the last tick's hooks and the shutdown sent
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
    """Writes every received and sent message to a .tlog (px4mix.logs.tlog.writer.TlogWriter), atomically."""

    path: object
    _ctx: object = None
    _writer: object = None

    def __enter__(self) -> "SessionRecorder":
        from px4mix.logs.tlog.writer import TlogWriter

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


SDLOG_HIGH_RATE = (1 << 3) | (1 << 4)  # SDLOG_PROFILE bits: system identification, high rate
DEFAULT_PROFILE_MAX_HZ = 50.0  # SDLOG_PROFILE's default set: no topic above 50 Hz (PX4 logged_topics.cpp)


def log_rates_for_profile(profile: int | None) -> dict | None:
    """Topic rates of an on-board log: the simulator's high-rate set (fit for mixer fitting) with SDLOG_PROFILE's
    high-rate or system-identification bit (or no profile given), else every topic capped at 50 Hz."""
    from px4mix.sim.scenario import DEFAULT_LOG_RATES_HZ

    if profile is None or int(profile) & SDLOG_HIGH_RATE:
        return None
    return {k: min(v, DEFAULT_PROFILE_MAX_HZ) for k, v in DEFAULT_LOG_RATES_HZ.items()}


def write_session_ulog(path, backend, params: dict | None = None, *, tlog_path=None, trace=None,
                       log_rates_hz: dict | None = None) -> dict:
    """The session's simulator trace (or ``trace``, a slice of it) as a PX4 ULog (plus truth sidecar) through the
    simulator's own recorder (px4mix.sim.recorder.write_outputs); returns the written paths."""
    from px4mix.sim.recorder import write_outputs
    from px4mix.sim.scenario import Scenario
    from px4mix.sim.simulator import SimResult, truth_dict

    trace = backend.trace_arrays() if trace is None else trace
    if not trace or len(trace.get("t_s", ())) < 2:
        raise ConfigError("no recorded trace: create the SimBackend with record=True and run it")
    vehicle = backend.vehicle if params is None else backend.vehicle.with_params(**params)
    sc = Scenario(name="mavlink_session", vehicle=vehicle, mission=({"type": "hover", "duration_s": 1.0},),
                  effects=tuple(backend.effects), seed=backend.seed, physics=backend.physics,
                  description="px4mix serve / loopback-test session", source="px4mix.mavlink")
    if log_rates_hz is not None:
        sc = dataclasses.replace(sc, log_rates_hz=dict(log_rates_hz))
    result = SimResult(sc, trace, truth_dict(sc, backend.effects, backend.seed, backend.mixer_name), track=None)
    return write_outputs(result, path, tlog_path=tlog_path)


LOG_ROOT_HINT = "/fs/microsd/log"


def _install_stop_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGTERM and SIGINT end the loop cleanly (recordings completed), also when SIGINT was ignored because the
    process was started in the background; returns the function restoring the previous handlers."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = {}

    def handler(signum, frame):
        log.info("signal %d: stopping", signum)
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        old[sig] = signal.signal(sig, handler)

    def restore():
        for sig, h in old.items():
            signal.signal(sig, h)
    return restore


@dataclass(frozen=True)
class SessionOptions:
    vehicle: str = "sih_quadx"
    mixer: tuple[str, ...] = ("px4",)
    effects: str = ""
    realtime: bool = True
    speed: float | None = None  # lockstep: x real time; None or 0 = as fast as possible
    links: LinkConfig = field(default_factory=LinkConfig)
    duration_s: float | None = None
    record_dir: str | None = None
    signing_key: bytes | None = None
    seed: int = 0
    rt_priority: int | None = None  # SCHED_FIFO priority for the real-time loop (opt-in)


def serve_session(opts: SessionOptions, announce: Callable[[str], None] = lambda s: None) -> ServeReport:
    """Build vehicle, mixer, effects, links, signing and recorders from options and serve until done.
    ``announce`` receives the start-up lines (every address and port) and is how the CLI prints them."""
    from pathlib import Path

    from px4mix.mavlink.sim_backend import SimBackend
    from px4mix.sim.effects import parse_effects
    from px4mix.vehicle import load_vehicle

    vehicle = load_vehicle(opts.vehicle)
    kind, path = opts.mixer[0], (opts.mixer[1] if len(opts.mixer) > 1 else None)
    if len(opts.mixer) > 2:
        raise ConfigError(f"--mixer takes a kind and at most one directory, got {' '.join(opts.mixer)}")
    mixer, mk = make_mixer(kind, path, vehicle)
    effects = parse_effects(opts.effects) if opts.effects else []
    # always recorded: every armed period becomes a ULog served over MAVLink (log protocol and FTP)
    backend = SimBackend(vehicle, mixer=mixer, effects=effects, mixer_kind=mk, seed=opts.seed, record=True)
    if not opts.realtime and opts.duration_s is None:
        log.info("lockstep without --duration runs until interrupted")
    links = make_udp_links(opts.links)
    for ln in links:
        ln.open()
    signer = MessageSigner(opts.signing_key) if opts.signing_key else None
    speed = None if not opts.speed else opts.speed
    clock = make_clock(opts.realtime, speed, rt_priority=opts.rt_priority)
    announce(f"vehicle {vehicle.name} ({vehicle.rotor_count} rotors), mixer {backend.mixer_name}, "
             f"effects: {', '.join(e.name.value for e in effects) or 'none'}")
    announce(f"sysid 1 compid 1, MAVLink 2{', signing on' if signer else ''}, control loop {1 / clock.period_s:.0f} Hz, "
             f"clock {'real time' if opts.realtime else f'lockstep x{speed}' if speed else 'lockstep, as fast as possible'}")
    for ln in links:
        announce(f"link {ln.name}: bound udp {ln.bind_addr}:{ln.bind_port}, sending to udp {ln.remote[0]}:{ln.remote[1]}")
    announce(f"connect MAVSDK with udpin://{opts.links.remote_addr}:{opts.links.api_port}, "
             f"QGroundControl on udp port {opts.links.gcs_port}")
    record_dir = Path(opts.record_dir) if opts.record_dir else None
    recorder = SessionRecorder(record_dir / "session.tlog") if record_dir else None
    tmp = None
    if record_dir is not None:
        log_dir = record_dir / "log"
    else:
        import tempfile

        tmp = tempfile.TemporaryDirectory(prefix="px4mix-serve-logs-")
        log_dir = Path(tmp.name)
    from px4mix.mavlink.logfiles import LogStore

    log_store = LogStore(log_dir, keep_trace=record_dir is not None)
    announce(f"armed-period logs in {log_dir} (MAVLink log protocol and FTP {LOG_ROOT_HINT})")
    stop = threading.Event()
    restore = _install_stop_signals(stop)
    try:
        if recorder is not None:
            with recorder:
                report = serve(backend, links, clock=clock, duration_s=opts.duration_s, signer=signer,
                               recorder=recorder, stop=stop, log_store=log_store)
        else:
            report = serve(backend, links, clock=clock, duration_s=opts.duration_s, signer=signer, stop=stop,
                           log_store=log_store)
    finally:
        restore()
        for ln in links:
            ln.close()
        if tmp is not None:
            tmp.cleanup()
    if record_dir is not None:
        paths = write_session_ulog(record_dir / "session.ulg", backend)
        announce("recorded " + ", ".join(str(p) for p in [record_dir / "session.tlog", *paths.values()]))
    return report
