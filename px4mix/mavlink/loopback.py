"""``px4mix loopback-test EXPORT_DIR``: fly the standard mission over real MAVLink three times (PX4's allocation,
the float model, the exported C through ctypes) and judge tracking and float-vs-C agreement in the loop.

Each run: a fresh simulated vehicle served on 127.0.0.1 UDP in accelerated lockstep, flown by
px4mix.mavlink.loopback_mission.MissionClient. In the C run the float model shadows the C kernel on the very
inputs the C kernel receives, so the reported difference is exactly what the exported code changes in the loop.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from px4mix.errors import ConfigError, InputFileError
from px4mix.mavlink.loopback_mission import LoopbackMission, MissionClient
from px4mix.mavlink.modes import MixerKind
from px4mix.mavlink.server import make_clock, serve
from px4mix.mavlink.sim_backend import SimBackend
from px4mix.mavlink.transport import UdpLink
from px4mix.mixing import MixerState

log = logging.getLogger(__name__)

RUNS = (MixerKind.PX4, MixerKind.MODEL, MixerKind.C)
ATT_RISE_S = 0.3  # s excluded at the start of each attitude step from the attitude tracking error


@dataclass(frozen=True)
class Tolerances:
    waypoint_rms_m: float = 0.6  # position tracking RMS while flying the waypoints at speed
    ground_effect_rms_m: float = 0.15  # height-hold RMS in the ground-effect hover (ground effect lifts ~5 cm)
    attitude_rms_deg: float = 2.0  # attitude-step tracking RMS after ATT_RISE_S of each step
    c_vs_float_max: float = 0.02  # max |C - float| ESC command (0..1) in the loop, on the same saturated inputs
    c_saturated_max: float = 0.10  # max fraction of cycles with a kernel input outside its calibrated box
    model_vs_px4_ratio: float = 2.0  # model waypoint RMS may be at most this times PX4's (+ 5 cm)


class ShadowMixer:
    """The C mixer in the slot, with the float model computed on the same inputs for comparison.

    The exported kernel saturates its inputs to the calibrated box by design, so the float model is evaluated on
    the inputs as the kernel saw them (``diffs``: what quantisation changes) and on the raw inputs (``raw_diffs``:
    quantisation plus saturation outside the calibrated envelope); ``saturated`` counts the cycles with any input
    outside the box.
    """

    def __init__(self, primary, artifact):
        self.primary, self.artifact = primary, artifact
        self.n_motors = primary.n_motors
        self.name = f"{primary.name}+shadow(model:{artifact.meta.get('name', artifact.kind)})"
        self.diffs: list[np.ndarray] = []
        self.raw_diffs: list[np.ndarray] = []
        self.saturated = 0

    def reset(self) -> None:
        self.primary.reset()
        self.diffs.clear()
        self.raw_diffs.clear()
        self.saturated = 0

    def mix(self, wrench_sp: np.ndarray, state: MixerState) -> np.ndarray:
        from px4mix.models.artifact import forward

        out = np.clip(np.asarray(self.primary.mix(wrench_sp, state), dtype=float), 0.0, 1.0)
        v = self.primary.inputs(wrench_sp, state)
        v_box = np.clip(v, self.primary.input_lo, self.primary.input_hi)
        n_x = len(self.artifact.features)
        for target, inputs in ((self.diffs, v_box), (self.raw_diffs, v)):
            x = inputs[None, 4:] if n_x else None
            target.append(out - forward(self.artifact, inputs[None, :4], x, clip=True)[0])
        self.saturated += int(self.primary.last_saturated)
        return out


@dataclass
class RunResult:
    kind: str
    mixer: str
    completed: bool
    failure: str | None
    sim_s: float
    wall_s: float
    waypoint_rms_m: float
    waypoint_max_m: float
    ground_effect_rms_m: float
    attitude_rms_deg: float
    c_vs_float_max: float | None = None
    c_vs_float_rms: float | None = None
    c_vs_float_raw_max: float | None = None  # including saturation outside the calibrated input box
    c_input_saturated_fraction: float | None = None
    motor_pwm: list = field(default_factory=list, repr=False)


@dataclass
class LoopbackReport:
    export_dir: str
    vehicle: str
    effects: list[str]
    mission: dict
    tolerances: dict
    runs: list[RunResult]
    checks: dict[str, bool]
    float_vs_c_telemetry_rms_us: float | None = None

    @property
    def passed(self) -> bool:
        return all(self.checks.values())

    def to_json(self) -> dict:
        d = asdict(self)
        for r in d["runs"]:
            r.pop("motor_pwm", None)
        d["passed"] = self.passed
        return d


def _rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.nanmean(x ** 2))) if x.size and np.isfinite(x).any() else math.nan


def _phase_errors(client: MissionClient) -> dict[str, float]:
    pos = client.samples.pos
    wp = np.array([np.linalg.norm(np.subtract(p, s)) for _, ph, p, s in pos if ph == "waypoints"])
    ge = np.array([p[2] - s[2] for _, ph, p, s in pos if ph == "ground_effect"])
    # attitude: roll/pitch error once each step has had ATT_RISE_S to rise (PX4's attitude loop time scale)
    settled = [(t0 + ATT_RISE_S, t1) for t0, t1 in client.samples.att_steps]
    att = np.array([np.degrees(np.max(np.abs(np.subtract(a[:2], s[:2])))) for t, ph, a, s in client.samples.att
                    if ph == "attitude_steps" and any(lo <= t <= hi for lo, hi in settled)])
    return {"waypoint_rms_m": _rms(wp), "waypoint_max_m": float(np.max(wp)) if wp.size else math.nan,
            "ground_effect_rms_m": _rms(ge), "attitude_rms_deg": _rms(att)}


def fly_mission(backend: SimBackend, mission: LoopbackMission, hover_thrust: float, speed: float | None = None):
    """One run over UDP on 127.0.0.1; returns (client, serve report)."""
    client = MissionClient(mission, backend.vehicle.rotor_count)
    client.hover_thrust = hover_thrust
    link = UdpLink("api", "127.0.0.1", 0, client.address).open()
    client.vehicle_addr = link.local_address
    try:
        report = serve(backend, [link], clock=make_clock(False, speed), on_tick=client.tick,
                       duration_s=mission.timeout_s + 1.0, stop=_DoneFlag(client))
    finally:
        link.close()
        client.close()
    return client, report


class _DoneFlag:
    """threading.Event-like stop flag that is set when the mission client has finished."""

    def __init__(self, client: MissionClient):
        self.client = client

    def is_set(self) -> bool:
        return self.client.done


def _hover_thrust(vehicle) -> float:
    """Normalised collective at hover for the attitude steps (thrust-linear: m g / (n T_max))."""
    return float(vehicle.hover_thrust_per_rotor_n() / vehicle.max_thrust_n)


def run_loopback(export_dir: str | Path, *, mission: LoopbackMission | None = None, vehicle=None,
                 effects: Sequence = (), tolerances: Tolerances = Tolerances(), out_dir: str | Path | None = None,
                 kinds: Sequence[MixerKind] = RUNS) -> LoopbackReport:
    from px4mix.models.mixer import ModelMixer
    from px4mix.vehicle import PRESETS, load_vehicle

    export_dir = Path(export_dir)
    if not (export_dir / "export.json").is_file():
        raise InputFileError(f"{export_dir}: not an export directory (no export.json)")
    model_dir = export_dir / "model"
    mission = mission or LoopbackMission()
    if vehicle is None:
        meta = json.loads((model_dir / "model.json").read_text()) if (model_dir / "model.json").is_file() else {}
        name = (meta.get("vehicle") or {}).get("name", "sih_quadx")
        vehicle = load_vehicle(name if name in PRESETS else "sih_quadx")
    runs: list[RunResult] = []
    pwm_by_kind: dict[str, list] = {}
    for kind in kinds:
        shadow = None
        if kind == MixerKind.PX4:
            mixer = None
        elif kind == MixerKind.MODEL:
            mixer = ModelMixer(model_dir)
        else:
            from px4mix.export.ctypes_mixer import CMixer

            from px4mix.models.artifact import load_artifact

            shadow = ShadowMixer(CMixer(export_dir), load_artifact(model_dir))
            mixer = shadow
        if mixer is not None and mixer.n_motors != vehicle.rotor_count:
            raise ConfigError(f"{export_dir}: model drives {mixer.n_motors} motors, vehicle {vehicle.name} has "
                              f"{vehicle.rotor_count}")
        backend = SimBackend(vehicle, mixer=mixer, effects=effects, mixer_kind=kind, record=out_dir is not None)
        client, rep = fly_mission(backend, mission, _hover_thrust(vehicle))
        errs = _phase_errors(client)
        r = RunResult(kind.value, backend.mixer_name, client.failed is None and client.done, client.failed,
                      rep.clock.sim_s, rep.clock.wall_s, **errs)
        if shadow is not None and shadow.diffs:
            d = np.abs(np.concatenate(shadow.diffs))
            r.c_vs_float_max, r.c_vs_float_rms = float(d.max()), _rms(d)
            r.c_vs_float_raw_max = float(np.abs(np.concatenate(shadow.raw_diffs)).max())
            r.c_input_saturated_fraction = shadow.saturated / len(shadow.diffs)
        pwm_by_kind[kind.value] = client.samples.motors
        runs.append(r)
        log.info("%s run: %s, waypoint RMS %.3f m, %.1f s simulated in %.1f s", kind.value,
                 "completed" if r.completed else f"FAILED ({r.failure})", r.waypoint_rms_m, r.sim_s, r.wall_s)
        if out_dir is not None:
            _write_run(Path(out_dir), kind.value, backend, client)
    report = LoopbackReport(str(export_dir), vehicle.name, [getattr(e, "name", str(e)).__str__() for e in effects],
                            asdict(mission), asdict(tolerances), runs, {})
    report.float_vs_c_telemetry_rms_us = _telemetry_diff(pwm_by_kind.get("model"), pwm_by_kind.get("c"))
    report.checks = _judge(runs, tolerances)
    if out_dir is not None:
        from px4mix.io import atomic_write_text

        atomic_write_text(Path(out_dir) / "loopback_report.json", json.dumps(report.to_json(), indent=1) + "\n")
    return report


def _telemetry_diff(a, b) -> float | None:
    """RMS difference (PWM us) of time-aligned ACTUATOR_OUTPUT_STATUS of two runs (same lockstep sim times)."""
    if not a or not b:
        return None
    ta = {round(t, 4): np.array(v) for t, v in a}
    common = [(ta[round(t, 4)], np.array(v)) for t, v in b if round(t, 4) in ta]
    if not common:
        return None
    return _rms(np.concatenate([x - y for x, y in common]))


def _judge(runs: list[RunResult], tol: Tolerances) -> dict[str, bool]:
    checks: dict[str, bool] = {}
    by = {r.kind: r for r in runs}
    for r in runs:
        checks[f"{r.kind}: mission completed"] = r.completed
        checks[f"{r.kind}: waypoint RMS <= {tol.waypoint_rms_m} m"] = r.waypoint_rms_m <= tol.waypoint_rms_m
        checks[f"{r.kind}: ground-effect RMS <= {tol.ground_effect_rms_m} m"] = \
            r.ground_effect_rms_m <= tol.ground_effect_rms_m
        checks[f"{r.kind}: attitude RMS <= {tol.attitude_rms_deg} deg"] = r.attitude_rms_deg <= tol.attitude_rms_deg
    if "px4" in by:
        for k in ("model", "c"):
            if k in by:
                limit = tol.model_vs_px4_ratio * by["px4"].waypoint_rms_m + 0.05
                checks[f"{k}: waypoint RMS <= {tol.model_vs_px4_ratio} x PX4 + 0.05 m"] = by[k].waypoint_rms_m <= limit
    if "c" in by and by["c"].c_vs_float_max is not None:
        checks[f"c: |C - float| <= {tol.c_vs_float_max} in the loop (same saturated inputs)"] = by["c"].c_vs_float_max <= tol.c_vs_float_max
        checks[f"c: inputs outside the calibrated box in <= {100 * tol.c_saturated_max:g} % of cycles"] = \
            by["c"].c_input_saturated_fraction <= tol.c_saturated_max
    return checks


def _write_run(out_dir: Path, kind: str, backend: SimBackend, client: MissionClient) -> None:
    from px4mix.mavlink.server import write_session_ulog

    out_dir.mkdir(parents=True, exist_ok=True)
    write_session_ulog(out_dir / f"loopback_{kind}.ulg", backend)


def format_report(rep: LoopbackReport) -> str:
    lines = [f"loopback-test {rep.export_dir} on {rep.vehicle} (effects: {', '.join(rep.effects) or 'none'})",
             f"{'run':6} {'mixer':34} {'done':5} {'wp RMS m':>9} {'wp max m':>9} {'GE RMS m':>9} {'att RMS':>8} "
             f"{'|C-f| max':>10} {'sim s':>6} {'wall s':>7}"]
    for r in rep.runs:
        cf = f"{r.c_vs_float_max:.2e}" if r.c_vs_float_max is not None else "-"
        lines.append(f"{r.kind:6} {r.mixer[:34]:34} {str(r.completed):5} {r.waypoint_rms_m:9.3f} {r.waypoint_max_m:9.3f} "
                     f"{r.ground_effect_rms_m:9.3f} {r.attitude_rms_deg:8.2f} {cf:>10} {r.sim_s:6.1f} {r.wall_s:7.1f}")
        if r.failure:
            lines.append(f"       failure: {r.failure}")
    for r in rep.runs:
        if r.c_input_saturated_fraction is not None:
            lines.append(f"C kernel inputs outside the calibrated box in {100 * r.c_input_saturated_fraction:.2f} % of "
                         f"cycles; |C - float| there (float unsaturated) up to {r.c_vs_float_raw_max:.3g}")
    if rep.float_vs_c_telemetry_rms_us is not None:
        lines.append(f"float vs C motor outputs over MAVLink (time-aligned): RMS {rep.float_vs_c_telemetry_rms_us:.2f} us")
    for name, ok in rep.checks.items():
        lines.append(f"  [{'PASS' if ok else 'FAIL'}] {name}")
    lines.append("PASSED" if rep.passed else "FAILED")
    return "\n".join(lines)
