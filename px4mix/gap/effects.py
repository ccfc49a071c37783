"""Library of unmodelled effects as physically signed regressors on the one-step residual.

Each effect yields candidates: residual_model = offset + X @ theta, with X (N, 6, k) in residual units (channels
of px4mix.gap.residuals.CHANNELS), sign constraints per column, and grid parameters fixed per candidate (motor,
time constant, delay, onset). Time-localised faults (a motor losing efficiency mid-flight, a payload dropped)
are candidates whose columns switch on at an onset found by a change-point scan (px4mix.gap.onset).
Formulas follow REFERENCE.md section 6; where a formula family is uncertain
(ground-effect law, drag law) the regressors span the family instead of committing to one member, so the
diagnoser is not tuned to its own simulator's exact formula.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from px4mix.gap.nominal import NominalModel
from px4mix.gap.residuals import GapData, shift_later


class EffectName(str, enum.Enum):
    GROUND_EFFECT = "ground_effect"
    ROTOR_DRAG = "rotor_drag"
    WIND = "wind"
    BATTERY_SAG = "battery_sag"
    MOTOR_WEAK = "motor_weak"
    COM_OFFSET = "com_offset"
    MOTOR_LAG = "motor_lag"
    ACTUATOR_DELAY = "actuator_delay"
    THRUST_SCALE = "thrust_scale"
    FRAME_DRAG = "frame_drag"
    BLADE_FLAPPING = "blade_flapping"
    MASS_CHANGE = "mass_change"
    TRANSLATIONAL_LIFT = "translational_lift"

    def __str__(self) -> str:
        return self.value


@dataclass
class Candidate:
    effect: EffectName
    X: np.ndarray | None  # (N, 6, k) raw (unfiltered) regressors; None once released (see columns())
    names: tuple[str, ...]  # linear parameter names
    sign: tuple[int, ...]  # +1: theta >= 0, -1: theta <= 0, 0: free
    n_params: int  # linear + grid parameters, counted in BIC
    fixed: dict = field(default_factory=dict)  # grid parameters of this candidate
    # (N, 6) raw fixed part of a grid effect, made on demand: kept for every grid point (37 on a 3-minute log) they
    # were 2 MB each, and only the few the selected set uses are ever read again
    offset_of: Callable[[], np.ndarray] | None = None
    physical: Callable[[np.ndarray], dict] | None = None  # theta -> physical parameters
    grid: str | None = None  # name of the 1-D grid parameter (refined by a parabola through the SSE profile)
    onset_s: float | None = None  # log time the columns switch on (None: the effect is there throughout)
    onset_ci: dict | None = None  # {"std", "ci95", "method"} of the onset from its change-point profile
    # the offset as prepare_stats keeps it (low-passed, on GapData.scored_rows, noise-weighted): handed over once
    # by the builder, which made it anyway to choose the variant, and remade by scored_offset_of where released
    scored_offset: np.ndarray | None = field(default=None, repr=False)
    scored_offset_of: Callable[[], np.ndarray] | None = field(default=None, repr=False)
    remake: Callable[[], Candidate] | None = field(default=None, repr=False)  # its builder run again

    @property
    def n_linear(self) -> int:
        return len(self.names)

    @property
    def offset(self) -> np.ndarray | None:
        return None if self.offset_of is None else self.offset_of()

    def columns(self) -> np.ndarray:
        """(N, 6, k) raw regressors. prepare_stats keeps only their low-passed copy (the raw ones were 57 MB on a
        3-minute log, and only the selected set's few are read again): those are remade by the effect's builder,
        which is deterministic in (data, model), and kept."""
        if self.X is None:
            self.X = self.remake().X
        return self.X

    def predict(self, theta: np.ndarray) -> np.ndarray:
        X = self.columns()
        out = np.zeros(X.shape[:2]) if self.offset_of is None else self.offset
        if self.n_linear:
            out += np.einsum("nck,k->nc", X, theta)
        return out


def _per_motor_terms(data: GapData, J: np.ndarray, thrust: np.ndarray | None = None) -> np.ndarray:
    """(N, 6, n): residual-channel contribution of each rotor's thrust."""
    T = data.thrust_nom_n if thrust is None else thrust
    return T[:, None, :] * J[None, :, :]


def _body(data: GapData, v_ned: np.ndarray) -> np.ndarray:
    return np.einsum("nji,nj->ni", data.R_frd2ned, v_ned)


def thrust_scale(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Every rotor's thrust off by one factor, throughout or from an onset (a thrust loss or gain mid-flight: a
    damaged prop set, a voltage step); the onset candidate pays one more parameter."""
    from px4mix.gap.onset import onset_candidate

    J = model.thrust_jacobian
    x = data.thrust_nom_n @ J.T
    phys = lambda th: {"thrust_scale": 1.0 + th[0], "equivalent_mass_kg": model.mass_kg / (1.0 + th[0])}  # noqa: E731
    cands = [Candidate(EffectName.THRUST_SCALE, x[:, :, None], ("eps",), (0,), 1, physical=phys)]
    for sign in (-1, 1):
        on = onset_candidate(data, x, side="after", sign=sign)
        if on is not None:
            X, t_on, ci = on
            cands.append(Candidate(EffectName.THRUST_SCALE, X, ("eps",), (sign,), 2, physical=phys, onset_s=t_on,
                                   onset_ci=ci))
    return cands, None


def battery_sag(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    v = data.battery_v
    good = data.ok & np.isfinite(v)
    if good.mean() < 0.8 * data.ok.mean():
        return [], "battery voltage not logged"
    v_ref = model.vehicle.battery.v_full_v  # n * BAT1_V_CHARGED: PX4's compensation reference
    span = np.nanpercentile(v[good], 95) - np.nanpercentile(v[good], 5)
    if span < 0.01 * v_ref:
        return [], f"battery voltage spans only {span:.2f} V (< 1 % of {v_ref:.1f} V): sag not observable"
    vf = np.where(np.isfinite(v), v, np.nanmedian(v[good]))
    Jt = data.thrust_nom_n @ model.thrust_jacobian.T
    # thrust at fixed command ~ V / V_ref (REFERENCE.md s6): T = T_nom (1 + b (V/V_ref - 1) + c)
    X = np.stack([Jt * (vf / v_ref - 1.0)[:, None], Jt], axis=2)
    phys = lambda th: {"voltage_exponent": th[0], "thrust_scale_at_v_ref": 1.0 + (th[1] if th.size > 1 else 0.0),  # noqa: E731
                       "v_ref_v": v_ref}
    # the thrust curve as described holds at V_ref (c = 0): the voltage's level and its sag under load both come
    # from the logged voltage, one parameter (a thrust error is constant, the sag follows the load and the pack);
    # and with a thrust-coefficient error on top (c free), which must earn its extra parameter
    return [Candidate(EffectName.BATTERY_SAG, X[:, :, :1], ("b",), (1,), 1, physical=phys),
            Candidate(EffectName.BATTERY_SAG, X, ("b", "c"), (1, 0), 2, physical=phys)], None


def ground_effect(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    R = model.rotor_radius_m
    h = data.height_m
    good = data.ok & np.isfinite(h)
    if good.mean() < 0.5 * data.ok.mean():
        return [], "height above ground unknown"
    low = np.sum(good & (h < 4 * R)) * data.dt_s
    if low < 3.0:
        return [], f"only {low:.1f} s below 4 rotor radii ({4 * R:.2f} m): ground effect not observable"
    # each rotor at its own height: h_i = h - (R_frd2ned p_i)_down, so tilt near the ground makes a moment
    p_down = np.einsum("nj,ij->ni", data.R_frd2ned[:, 2, :], model.vehicle.rotor_positions_frd_m)
    h_rot = np.where(np.isfinite(h), h, 1e3)[:, None] - p_down
    hz = np.maximum(h_rot, 0.5 * R) / R  # (N, n) in rotor radii, clamped like the formulas
    # nonnegative decaying family spanning Cheeseman-Bennett (fast, ~(R/4z)^2) to Sanchez-Cuevas (slow, +3 % at 5R)
    scales = (1.0, 2.0, 4.0)
    J = model.thrust_jacobian
    X = np.stack([(data.thrust_nom_n * np.exp(-(hz - 0.5) / s)) @ J.T for s in scales], axis=2)

    def phys(th):
        out = {}
        for zr in (1.0, 2.0, 5.0):
            b = np.exp(-(zr - 0.5) / np.array(scales))
            out[f"thrust_increase_at_{zr:g}R"] = float(b @ th)
        return out

    return [Candidate(EffectName.GROUND_EFFECT, X, tuple(f"k_{s:g}R" for s in scales), (1, 1, 1), 3,
                      physical=phys)], None


def _drag_columns(data: GapData, model: NominalModel) -> np.ndarray:
    """(N, 6, 2) drag regressors, body axes: rotor H-force -sum_i omega_i v_perp (v_perp the body-horizontal
    velocity, omega_i / omega_max = sqrt(T_i / T_max) as T ~ omega^2) and a quadratic 3-D drag law -|v| v."""
    v_b = _body(data, data.vel_ned_mps)
    v_perp = v_b.copy()
    v_perp[:, 2] = 0.0
    rel = np.clip(data.thrust_nom_n / model.t_max_n, 0.0, None)
    speed_sum = np.sqrt(rel).sum(axis=1)
    X = np.zeros((data.n, 6, 2))
    X[:, :3, 0] = -speed_sum[:, None] * v_perp / model.mass_kg  # H-force, F_i = -omega_i c v_perp
    X[:, :3, 1] = -np.linalg.norm(v_b, axis=1)[:, None] * v_b / model.mass_kg  # quadratic drag law
    return X


def _drag_params(th: np.ndarray) -> dict:
    return {"c_h_n_per_mps_per_rotor_at_max_speed": th[0], "c_quad_n_per_mps2": th[1]}


def _slow(data: GapData) -> str | None:
    # 95th percentile, not 90th: a px4mix flight at 0.99 m/s (90th percentile, 3.7 m/s at the 99th) measured a
    # frame drag to 3 % (0.0397 vs 0.0408 N/(m/s)^2, 72 noise powers of held-out gain), and with the drags
    # refused the wind's drag columns took it and it was named wind (px4mix pairs seed 7, session 5)
    if np.percentile(np.linalg.norm(data.vel_ned_mps[data.ok], axis=1), 95) < 1.0:
        return "speed below 1 m/s: drag not observable"
    return None


def _hub_drag_columns(data: GapData, model: NominalModel) -> np.ndarray:
    """(N, 6, 2) rotor drag acting at each hub on the hub's own airspeed v_i = v + w x p_i (body axes, no wind):
    H_i = -omega_i (c v_i,plane + c_z v_i,axial), omega_i / omega_max = sqrt(T_i / T_max); columns per unit c
    (in the rotor plane) and c_z (along the rotor axis), force and moment sum_i p_i x H_i. The moment is what
    a drag at the centre of mass lacks: yaw-rate damping from the in-plane drag (sum_i omega_i |p_i|^2 w_z),
    roll/pitch-rate damping from the axial drag, and the yaw moment of unequal rotor speeds in forward flight
    (RotorPy's ``compute_body_wrench``)."""
    v_b = _body(data, data.vel_ned_mps)
    p = model.vehicle.rotor_positions_frd_m
    a = model.vehicle.rotor_axes_frd
    om = np.sqrt(np.clip(data.thrust_nom_n / model.t_max_n, 0.0, None))
    va = v_b[:, None, :] + np.cross(data.w_frd_radps[:, None, :], p[None, :, :])
    axial = np.sum(va * a[None], axis=2, keepdims=True) * a[None]
    Iinv = np.linalg.inv(model.inertia_kgm2) * model.moment_gain[:, None]
    X = np.zeros((data.n, 6, 2))
    for k, comp in enumerate((va - axial, axial)):
        H = -om[:, :, None] * comp
        X[:, :3, k] = H.sum(axis=1) / model.mass_kg
        X[:, 3:, k] = np.cross(p[None], H).sum(axis=1) @ Iinv.T
    return X


def rotor_drag(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Rotor H-force: drag proportional to airspeed and rotor speed in the rotor plane (no wind: air velocity =
    ground velocity), F = -c sum_i omega_i v_perp (Martin & Salaun 2010; RotorPy's rotor drag). Two members of
    the family: the force alone at the centre of mass (one parameter), and the drag at each hub on the hub's
    own airspeed, in-plane and axial, with its moments (two parameters, which must earn their BIC penalty)."""
    if _slow(data):
        return [], _slow(data)
    X = _drag_columns(data, model)[:, :, :1]
    phys = lambda th: {"c_h_n_per_mps_per_rotor_at_max_speed": th[0]}  # noqa: E731
    phys_hub = lambda th: {"c_h_n_per_mps_per_rotor_at_max_speed": th[0],  # noqa: E731
                           "c_axial_n_per_mps_per_rotor_at_max_speed": th[1]}
    return [Candidate(EffectName.ROTOR_DRAG, X, ("c_h",), (1,), 1, physical=phys),
            Candidate(EffectName.ROTOR_DRAG, _hub_drag_columns(data, model), ("c_h", "c_axial"), (1, 1), 2,
                      physical=phys_hub)], None


def frame_drag(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Quadratic frame (parasitic) drag F = -C |v| v on the 3-D airspeed (no wind: ground velocity), a drag no
    PX4 parameter describes (SIH_KDV is linear)."""
    if _slow(data):
        return [], _slow(data)
    X = _drag_columns(data, model)[:, :, 1:]
    phys = lambda th: {"c_quad_n_per_mps2": th[0]}  # noqa: E731
    return [Candidate(EffectName.FRAME_DRAG, X, ("c_q",), (1,), 1, physical=phys)], None


def translational_lift(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Translational lift: each rotor's thrust grows with the airspeed in its disc plane, T_i += k_h |v_perp|^2
    (px4mix.sim.effects.translational_lift, RotorPy's k_h; no wind: air velocity = ground velocity). The same
    extra thrust on every rotor: a specific force along the rotor axis that grows with the square of the
    body-horizontal speed, and no moment (the equal lifts cancel about the centre, the rotor's reaction torque
    follows its speed, not its lift). A thrust error scales with the commanded thrust instead, frame drag
    opposes the velocity."""
    if _slow(data):
        return [], _slow(data)
    v_b = _body(data, data.vel_ned_mps)
    vp2 = v_b[:, 0] ** 2 + v_b[:, 1] ** 2
    X = np.zeros((data.n, 6, 1))
    X[:, :3, 0] = (np.ones((data.n, model.n_motors)) * vp2[:, None]) @ model.thrust_jacobian[:3].T
    phys = lambda th: {"k_h_n_per_mps2_per_rotor": th[0]}  # noqa: E731
    return [Candidate(EffectName.TRANSLATIONAL_LIFT, X, ("k_h",), (1,), 1, physical=phys)], None


def blade_flapping(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Aerodynamic moment from airspeed (blade flapping / rotor-drag moment): M = -k sum_i omega_i (v_air x a), a
    the rotor axis (px4mix.sim.effects.blade_flapping_moment, RotorPy's M_flap), omega_i / omega_max =
    sqrt(T_i/T_max), v_air = v - w for a steady wind w (unknown): the columns are the ground-velocity term and the
    two world-fixed wind terms (k w_N, k w_E), so a wind-tunnel or windy hover shows it too. It grows with airspeed
    and turns with the vehicle's heading against the wind, which tells it from a CoM offset (body-fixed) or a weak
    motor. Sign free: the sense depends on the rotor and hub design."""
    heading = np.unwrap(np.arctan2(data.R_frd2ned[:, 1, 0], data.R_frd2ned[:, 0, 0]))[data.ok]
    if _slow(data) and np.ptp(heading) < 1.0:
        return [], "speed below 1 m/s and heading range below 1 rad: flapping moment not observable"
    v_b = _body(data, data.vel_ned_mps)
    a = model.vehicle.rotor_axes_frd.mean(axis=0)
    a = a / np.linalg.norm(a)
    omega = np.sqrt(np.clip(data.thrust_nom_n / model.t_max_n, 0.0, None)).sum(axis=1)[:, None]
    Iinv = np.linalg.inv(model.inertia_kgm2) * model.moment_gain[:, None]
    X = np.zeros((data.n, 6, 3))
    X[:, 3:, 0] = (-omega * np.cross(v_b, a[None, :])) @ Iinv.T  # per unit k at max rotor speed, N m
    for j in range(2):  # wind along world N / E: v_air = v - w adds +k omega (R^T w x a)
        X[:, 3:, 1 + j] = (omega * np.cross(data.R_frd2ned[:, j, :], a[None, :])) @ Iinv.T

    def phys(th):
        out = {"k_flap_nm_per_mps_per_rotor_at_max_speed": th[0], "k_times_wind_north": th[1],
               "k_times_wind_east": th[2]}
        if abs(th[0]) > 0:
            out["implied_wind_speed_mps"] = float(np.hypot(th[1], th[2]) / abs(th[0]))
        return out

    return [Candidate(EffectName.BLADE_FLAPPING, X, ("k_flap", "k_w_n", "k_w_e"), (0, 0, 0), 3, physical=phys)], None


def wind(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Steady wind: the drag of rotor_drag and frame_drag plus a world-frame horizontal force that persists in
    hover (drag on the air-relative velocity). It nests both drag effects; the extra parameters must earn their
    BIC penalty, and a drag effect adds nothing once wind is in a set."""
    X = np.zeros((data.n, 6, 4))
    X[:, :3, 0] = data.R_frd2ned[:, 0, :]  # R^T e_N: north unit specific force in body axes
    X[:, :3, 1] = data.R_frd2ned[:, 1, :]
    X[:, :, 2:] = _drag_columns(data, model)
    if _slow(data):
        # the drag is not observable here (the drag effects are refused for it), so neither is the wind's: the
        # world-frame force alone, else the wind's drag columns name any drag-like misfit wind, with nothing
        # nested to earn its force against
        def phys_slow(th):
            return {"force_north_mps2": th[0], "force_east_mps2": th[1],
                    "force_heading_deg": float(np.degrees(np.arctan2(th[1], th[0])) % 360)}

        return [Candidate(EffectName.WIND, X[:, :, :2], ("a_n", "a_e"), (0, 0), 2, physical=phys_slow)], None

    def phys(th):
        out = {"force_north_mps2": th[0], "force_east_mps2": th[1],
               "force_heading_deg": float(np.degrees(np.arctan2(th[1], th[0])) % 360)}
        out.update(_drag_params(th[2:]))
        if th[3] > 0:  # quadratic drag c |w| w = m a  ->  wind speed through the fitted drag law
            out["wind_speed_through_quadratic_drag_mps"] = float(np.sqrt(np.hypot(th[0], th[1]) * model.mass_kg / th[3]))
        return out

    return [Candidate(EffectName.WIND, X, ("a_n", "a_e", "c_h", "c_q"), (0, 0, 1, 1), 4, physical=phys)], None


def motor_weak(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """One motor's thrust efficiency below 1, throughout or from an onset (a fault mid-flight). ``motor`` is PX4's
    1-based Motor N, ``rotor_index`` the 0-based CA_ROTORn index."""
    from px4mix.gap.onset import onset_candidate

    P = _per_motor_terms(data, model.thrust_jacobian)
    cands = []
    for i in range(model.n_motors):
        ids = {"motor": i + 1, "rotor_index": i}
        phys = (lambda ids: lambda th: {**ids, "efficiency": 1.0 + th[0]})(ids)
        cands.append(Candidate(EffectName.MOTOR_WEAK, P[:, :, i:i + 1], ("eta_minus_1",), (-1,), 2,
                               fixed=dict(ids), physical=phys))
        on = onset_candidate(data, P[:, :, i], side="after")
        if on is not None:
            X, t_on, ci = on
            cands.append(Candidate(EffectName.MOTOR_WEAK, X, ("eta_minus_1",), (-1,), 3, fixed=dict(ids),
                                   physical=phys, onset_s=t_on, onset_ci=ci))
    return cands, None


def mass_change(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Mass differs from the description (payload), throughout or changing at an onset (payload drop): the
    rotor specific force scales by m_nom / m, the angular acceleration does not (payload at the centre of mass),
    which tells it from thrust_scale."""
    from px4mix.gap.onset import onset_candidate

    Jt = data.thrust_nom_n @ model.thrust_jacobian.T
    x = np.zeros_like(Jt)
    x[:, :3] = Jt[:, :3]
    m0 = model.mass_kg
    phys = lambda th: {"mass_kg": m0 / (1.0 + th[0]), "mass_change_kg": m0 / (1.0 + th[0]) - m0}  # noqa: E731
    cands = [Candidate(EffectName.MASS_CHANGE, x[:, :, None], ("m0_over_m_minus_1",), (0,), 1, physical=phys)]
    on = onset_candidate(data, x, side="before")
    if on is not None:  # a payload dropped: heavier until the onset, as described after it
        X, t_on, ci = on

        def phys_on(th):
            before = m0 / (1.0 + th[0])
            return {"mass_kg": m0, "mass_before_onset_kg": before, "mass_change_kg": m0 - before}

        cands.append(Candidate(EffectName.MASS_CHANGE, X, ("m0_over_m_before_minus_1",), (-1,), 2,
                               physical=phys_on, onset_s=t_on, onset_ci=ci))
    return cands, None


def com_offset(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """Centre of mass at offset r from the geometric centre: extra moment -r x F_thrust (px4mix.sim convention)."""
    F = data.thrust_nom_n @ model.vehicle.rotor_axes_frd  # (N, 3) total rotor force, body FRD
    Iinv = np.linalg.inv(model.inertia_kgm2) * model.moment_gain[:, None]
    X = np.zeros((data.n, 6, 2))
    for k, e in enumerate(np.eye(3)[:2]):
        moment = -np.cross(e[None, :], F)
        X[:, 3:, k] = moment @ Iinv.T
    phys = lambda th: {"com_x_m": th[0], "com_y_m": th[1]}  # noqa: E731
    return [Candidate(EffectName.COM_OFFSET, X, ("x_m", "y_m"), (0, 0), 2, physical=phys)], None


def _timing_candidate(data: GapData, model: NominalModel, name: EffectName, key: str, value: float,
                      variants: list[tuple[Callable[[], np.ndarray], float, bool]]) -> Candidate:
    """A timing effect's candidate at one grid point: its offset is the thrust change T(commands, tau) - T_nom
    through the thrust Jacobian. Of the variants (commands, tau, lag on speed; nuisances profiled out) the one
    whose low-passed, noise-weighted offset fits the residual best is kept. The low-pass is linear and acts on
    each column alike, so the per-motor thrust change is filtered before the Jacobian mixes it into 6 channels
    (fewer columns on a quad)."""
    J = model.thrust_jacobian

    def raw_thrust_change(commands, tau, on_speed):
        return model.rotor_thrust_n(commands(), data.dt_s, tau, lag_on_speed=on_speed) - data.thrust_nom_n

    def lowpassed(dT):
        return data.lowpass(dT) @ J.T if J.shape[1] <= J.shape[0] else data.lowpass(dT @ J.T)

    w = 1.0 / data.noise_sigma
    z = data.resid[data.ok] * w
    rows = data.scored_rows  # not captured below: each closure would keep its own copy alive
    best, best_sse = None, np.inf
    for v in variants:
        lp = lowpassed(raw_thrust_change(*v))
        sse = float(np.sum((z - lp[data.ok] * w) ** 2)) if len(variants) > 1 else 0.0
        if sse < best_sse:
            best, best_sse = (v, lp[rows] * w), sse
    (commands, tau, on_speed), scored = best
    return Candidate(name, np.zeros((data.n, 6, 0)), (), (), 1, fixed={key: value}, grid=key,
                     offset_of=lambda: raw_thrust_change(commands, tau, on_speed) @ J.T, scored_offset=scored,
                     scored_offset_of=lambda: lowpassed(raw_thrust_change(commands, tau, on_speed))[data.scored_rows] * w,
                     physical=lambda th: {key: value})


LAG_NEAR_NOMINAL = 0.3
LAG_GRID_S = tuple(float(x) for x in np.round(0.01 * 1.15 ** np.arange(22), 4))  # 10 ms .. 190 ms, 15 % steps
# A delay of a sample or two is how a log stamps its samples (an IMU interval mean against an instantaneous state,
# a command logged before or after it is applied: RotorPy flights show 4-8 ms at 250 Hz with no delay withheld),
# not an actuator effect: the delay grid starts above 2.5 grid samples (10 ms at 250 Hz).
MIN_DELAY_SAMPLES = 2.5
DELAY_GRID_S = tuple(float(x) for x in np.round(np.r_[np.arange(0.004, 0.06, 0.004), np.arange(0.065, 0.14, 0.01)], 4))


def motor_lag(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """A motor time constant tau instead of the nominal one. A slower lag also looks like a few ms of delay, which
    the nominal's timing alignment (residuals.timing_alignment_s) may have taken: each tau is tried on the aligned
    and on the logged commands, with the lag on the thrust and on the rotor speed, and keeps the best fit (the
    alignment and the lag's form are nuisances profiled out)."""
    commands = [lambda: data.u] if data.u_unaligned is None else [lambda: data.u, lambda: data.u_unaligned]
    cands = []
    for tau in LAG_GRID_S:
        if abs(tau - model.motor_tau_s) < LAG_NEAR_NOMINAL * max(model.motor_tau_s, 0.005):
            continue  # within 30 % of the nominal: the nominal's own tolerance (and a sample's timing), not an effect
        cands.append(_timing_candidate(data, model, EffectName.MOTOR_LAG, "tau_s", tau,
                                       [(u, tau, sp) for u in commands for sp in (False, True)]))
    return cands, None


def actuator_delay(data: GapData, model: NominalModel) -> tuple[list[Candidate], str | None]:
    """The commands act ``delay_s`` later than logged (the whole delay: the nominal's timing alignment included,
    so the logged commands are shifted by it). Only delays beyond the stamping range (MIN_DELAY_SAMPLES) and at
    least a sample beyond the alignment are an effect. The nominal lag acts on the thrust or on the rotor speed,
    whichever fits (a delay makes the commands swing, and a lag on speed then loses mean thrust: on RotorPy, whose
    motors lag in speed, the thrust-lag form left that loss to a false 13-16 % mass_change beside every delay)."""
    u = data.u if data.u_unaligned is None else data.u_unaligned
    cands = []
    for d in DELAY_GRID_S:
        if d < MIN_DELAY_SAMPLES * data.dt_s or d < data.alignment_s + data.dt_s - 1e-9:
            continue  # below that: the logger's timing convention (fitted in the nominal), not an effect
        shifted = (lambda d: lambda: shift_later(u, d / data.dt_s))(d)  # remade on demand, like the offset
        cands.append(_timing_candidate(data, model, EffectName.ACTUATOR_DELAY, "delay_s", d,
                                       [(shifted, model.motor_tau_s, sp) for sp in (False, True)]))
    return cands, None


LIBRARY: dict[EffectName, Callable] = {
    EffectName.GROUND_EFFECT: ground_effect,
    EffectName.ROTOR_DRAG: rotor_drag,
    EffectName.WIND: wind,
    EffectName.BATTERY_SAG: battery_sag,
    EffectName.MOTOR_WEAK: motor_weak,
    EffectName.COM_OFFSET: com_offset,
    EffectName.MOTOR_LAG: motor_lag,
    EffectName.ACTUATOR_DELAY: actuator_delay,
    EffectName.THRUST_SCALE: thrust_scale,
    EffectName.FRAME_DRAG: frame_drag,
    EffectName.BLADE_FLAPPING: blade_flapping,
    EffectName.MASS_CHANGE: mass_change,
    EffectName.TRANSLATIONAL_LIFT: translational_lift,
}


def build_candidates(data: GapData, model: NominalModel, exclude: dict[EffectName, str] | None = None
                     ) -> tuple[dict[EffectName, list[Candidate]], dict[EffectName, str]]:
    """Candidates for every effect the log can test, and the reason for each one it cannot."""
    unavailable = dict(exclude or {})
    return dict(iter_candidates(data, model, unavailable)), unavailable


def iter_candidates(data: GapData, model: NominalModel, unavailable: dict[EffectName, str]
                    ) -> Iterator[tuple[EffectName, list[Candidate]]]:
    """Each testable effect's candidates, one effect at a time (so a caller can reduce them before the next is
    built); ``unavailable`` (the effects excluded) gains the reason for each effect the log cannot test."""
    for name, fn in LIBRARY.items():
        if name in unavailable:
            continue
        c, why = fn(data, model)
        if why:
            unavailable[name] = why
        elif c:
            for i, cand in enumerate(c):
                cand.remake = (lambda fn, i: lambda: fn(data, model)[0][i])(fn, i)
            yield name, c
