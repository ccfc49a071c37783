"""The one rule for whether a log's SIH_* parameters (PX4's simulator-in-hardware) describe the vehicle's physics.

Every PX4 log carries the SIH_* parameters, at PX4's defaults, whether or not anyone measured them; they are the
physics only where a simulator flew them. ``sih_physics`` decides from the log's parameters (and, where known, its
hardware / format / version, which only name px4mix's simulator):
- px4mix.sim (ULog ver_hw 'SIM' + 'px4mix' version, in-memory 'px4mix.sim', px4mix.gap.synthetic): SIH_* as
  logged, but its nominal plant has no SIH_KDV/SIH_KDW drag (rotor and frame drag are effects there);
- PX4's SIH (SYS_HITL = 2, an SIH airframe, or SIH_* changed from PX4's defaults on a PX4 parameter set): every
  SIH_* value is the simulated vehicle, SIH_KDV/SIH_KDW included;
- SIH_* without a flight controller's parameter set (no SYS_AUTOSTART, no SYS_HITL = 2): a simulator's description
  that is not PX4's; its mass, inertia, thrust and lag are the vehicle, its SIH_KDV/SIH_KDW not (PX4's SIH is the
  only simulator that applies them, and it logs SYS_AUTOSTART). px4mix.sim's .tlog is this case (a tlog carries no
  ver_hw), as its ULog is;
- anything else: a real vehicle, SIH_* describe nothing.
``sih_describes`` says which keys that makes the physics. VehicleDescription.stated / drag_stated and
px4mix.gap.nominal.classify_physics both answer from these two functions.
"""

from __future__ import annotations

import enum

# PX4 defaults (src/modules/simulation/simulator_sih/sih_params.c)
SIH_DEFAULTS: dict[str, float] = {
    "SIH_MASS": 1.0,  # kg
    "SIH_IXX": 0.025,  # kg m^2
    "SIH_IYY": 0.025,
    "SIH_IZZ": 0.030,
    "SIH_IXY": 0.0,
    "SIH_IXZ": 0.0,
    "SIH_IYZ": 0.0,
    "SIH_T_MAX": 5.0,  # N, max thrust per rotor
    "SIH_Q_MAX": 0.1,  # N m, max reaction torque per rotor
    "SIH_L_ROLL": 0.2,  # m, lateral arm
    "SIH_L_PITCH": 0.2,  # m, longitudinal arm
    "SIH_KDV": 0.1,  # N/(m/s), linear drag
    "SIH_KDW": 0.025,  # N m/(rad/s), angular drag
    "SIH_T_TAU": 0.05,  # s, motor time constant
}
# PX4 airframes that run SIH: HITL 1100 quad X, 1101 plane, 1102 tailsitter, 1103 standard VTOL; SITL 10040-10043
SIH_AIRFRAMES = frozenset({1100, 1101, 1102, 1103, 10040, 10041, 10042, 10043})
SIH_KEYS = ("SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ", "SIH_T_MAX", "SIH_Q_MAX", "SIH_L_ROLL", "SIH_L_PITCH",
            "SIH_KDV", "SIH_KDW", "SIH_T_TAU")
SIH_DRAG_KEYS = ("SIH_KDV", "SIH_KDW")
PX4MIX_FORMATS = ("synthetic",)


class PhysicsSource(str, enum.Enum):
    PX4_SIH = "px4_sih"  # PX4's SIH simulator: SIH_* are the physics
    PX4MIX_SIM = "px4mix_sim"  # px4mix's (or another non-PX4) simulator: SIH_* are the physics, without drag
    DESCRIPTION = "vehicle_description"  # a description the user gave
    REAL_VEHICLE = "real_vehicle"  # SIH_* describe nothing

    def __str__(self) -> str:
        return self.value


def is_px4mix_sim(hardware: str | None, version: str | None, source_format: str | None) -> bool:
    """px4mix.sim's recorder: hardware 'px4mix.sim' in memory, ULog ver_hw 'SIM' with ver_sw 'px4mix-<version>'."""
    hw = hardware or ""
    return (hw == "px4mix.sim" or (hw == "SIM" and "px4mix" in (version or ""))
            or (source_format or "") in PX4MIX_FORMATS)


def _at_default(key: str, value) -> bool:
    """A logged value at PX4's default (PX4 logs float32: 0.05 reads back as 0.0500000007)."""
    d = SIH_DEFAULTS[key]
    return abs(float(value) - d) <= 1e-6 * max(1.0, abs(d))


def sih_physics(params, hardware: str | None = None, source_format: str | None = None,
                version: str | None = None) -> tuple[PhysicsSource, str]:
    """Whether the log's SIH_* parameters describe the vehicle that flew, and why (module docstring)."""
    if is_px4mix_sim(hardware, version, source_format):
        return PhysicsSource.PX4MIX_SIM, (f"px4mix simulator log ({hardware or source_format}, {version or ''}): SIH_* "
                                          f"as logged; its nominal plant has no SIH_KDV/SIH_KDW drag")
    hitl = int(params.get("SYS_HITL", 0) or 0)
    autostart = int(params.get("SYS_AUTOSTART", 0) or 0)
    if hitl == 2:
        return PhysicsSource.PX4_SIH, "SYS_HITL = 2 (SIH): the SIH_* parameters are the simulated vehicle"
    if autostart in SIH_AIRFRAMES:
        return PhysicsSource.PX4_SIH, f"SIH airframe SYS_AUTOSTART = {autostart}: the SIH_* parameters are the vehicle"
    given = [k for k in SIH_KEYS if k in params]
    if given and "SYS_AUTOSTART" not in params:
        return PhysicsSource.PX4MIX_SIM, ("SIH_* given without a flight controller's parameter set (no SYS_AUTOSTART): "
                                          "a simulator's description, not PX4's SIH; its SIH_KDV/SIH_KDW drag is not "
                                          "assumed (px4mix.sim's tlogs)")
    changed = [k for k in given if not _at_default(k, params[k])]
    if changed:
        return PhysicsSource.PX4_SIH, (f"SIH_* changed from PX4 defaults ({', '.join(changed[:4])}"
                                       f"{'...' if len(changed) > 4 else ''}): they describe the simulated vehicle")
    why = "SIH_* at PX4 defaults" if given else "no SIH_* parameters"
    tag = f"SYS_HITL = {hitl}" if hitl else "not SIH/HITL"
    return PhysicsSource.REAL_VEHICLE, (f"real vehicle ({tag}, SYS_AUTOSTART = {autostart or '?'}, {why}): "
                                        f"mass, thrust, inertia and drag are not in the log")


def sih_describes(kind: PhysicsSource, key: str) -> bool:
    """Whether, for a log of this kind, its SIH_* parameter ``key`` is the vehicle's physics."""
    if not key.startswith("SIH_"):
        return False
    if kind == PhysicsSource.PX4_SIH:
        return True
    return kind == PhysicsSource.PX4MIX_SIM and key not in SIH_DRAG_KEYS
