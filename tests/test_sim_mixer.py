"""PX4 control allocation: normalisation, exact unsaturated mixing, desaturation per MC_AIRMODE, linearisation."""

import numpy as np
import pytest

from px4mix.mixing import Mixer, MixerState
from px4mix.sim.mixer_px4 import Px4Mixer, effectiveness_matrix, normalised_mix
from px4mix.sim.motors import linearize_thrust, thrust_curve
from px4mix.vehicle import preset, standard_geometry, vehicle_from_params


def test_px4_mixer_is_a_mixer_and_reproduces_unsaturated_wrenches():
    v = preset("sih_quadx")
    m = Px4Mixer(v)
    assert isinstance(m, Mixer) and m.n_motors == 4
    W = np.array([[9.0, 0.05, -0.08, 0.02], [12.0, -0.1, 0.0, -0.03]])
    u = m.allocate(W)
    assert np.all((u > 0) & (u < 1))
    np.testing.assert_allclose((effectiveness_matrix(v) @ u.T).T, W, atol=1e-12)
    # collective of 1 gives a mean motor command of 1 (PX4 normalisation)
    mix_n, scale = normalised_mix(effectiveness_matrix(v))
    assert mix_n[:, 0].mean() == pytest.approx(1.0)
    assert np.abs(mix_n[:, 1]).max() == pytest.approx(np.abs(mix_n[:, 2]).max())
    assert m.mix(np.array([9.80665, 0, 0, 0]), MixerState())[0] == pytest.approx(v.hover_thrust)


def test_thr_mdl_fac_linearisation_is_the_inverse_of_the_thrust_curve():
    u = np.linspace(0, 1, 101)
    for f in (0.0, 0.3, 0.7, 1.0):
        np.testing.assert_allclose(thrust_curve(linearize_thrust(u, f), f), u, atol=1e-12)
    v = preset("quad500")
    m = Px4Mixer(v)
    W = np.array([[20.0, 0.1, 0.0, 0.0]])
    np.testing.assert_allclose(m.mix_batch(W), linearize_thrust(m.allocate(W), 0.3))


def test_airmode0_reduces_thrust_to_keep_roll_at_full_throttle():
    v = preset("sih_quadx")
    m = Px4Mixer(v, airmode=0)
    W = np.array([[19.0, 0.5, 0.0, 0.0]])  # near full collective with a large roll moment
    u = m.allocate(W)
    assert u.max() == pytest.approx(1.0) and u.min() >= 0
    got = effectiveness_matrix(v) @ u[0]
    assert got[1] == pytest.approx(0.5, rel=1e-9)  # roll kept
    assert got[0] < 19.0  # by giving up thrust


def test_airmode0_never_raises_thrust_but_airmode1_does_at_low_throttle():
    v = preset("sih_quadx")
    W = np.array([[1.0, 0.3, 0.0, 0.0]])  # very low collective with a roll moment: motors want to go negative
    u0 = Px4Mixer(v, airmode=0).allocate(W)
    u1 = Px4Mixer(v, airmode=1).allocate(W)
    E = effectiveness_matrix(v)
    assert (E @ u0[0])[0] <= 1.0 + 1e-9  # thrust never increased
    assert (E @ u0[0])[1] < 0.3  # roll authority lost instead
    assert (E @ u1[0])[1] == pytest.approx(0.3, rel=1e-9)  # airmode 1 keeps the roll moment
    assert (E @ u1[0])[0] > 1.0  # by raising thrust
    assert u1.min() == pytest.approx(0.0, abs=1e-12)


def test_yaw_is_desaturated_last_with_headroom():
    v = preset("sih_quadx")
    W = np.array([[10.0, 0.0, 0.0, 0.35]])  # yaw moment beyond what half throttle allows
    u = Px4Mixer(v, airmode=0).allocate(W)
    got = effectiveness_matrix(v) @ u[0]
    assert got[3] < 0.35 and got[3] > 0.1  # yaw reduced
    np.testing.assert_allclose(got[1:3], 0.0, atol=1e-12)  # roll and pitch untouched
    assert u.max() <= 1.0 and u.min() >= 0.0


def test_hexa_and_octo_allocation():
    for kind in ("hexa_x", "octo_x8"):
        rotors = standard_geometry(kind, 0.25, ct=6.0, km=0.02)
        p = {"CA_ROTOR_COUNT": len(rotors), "SIH_MASS": 2.0, "SIH_T_MAX": 6.0}
        for i, r in enumerate(rotors):
            p.update({f"CA_ROTOR{i}_PX": r.position_frd_m[0], f"CA_ROTOR{i}_PY": r.position_frd_m[1],
                      f"CA_ROTOR{i}_PZ": r.position_frd_m[2], f"CA_ROTOR{i}_CT": r.ct, f"CA_ROTOR{i}_KM": r.km})
        v = vehicle_from_params(p, name=kind)
        m = Px4Mixer(v)
        W = np.array([[20.0, 0.2, -0.1, 0.05]])
        u = m.allocate(W)
        np.testing.assert_allclose(effectiveness_matrix(v) @ u[0], W[0], atol=1e-9)


def test_model_artifact_in_the_mixer_slot_flies_like_the_equivalent_px4_allocation():
    """A baseline artifact k0 + sqrt(k1 + A u) built to equal PX4's unsaturated allocation + THR_MDL_FAC
    linearisation (x = -b/2a + sqrt(b^2/4a^2 + P u / a), P = pinv(E)) flies the same trajectory through ModelMixer."""
    from px4mix.models.artifact import FORMAT, FORMAT_VERSION, MixerArtifact
    from px4mix.models.mixer import ModelMixer
    from px4mix.sim import load_scenario, simulate

    v = preset("quad500")
    a = v.thr_mdl_fac
    b = 1 - a
    P = np.linalg.pinv(effectiveness_matrix(v))
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": "baseline", "n_motors": 4, "features": [],
            "feature_map": "none", "normalisation": {"wrench_mean": [0.0] * 4, "wrench_std": [1.0] * 4,
                                                     "feature_mean": [], "feature_std": []},
            "output": {"offset": 0.0, "scale": 1.0, "range": [0.0, 1.0]}, "name": "px4_equivalent"}
    weights = {"A": P / a, "k1": np.full(4, b * b / (4 * a * a)), "k0": np.full(4, -b / (2 * a))}
    model = ModelMixer(MixerArtifact(meta, weights))
    sc = load_scenario("hover").with_duration(10).with_vehicle(v)
    px4 = simulate(sc, record_log=False)
    assert px4.trace["esc_cmd"].max() < 0.999  # no desaturation in this flight: the two mixers must agree exactly
    flown = simulate(sc, mixer=model, record_log=False)
    assert flown.truth["mixer"] == "model:px4_equivalent"
    np.testing.assert_allclose(flown.trace["esc_cmd"], px4.trace["esc_cmd"], atol=1e-9)
    np.testing.assert_allclose(flown.trace["pos_ned_m"], px4.trace["pos_ned_m"], atol=1e-9)
