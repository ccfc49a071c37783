"""Real logs in, artifacts out (issue 12): --mapping with list-valued cells, logs airborne throughout, the wrench
source, a partial vehicle file, fit.json naming its splits with no unphysical value, export of a fit directory."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from px4mix.cli import main
from px4mix.errors import InputFileError
from px4mix.flightlog import SignalName as S
from px4mix.models.dataset import DatasetConfig, build_dataset
from px4mix.models.pipeline import vehicle_for
from px4mix.models.synthetic import synthetic_flight
from px4mix.vehicle import load_vehicle, preset

VEH = preset("sih_quadx")


def _cells(a: np.ndarray) -> list[str]:
    return ["[" + ", ".join(f"{v:.9g}" for v in row) + "]" for row in a]


def foreign_csv(tmp_path, seed=0, duration_s=20.0):
    """A synthetic flight as a foreign CSV whose vector signals are list-valued cells, and its mapping."""
    fl = synthetic_flight(VEH, duration_s=duration_s, seed=seed, thr_mdl_fac=0.4).log
    t = fl[S.VELOCITY_NED].t_s
    df = pd.DataFrame({"time_us": np.round(t * 1e6).astype(np.int64),
                       "vel": _cells(fl[S.VELOCITY_NED].values), "pos": _cells(fl[S.POSITION_NED].values),
                       "quat": _cells(fl[S.ATTITUDE_Q].values), "gyro": _cells(fl[S.ANGULAR_VELOCITY].values),
                       "esc": _cells(fl[S.MOTOR_OUTPUT].values)})
    path = tmp_path / f"flight{seed}.csv"
    df.to_csv(path, index=False)
    mapping = tmp_path / "lists.toml"
    mapping.write_text('[format]\ndelimiter = ","\n[time]\ncolumn = "time_us"\nscale = 1e-6\n'
                       '[signals.velocity_ned]\ncolumns = ["vel"]\n'
                       '[signals.position_ned]\ncolumns = ["pos[0]", "pos[1]", "pos[2]"]\n'
                       '[signals.attitude_q]\ncolumns = ["quat"]\n[signals.angular_velocity_frd]\ncolumns = ["gyro"]\n'
                       '[signals.motor_output]\ncolumns = ["esc"]\n')
    return path, mapping, fl


def test_fit_reads_list_valued_cells_through_mapping_and_names_its_splits(tmp_path, capsys):
    paths = [foreign_csv(tmp_path, seed=s)[:2] for s in range(3)]
    mapping = paths[0][1]
    out = tmp_path / "fit"
    rc = main(["fit", *[str(p) for p, _ in paths], "--mapping", str(mapping), "--model", "baseline", "--epochs", "2",
               "--ensemble", "1", "--vehicle", "sih_quadx", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    # no setpoint in these logs: auto takes the kinematic wrench; the flights are airborne throughout (no arming
    # or land detector, motors never idle): one in-air interval each, not "no in-air interval"
    assert summary["dataset"]["wrench_source"] == "kinematic"
    assert summary["dataset"]["wrench_source_requested"] == "auto"
    info = summary["split_info"]
    named = sorted(sum(info["flights"].values(), []))
    assert named == sorted(str(p) for p, _ in paths)  # every flight named once, in exactly one split
    for split in ("train", "val", "test"):
        assert info["segments"][split] and all(len(seg) == 3 for seg in info["segments"][split])
    for log in summary["dataset"]["logs"]:
        assert log["in_air_samples"] > 1500  # ~20 s at 100 Hz minus the settling margins
    # the canonical reader still refuses a foreign CSV and names the option
    rc = main(["inspect", str(paths[0][0])])
    assert rc != 0 and "mapping" in capsys.readouterr().err


def test_list_cells_of_the_wrong_length_name_the_line(tmp_path):
    from px4mix.errors import LogFormatError
    from px4mix.logs.csv.reader import read_csv_log

    p = tmp_path / "bad.csv"
    p.write_text('t,acc\n0.0,"[1, 2, 3]"\n0.1,"[1, 2]"\n')
    m = {"time": {"column": "t"}, "signals": {"specific_force_frd": {"columns": ["acc"]}}}
    with pytest.raises(LogFormatError, match=r"bad\.csv: column 'acc' line 3: list of 2 elements, other rows have 3"):
        read_csv_log(p, mapping=m)
    p.write_text('t,acc\n0.0,"[1, 2, 3]"\n0.1,"[1, 2, 4]"\n')
    m = {"time": {"column": "t"}, "signals": {"battery_voltage": {"columns": ["acc[5]"]}}}
    with pytest.raises(LogFormatError, match=r"holds lists of 3 elements, the mapping reads element 5"):
        read_csv_log(p, mapping=m)


def test_every_log_reading_command_takes_mapping():
    from px4mix.cli import build_parser

    for argv in (["fit", "a.csv", "--out", "o"], ["evaluate", "m", "a.csv"], ["gap", "a.csv"], ["inspect", "a.csv"],
                 ["convert", "a.csv", "--to", "csv"], ["export", "m", "--out", "o"]):
        args = build_parser(argv[0]).parse_args(argv + ["--mapping", "acsl"])
        assert args.mapping == "acsl", argv


def test_partial_vehicle_file_is_completed_from_the_log(tmp_path):
    """Mass only: no longer refused against PX4's default SIH_T_MAX the user never set; the rest comes from the log."""
    toml = tmp_path / "heavy.toml"
    toml.write_text("[params]\nSIH_MASS = 3.0\n")  # 3 kg needs 7.4 N per rotor: above the default SIH_T_MAX 5 N
    veh = load_vehicle(toml)
    assert veh.mass_kg == 3.0 and not veh.stated("SIH_T_MAX")
    big = VEH.with_params(**{f"CA_ROTOR{i}_CT": 12.0 for i in range(4)}, SIH_T_MAX=12.0, SIH_IXX=0.05)
    log = synthetic_flight(big, duration_s=5, seed=1).log
    done, src = vehicle_for([log], veh)
    assert done.mass_kg == 3.0 and done.inertia_kgm2[0] == 0.05 and done.rotors[0].ct == 12.0
    assert "taken from the log" in src
    assert done.sources["SIH_MASS"].endswith("heavy.toml") and "log" in done.sources["SIH_IXX"]


