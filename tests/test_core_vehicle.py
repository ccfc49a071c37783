import numpy as np
import pytest

from px4mix.errors import ConfigError, InputFileError, LogFormatError
from px4mix.vehicle import load_vehicle, preset, read_qgc_params, standard_geometry, vehicle_from_params, write_qgc_params


def test_sih_preset_hover_and_wrench_matrix_signs():
    v = preset("sih_quadx")
    assert v.rotor_count == 4 and v.mass_kg == 1.0
    # PX4 SIH: 1 kg, 5 N per rotor -> hover collective m g / (4 T_max)
    assert v.hover_thrust == pytest.approx(9.80665 / 20.0)
    B = v.wrench_matrix()
    # front-right rotor (motor 1): rolls left (-Mx), pitches up (+My), CCW -> +Mz reaction
    assert B[:, 0] == pytest.approx([1.0, -0.2, 0.2, 0.02])
    A = v.allocation_matrix()
    assert np.allclose(B @ A, np.eye(4), atol=1e-12)
    hover = A @ np.array([9.80665, 0, 0, 0])
    assert np.allclose(hover, v.hover_thrust_per_rotor_n())
    assert "PX4 default" in v.sources["SIH_IXX"] or "preset" in v.sources["SIH_IXX"]


@pytest.mark.parametrize("frame,n", [("quad_x", 4), ("quad_plus", 4), ("hexa_x", 6), ("octo_x8", 8)])
def test_standard_geometries_are_controllable_and_yaw_balanced(frame, n):
    rotors = standard_geometry(frame, 0.25)
    assert len(rotors) == n
    assert sum(r.spin for r in rotors) == 0  # as many CW as CCW rotors
    params = {"CA_ROTOR_COUNT": n, "SIH_T_MAX": 8.0}
    for i, r in enumerate(rotors):
        params.update({f"CA_ROTOR{i}_PX": r.position_frd_m[0], f"CA_ROTOR{i}_PY": r.position_frd_m[1],
                       f"CA_ROTOR{i}_PZ": r.position_frd_m[2], f"CA_ROTOR{i}_KM": r.km})
    v = vehicle_from_params(params, name=frame)
    assert v.rotor_count == n
    assert np.linalg.matrix_rank(v.wrench_matrix()) == 4
    assert "CA_ROTOR* from" in v.sources["rotors"]


def test_qgc_params_roundtrip_and_toml(tmp_path):
    v = preset("quad500")
    path = tmp_path / "x500.params"
    write_qgc_params(path, v.params, comments=["test"])
    back = read_qgc_params(path)
    assert back["SIH_MASS"] == 2.0 and back["CA_ROTOR_COUNT"] == 4
    assert load_vehicle(path).wrench_matrix() == pytest.approx(v.wrench_matrix())
    toml = tmp_path / "v.toml"
    toml.write_text('name = "heavy"\npreset = "quad500"\n[params]\nSIH_MASS = 2.5\n[extra]\nrotor_radius_m = 0.15\n')
    h = load_vehicle(toml)
    assert h.mass_kg == 2.5 and h.rotor_radius_m == 0.15 and h.name == "heavy"
    assert h.sources["SIH_MASS"].endswith("v.toml")


def test_bad_vehicle_inputs_fail_clearly(tmp_path):
    with pytest.raises(ConfigError, match="SIH_MASS must be > 0"):
        vehicle_from_params({"SIH_MASS": -1})
    with pytest.raises(ConfigError, match="cannot hover"):
        vehicle_from_params({"SIH_MASS": 5.0, "SIH_T_MAX": 5.0})
    with pytest.raises(ConfigError, match="THR_MDL_FAC must be in"):
        preset("sih_quadx").with_params(THR_MDL_FAC=1.5)
    with pytest.raises(ConfigError, match="unknown vehicle preset|neither a vehicle preset"):
        load_vehicle("no_such_vehicle")
    with pytest.raises(InputFileError, match="no such file"):
        read_qgc_params(tmp_path / "missing.params")
    bad = tmp_path / "bad.params"
    bad.write_text("1\t1\tSIH_MASS\tabc\t9\n")
    with pytest.raises(LogFormatError, match=r"bad.params:1: value of SIH_MASS is not a number"):
        read_qgc_params(bad)
    toml = tmp_path / "bad.toml"
    toml.write_text("mass = 3\n")
    with pytest.raises(ConfigError, match="unknown keys"):
        load_vehicle(toml)
