"""Motor-output choice and normalisation (px4mix.logs.px4.outputs) on synthetic PX4 topics with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from px4mix.flightlog import SignalName as S
from px4mix.logs.px4.outputs import motor_signals
from px4mix.logs.px4.topics import Mapped, Topic, _states


def topic(name, t, instance=0, **fields):
    return Topic(name, instance, np.asarray(t, float), None, {k: np.asarray(v) for k, v in fields.items()})


def scenario(n=400, seed=0):
    """Armed hover with random collective and torques; quad-X mixer on 4 motors; 4 servos follow torques only."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.02
    coll = 0.5 + 0.1 * rng.standard_normal(n)
    tq = 0.05 * rng.standard_normal((n, 3))
    mix = np.array([[1, -1, 1, 1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, -1, -1]], float)  # [c, r, p, y] per motor
    motors = np.clip(np.column_stack([coll, tq]) @ mix.T, 0, 1)
    servos = np.clip(1500 + 200 * np.column_stack([tq[:, 0], -tq[:, 0], tq[:, 1], tq[:, 2]]) / 0.05, 1000, 2000)
    topics = {
        "vehicle_status": [topic("vehicle_status", [0.0, t[-1]], arming_state=np.array([2, 2]))],
        "vehicle_thrust_setpoint": [topic("vehicle_thrust_setpoint", t, **{"xyz[0]": 0 * t, "xyz[1]": 0 * t,
                                                                            "xyz[2]": -coll})],
        "vehicle_torque_setpoint": [topic("vehicle_torque_setpoint", t, **{f"xyz[{i}]": tq[:, i] for i in range(3)})],
    }
    return t, motors, servos, topics


def run(topics, params, rotor_count=4) -> Mapped:
    out = Mapped(vehicle_type="multicopter", rotor_count=rotor_count)
    _states(topics, 10.0, out)
    motor_signals(topics, params, out)
    return out


def test_motors_on_channels_5_to_8_are_found_among_servos():
    t, motors, servos, topics = scenario()
    pwm = np.column_stack([servos, 1000 + 1000 * motors])  # channels 1-4 servos, 5-8 motors (standard VTOL)
    topics["actuator_outputs"] = [topic("actuator_outputs", t, **{f"output[{k}]": pwm[:, k] for k in range(8)})]
    out = run(topics, {"PWM_MAIN_MIN": 1000, "PWM_MAIN_MAX": 2000})
    mo = next(s for s in out.signals if s.name == S.MOTOR_OUTPUT)
    assert mo.source == "actuator_outputs[0] output channels 5,6,7,8"
    np.testing.assert_allclose(mo.values, motors, atol=1e-12)
    assert out.extra["motor_output_channels"] == [5, 6, 7, 8]


def test_function_parameters_give_the_motor_order():
    t, motors, servos, topics = scenario()
    pwm = np.column_stack([1000 + 1000 * motors[:, [2, 0, 3, 1]], servos])  # motor 1 on channel 2, ...
    topics["actuator_outputs"] = [topic("actuator_outputs", t, **{f"output[{k}]": pwm[:, k] for k in range(8)})]
    params = {"PWM_MAIN_FUNC1": 103, "PWM_MAIN_FUNC2": 101, "PWM_MAIN_FUNC3": 104, "PWM_MAIN_FUNC4": 102,
              **{f"PWM_MAIN_MIN{k}": 1000 for k in range(1, 5)}, **{f"PWM_MAIN_MAX{k}": 2000 for k in range(1, 5)}}
    out = run(topics, params)
    mo = next(s for s in out.signals if s.name == S.MOTOR_OUTPUT)
    assert mo.source == "actuator_outputs[0] output channels 2,4,1,3"
    np.testing.assert_allclose(mo.values, motors, atol=1e-12)
    assert "PWM normalised with PWM_MAIN_MINn/PWM_MAIN_MAXn" in " ".join(out.assumptions)


