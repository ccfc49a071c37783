"""The PX4 module skeleton compiles on the host against the stub headers and computes what CMixer computes."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from px4mix.dynamics.state import euler_rates_radps
from px4mix.dynamics.wrench import setpoint_wrench
from px4mix.export import export_model
from px4mix.export.ctypes_mixer import CMixer
from px4mix.export.examples import paper_nn_artifact, sample_inputs
from px4mix.frames import euler_from_quat, quat_from_euler
from px4mix.mixing import MixerState
from px4mix.models.artifact import save_artifact
from px4mix.vehicle import preset

FW = Path(__file__).resolve().parents[1] / "firmware_export"
pytestmark = pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not found")


def _build(export_dir: Path, work: Path) -> Path:
    mod = FW / "px4_module" / "px4mix_mixer"
    inc = [f"-I{FW / 'host_stubs'}", f"-I{mod}", f"-I{export_dir}"]
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-c", str(export_dir / "px4mix_mixer.c"),
                    "-o", str(work / "kernel.o")], check=True)
    exe = work / "module_host"
    r = subprocess.run(["g++", "-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror", *inc,
                        str(mod / "Px4mixMixer.cpp"), str(FW / "test" / "module_host_main.cpp"),
                        str(FW / "host_stubs" / "px4_stubs.cpp"), str(work / "kernel.o"), "-o", str(exe)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return exe


def test_module_matches_cmixer(tmp_path):
    veh = preset("sih_quadx")
    save_artifact(tmp_path / "m", paper_nn_artifact())
    export_model(tmp_path / "m", tmp_path / "e", calibration=sample_inputs(6000, 1), onnx=False, vehicle=veh)
    exe = _build(tmp_path / "e", tmp_path)
    rng = np.random.default_rng(5)
    n = 200
    thrust = np.column_stack([np.zeros((n, 2)), -rng.uniform(0.5, 1.0, n)])
    torque = rng.normal(0, 0.03, (n, 3))
    omega, omega_dot = rng.normal(0, 0.8, (n, 3)), rng.normal(0, 6, (n, 3))
    q = quat_from_euler(np.column_stack([rng.normal(0, 0.15, n), rng.normal(0, 0.15, n), rng.uniform(-3, 3, n)]))
    pos = np.column_stack([rng.normal(0, 8, (n, 2)), -rng.uniform(0.5, 6, n)])
    vel, acc = rng.normal(0, 1.5, (n, 3)), rng.normal(0, 1.2, (n, 3))
    dist, batt = -pos[:, 2], rng.uniform(14, 16.8, n)
    rows = np.column_stack([thrust, torque, omega, omega_dot, q, pos, vel, acc, dist, batt]).astype(np.float32)
    out = subprocess.run([str(exe)], input="\n".join(" ".join(f"{v:.9g}" for v in r) for r in rows),
                         capture_output=True, text=True, check=True).stdout
    got = np.array([[float(v) for v in line.split()] for line in out.strip().splitlines()])
    assert got.shape == (n, 4)
    r64 = rows.astype(np.float64)
    wrench = setpoint_wrench(r64[:, 0:3], r64[:, 3:6], veh)
    cm = CMixer(tmp_path / "e")
    eul = euler_from_quat(r64[:, 12:16])
    rates = euler_rates_radps(eul, r64[:, 6:9])
    want = np.array([cm.mix(wrench[i], MixerState(
        position_ned_m=r64[i, 16:19], velocity_ned_mps=r64[i, 19:22], acceleration_ned_mps2=r64[i, 22:25],
        q_wxyz=r64[i, 12:16], euler_rad=eul[i], euler_rate_radps=rates[i], angular_velocity_frd_radps=r64[i, 6:9],
        angular_acceleration_frd_radps2=r64[i, 9:12], height_agl_m=r64[i, 25], battery_voltage_v=r64[i, 26]))
        for i in range(n)])
    # float32 features/quantisation on the module side vs float64 in Python: at most a few output LSBs apart
    lsb = 2.0**-14
    assert np.abs(got - want).max() <= 8 * lsb
    assert np.mean(np.abs(got - want) <= lsb) > 0.9
    assert np.ptp(got) > 0.1  # the commands really vary with the inputs


def test_module_refuses_without_vehicle(tmp_path):
    save_artifact(tmp_path / "m", paper_nn_artifact())
    export_model(tmp_path / "m", tmp_path / "e", calibration=sample_inputs(3000, 1), onnx=False)
    exe = _build(tmp_path / "e", tmp_path)
    r = subprocess.run([str(exe)], input="", capture_output=True, text=True)
    assert r.returncode == 3 and "re-export with --vehicle" in r.stderr