def test_setpoint_wrench_reads_the_si_signal_and_auto_reports_both(tmp_path):
    from px4mix.flightlog import Signal

    fl = synthetic_flight(VEH, duration_s=15, seed=2, thr_mdl_fac=0.4)
    log = fl.log
    t = fl.extra["t_s"]
    w = fl.extra["thrust_cmd_n"] @ VEH.wrench_matrix().T  # [F_up, M] the rotors were commanded to produce
    si = np.column_stack([-w[:, 0], w[:, 1:]])  # canonical FRD: fz < 0 is up
    log.signals.pop(S.THRUST_SETPOINT)
    log.signals.pop(S.TORQUE_SETPOINT)
    log.add(Signal.make(S.WRENCH_SETPOINT, t, si, "test"))
    ds = build_dataset([log], VEH)
    assert ds.config.wrench_source.value == "setpoint" and ds.info["wrench_source_requested"] == "auto"
    idx = np.searchsorted(t, ds.t_s)
    np.testing.assert_allclose(ds.u, w[idx], rtol=1e-9, atol=1e-9)  # the SI signal, not a rescaled PX4 setpoint
    cmp_ = ds.info["wrench_comparison"]
    assert cmp_["F_z"]["correlation"] > 0.99 and abs(cmp_["F_z"]["ratio_of_means"] - 1) < 0.01
    kin = build_dataset([log], VEH, DatasetConfig(wrench_source="kinematic"))
    assert kin.config.wrench_source.value == "kinematic" and "setpoint" in kin.wrenches


def test_kinematic_wrench_adds_back_stated_drag():
    from px4mix.dynamics import build_dynamics

    fl = synthetic_flight(VEH, duration_s=10, seed=3).log
    plain = build_dynamics(fl, VEH)
    dragged = build_dynamics(fl, VEH.with_params(SIH_KDV=0.4))
    v_up = np.einsum("ij,ij->i", plain.state["velocity_ned_mps"], -_up(plain.state["q_wxyz"]))
    np.testing.assert_allclose(dragged.wrench["kinematic"][:, 0] - plain.wrench["kinematic"][:, 0], 0.4 * v_up,
                               atol=1e-9)


def _up(q):
    from px4mix.frames import R_frd2ned_from_quat

    return R_frd2ned_from_quat(q)[..., :, 2]


def test_export_takes_the_recommended_model_of_a_fit_directory(tmp_path, capsys):
    fit_dir = tmp_path / "fit"
    (fit_dir / "models" / "baseline").mkdir(parents=True)
    logs = [synthetic_flight(VEH, duration_s=12, seed=s, thr_mdl_fac=0.4).log for s in range(3)]
    from px4mix.models.pipeline import FitConfig, fit_logs

    s = fit_logs(logs, FitConfig(models=("baseline",), epochs=2, ensemble=1, progress=False), vehicle=VEH,
                 out_dir=fit_dir)
    assert s["recommended"] == "baseline"
    rc = main(["export", str(fit_dir), "--out", str(tmp_path / "exp"), "--no-onnx"])
    out = capsys.readouterr().out
    assert rc == 0 and "took 'baseline', the model" in out and (tmp_path / "exp" / "export.json").is_file()
    summary = json.loads((fit_dir / "fit.json").read_text())
    summary["recommended"] = None
    (fit_dir / "fit.json").write_text(json.dumps(summary))
    from px4mix.models.artifact import resolve_model_dir

    with pytest.raises(InputFileError, match="fit.json recommends no model.*models/\\{baseline\\}"):
        resolve_model_dir(fit_dir)


def test_fit_json_holds_no_value_outside_its_physical_range(tmp_path):
    """Short noisy hovers (commands 0.53-0.62): THR_MDL_FAC and T_max are null with the reason, never 6.95 or a
    negative thrust."""
    from px4mix.models.synthetic import SyntheticEffects

    logs = [synthetic_flight(VEH, duration_s=8, seed=s, thr_mdl_fac=0.37, height_range_m=(2.0, 2.1),
                             effects=SyntheticEffects(noise_std=0.3)).log for s in range(3)]
    from px4mix.models.pipeline import FitConfig, fit_logs

    s = fit_logs(logs, FitConfig(models=("baseline",), epochs=2, ensemble=1, progress=False), vehicle=VEH,
                 out_dir=tmp_path)
    fit = s["px4_params"]["fit"]
    values = [fit["thr_mdl_fac"]["value"]] + [e["value"] for e in fit["t_max_n"]]
    for v in values:
        assert v is None or 0.0 <= v
    assert fit["thr_mdl_fac"]["value"] is None and all(e["value"] is None for e in fit["t_max_n"])
    assert "commands span 0.5" in fit["reason"] and "throttle sweep" in fit["reason"]
    assert s["px4_params"]["THR_MDL_FAC"] is None and not (tmp_path / "px4_params.params").exists()
    lo, hi = fit["diagnostics"]["thr_mdl_fac_ci95_if_forced"]
    assert 0.0 <= lo <= 0.37 <= hi <= 1.0  # the honest interval still holds the truth
    text = (tmp_path / "fit.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