def test_pwm_range_from_params_and_contradicted_range():
    t, motors, _, topics = scenario()
    pwm = 1100 + 800 * motors
    topics["actuator_outputs"] = [topic("actuator_outputs", t, **{f"output[{k}]": pwm[:, k] for k in range(4)})]
    mo = next(s for s in run(topics, {"PWM_MIN": 1100, "PWM_MAX": 1900}).signals if s.name == S.MOTOR_OUTPUT)
    np.testing.assert_allclose(mo.values, motors, atol=1e-12)
    out = run(topics, {"PWM_MIN": 1500, "PWM_MAX": 1900})  # armed outputs sit well below 1500 us
    mo = next(s for s in out.signals if s.name == S.MOTOR_OUTPUT)
    np.testing.assert_allclose(mo.values, np.clip((pwm - 1000) / 1000, 0, 1), atol=1e-12)
    assert any("PWM_MIN/PWM_MAX=1500/1900 us contradicts" in w for w in out.warnings)


def test_uavcan_raw_commands_and_their_limits():
    t, motors, _, topics = scenario()
    raw = 8191 * motors
    topics["actuator_outputs"] = [
        topic("actuator_outputs", t, instance=0, **{f"output[{k}]": np.zeros_like(t) for k in range(8)}),
        topic("actuator_outputs", t, instance=1, **{f"output[{k}]": raw[:, k] for k in range(4)}),
    ]
    out = run(topics, {})
    mo = next(s for s in out.signals if s.name == S.MOTOR_OUTPUT)
    assert mo.source.startswith("actuator_outputs[1]")
    np.testing.assert_allclose(mo.values, motors, atol=1e-12)
    limits = {**{f"UAVCAN_EC_MIN{k}": 100 for k in range(1, 5)}, **{f"UAVCAN_EC_MAX{k}": 8100 for k in range(1, 5)}}
    mo = next(s for s in run(topics, limits).signals if s.name == S.MOTOR_OUTPUT)
    np.testing.assert_allclose(mo.values, np.clip((raw - 100) / 8000, 0, 1), atol=1e-12)


def test_rotor_count_inferred_and_actuator_motors_nan_is_stopped():
    t, motors, servos, topics = scenario()
    pwm = np.column_stack([1000 + 1000 * motors, servos[:, :2]])
    topics["actuator_outputs"] = [topic("actuator_outputs", t, **{f"output[{k}]": pwm[:, k] for k in range(6)})]
    demand = motors.copy()
    demand[:10] = np.nan
    topics["actuator_motors"] = [topic("actuator_motors", t, **{f"control[{k}]": demand[:, k] for k in range(4)})]
    out = run(topics, {}, rotor_count=None)
    assert out.rotor_count == 4 and any("rotor count 4 inferred" in a for a in out.assumptions)
    md = next(s for s in out.signals if s.name == S.MOTOR_DEMAND)
    assert np.all(md.values[:10] == 0.0) and np.array_equal(md.values[10:], motors[10:])


def test_never_armed_falls_back_to_the_first_channels():
    t, motors, servos, topics = scenario()
    topics["vehicle_status"] = [topic("vehicle_status", [0.0, t[-1]], arming_state=np.array([1, 1]))]
    pwm = np.full((t.size, 8), 900.0)
    topics["actuator_outputs"] = [topic("actuator_outputs", t, **{f"output[{k}]": pwm[:, k] for k in range(8)})]
    out = run(topics, {})
    mo = next(s for s in out.signals if s.name == S.MOTOR_OUTPUT)
    assert mo.source == "actuator_outputs[0] output channels 1,2,3,4" and np.all(mo.values == 0.0)
    assert any("no armed motor activity" in a for a in out.assumptions)


@pytest.mark.parametrize("n_out", [2, 3])
def test_too_few_channels_is_a_warning_not_a_crash(n_out):
    t, motors, _, topics = scenario()
    topics["actuator_outputs"] = [topic("actuator_outputs", t, **{f"output[{k}]": 1000 + 1000 * motors[:, k]
                                                                   for k in range(n_out)})]
    out = run(topics, {})
    assert not any(s.name == S.MOTOR_OUTPUT for s in out.signals)
    assert out.warnings == ["motor_output: no actuator_outputs instance has 4 motor channels"]
