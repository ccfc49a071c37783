"""`px4mix export`: model artifact -> export directory (C kernel, header, export.json, ONNX, held-out data).

Export directory layout (written to a temporary directory and renamed when complete):
  <prefix>.c, <prefix>.h, <prefix>_quant.h   the generated C (integer kernel; float quantisation helper)
  <prefix>_px4.h                               feature ids + setpoint -> wrench matrix for the PX4 module
  export.json                                  the QuantPlan and everything CMixer and verify need
  model/                                       copy of the exported artifact (float reference for verify)
  heldout.npz                                  held-out inputs u (N, 4), x (N, n_x) for the accuracy check
  mixer.onnx                                   the whole float mixer (normalisation .. output scaling)
"""

from __future__ import annotations

import enum
import hashlib
import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from px4mix import __version__
from px4mix.errors import ConfigError, InputFileError, LogFormatError
from px4mix.export.cgen import generate_c, validate_prefix
from px4mix.export.px4gen import generate_px4_header, setpoint_to_wrench_matrix
from px4mix.export.quantize import QuantOptions, QuantPlan, build_plan, default_calibration
from px4mix.io import atomic_output_dir
from px4mix.models.artifact import MixerArtifact, load_artifact, save_artifact

log = logging.getLogger(__name__)
EXPORT_FORMAT = "px4mix-export"
EXPORT_VERSION = 1
HELDOUT_FRACTION = 0.2


class Target(str, enum.Enum):
    PORTABLE = "portable"
    CORTEX_M4 = "cortex-m4"
    CORTEX_M7 = "cortex-m7"


TARGET_CFLAGS = {
    Target.PORTABLE: "-std=c99 -O2",
    Target.CORTEX_M4: "-mcpu=cortex-m4 -mthumb -O3 (ARMv7E-M: SMLAD/USAT path via __ARM_FEATURE_DSP)",
    Target.CORTEX_M7: "-mcpu=cortex-m7 -mthumb -O3 (ARMv7E-M: SMLAD/USAT path via __ARM_FEATURE_DSP)",
}


@dataclass(frozen=True)
class ExportInfo:
    directory: Path
    plan: QuantPlan
    prefix: str
    files: tuple[str, ...]


LOG_SUFFIXES = (".ulg", ".bin", ".tlog", ".csv", ".log")


def load_calibration(path: str | Path, art: MixerArtifact, vehicle=None) -> tuple[np.ndarray, np.ndarray]:
    """Calibration inputs: an .npz with ``u`` (N, 4) wrench and ``x`` (N, n_features) in the model's order, or
    flight logs (a log file or a directory of logs) turned into the fitting dataset (in-air samples, kinematic
    wrench and the model's features; vehicle from the log parameters unless given)."""
    path = Path(path)
    if path.is_dir() or path.suffix.lower() in LOG_SUFFIXES:
        from px4mix.models.dataset import build_dataset
        from px4mix.models.pipeline import load_logs, vehicle_for

        logs = load_logs([path])
        veh, _ = vehicle_for(logs, vehicle)
        ds = build_dataset(logs, veh)
        return np.asarray(ds.u, dtype=np.float64), np.asarray(ds.features(art.features), dtype=np.float64).reshape(len(ds.u), -1)
    if not path.is_file():
        raise InputFileError(f"{path}: calibration file not found")
    if path.suffix.lower() != ".npz":
        raise ConfigError(f"{path}: calibration must be a flight log ({', '.join(LOG_SUFFIXES)}) or an .npz with "
                          "arrays 'u' (N,4) and 'x' (N,n_features)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise LogFormatError(f"{path}: unreadable npz: {e}") from None
    if "u" not in arrays:
        raise ConfigError(f"{path}: lacks array 'u' (N, 4 desired wrench [F_z N, M_x, M_y, M_z N m])")
    u = arrays["u"].astype(np.float64)
    nx = len(art.features)
    x = arrays.get("x", np.zeros((len(u), 0))).astype(np.float64)
    if u.ndim != 2 or u.shape[1] != 4:
        raise ConfigError(f"{path}: 'u' has shape {u.shape}, expected (N, 4)")
    if x.shape != (len(u), nx):
        raise ConfigError(f"{path}: 'x' has shape {x.shape}, expected ({len(u)}, {nx}) for features {art.features}")
    if "x_names" in arrays and list(arrays["x_names"].astype(str)) != art.features:
        raise ConfigError(f"{path}: x_names {list(arrays['x_names'])} differ from the model's {art.features}")
    return u, x


def split_heldout(u: np.ndarray, x: np.ndarray, seed: int) -> tuple[tuple, tuple]:
    """Contiguous blocks (time-series honest): every 5th block of 200 samples is held out."""
    n = len(u)
    block = np.arange(n) // 200
    held = (block % 5) == (seed % 5)
    if held.all() or not held.any():
        held = np.zeros(n, bool)
        held[-max(1, int(n * HELDOUT_FRACTION)):] = True
    return (u[~held], x[~held]), (u[held], x[held])


def export_model(model_dir: str | Path, out_dir: str | Path, *, target: Target | str = Target.PORTABLE,
                 calibration: str | Path | tuple[np.ndarray, np.ndarray] | None = None,
                 prefix: str = "px4mix_mixer", opts: QuantOptions = QuantOptions(), onnx: bool = True,
                 seed: int = 0, vehicle=None) -> ExportInfo:
    """Quantise, generate and write the export. ``vehicle`` (a VehicleDescription, preset name or file) gives the
    PX4 module its setpoint -> wrench matrix; without it the module refuses to run."""
    target = Target(target)
    validate_prefix(prefix)
    art = model_dir if isinstance(model_dir, MixerArtifact) else load_artifact(model_dir)
    out_dir = Path(out_dir)
    if not isinstance(model_dir, MixerArtifact) and Path(model_dir).resolve() == out_dir.resolve():
        raise ConfigError(f"{out_dir}: export directory must differ from the model directory")
    if calibration is None:
        u, x = default_calibration(art)
        cal_source = "synthetic: model normalisation mean +- 3 std"
    elif isinstance(calibration, tuple):
        u, x = (np.asarray(a, dtype=np.float64) for a in calibration)
        cal_source = "in-memory arrays"
    else:
        veh = vehicle
        if isinstance(vehicle, (str, Path)):
            from px4mix.vehicle import load_vehicle

            veh = load_vehicle(vehicle)
        u, x = load_calibration(calibration, art, veh)
        cal_source = str(calibration)
    x = x.reshape(len(u), -1)
    (u_cal, x_cal), (u_held, x_held) = split_heldout(u, x, seed)
    plan = build_plan(art, u_cal, x_cal, opts)
    files = generate_c(plan, prefix)
    S, vname = None, None
    if vehicle is not None:
        from px4mix.vehicle import load_vehicle

        vehicle = load_vehicle(vehicle) if isinstance(vehicle, (str, Path)) else vehicle
        if vehicle.rotor_count != art.n_motors:
            raise ConfigError(f"vehicle {vehicle.name} has {vehicle.rotor_count} rotors, model has {art.n_motors}")
        S, vname = setpoint_to_wrench_matrix(vehicle), vehicle.name
    files[f"{prefix}_px4.h"] = generate_px4_header(plan, prefix, art.features, S, vname)
    with atomic_output_dir(out_dir) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)
        save_artifact(tmp / "model", MixerArtifact(dict(art.meta), dict(art.weights)))
        np.savez(tmp / "heldout.npz", u=u_held, x=x_held, x_names=np.array(art.features, dtype=str))
        onnx_info = None
        if onnx:
            from px4mix.export.onnx_export import export_onnx

            onnx_info = export_onnx(art, tmp / "mixer.onnx", check_inputs=(u_held, x_held))
        meta = {
            "format": EXPORT_FORMAT, "format_version": EXPORT_VERSION, "px4mix_version": __version__,
            "prefix": prefix, "target": target.value, "recommended_cflags": TARGET_CFLAGS[target],
            "vehicle": vname,
            "model_kind": art.kind, "features": art.features, "n_motors": art.n_motors,
            "model_weights_sha256": art.weights_sha256(),
            "calibration": {"source": cal_source, "n_calibration": int(len(u_cal)), "n_heldout": int(len(u_held)),
                            "margin": opts.margin, "hidden_margin": opts.hidden_margin},
            "output": {"units": art.meta["output"].get("units", "command"), "range": [plan.out_lo, plan.out_hi]},
            "files": {name: hashlib.sha256(text.encode()).hexdigest() for name, text in files.items()},
            "onnx": onnx_info,
            "plan": plan.to_json(),
        }
        (tmp / "export.json").write_text(json.dumps(meta, indent=1) + "\n")
    log.info("exported %s model (%d motors) to %s", art.kind, art.n_motors, out_dir)
    return ExportInfo(out_dir, plan, prefix, tuple(files))


@dataclass(frozen=True)
class ExportDir:
    """A loaded export directory."""

    directory: Path
    meta: dict
    plan: QuantPlan

    @property
    def prefix(self) -> str:
        return self.meta["prefix"]

    def artifact(self) -> MixerArtifact:
        return load_artifact(self.directory / "model")

    def heldout(self) -> tuple[np.ndarray, np.ndarray]:
        with np.load(self.directory / "heldout.npz", allow_pickle=False) as z:
            return np.asarray(z["u"], dtype=np.float64), np.asarray(z["x"], dtype=np.float64)

    def sources(self) -> list[Path]:
        return [self.directory / f"{self.prefix}.c"]


def load_export(directory: str | Path) -> ExportDir:
    directory = Path(directory)
    path = directory / "export.json"
    if not path.is_file():
        raise InputFileError(f"{directory}: not an export directory (no export.json)")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LogFormatError(f"{path}: invalid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise LogFormatError(f"{path}: not a px4mix export (a JSON {type(meta).__name__}, not an object)")
    if meta.get("format") != EXPORT_FORMAT:
        raise LogFormatError(f"{path}: not a px4mix export (format={meta.get('format')!r})")
    if "format_version" not in meta:
        raise LogFormatError(f"{path}: not a px4mix export (no format_version)")
    version = meta["format_version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise LogFormatError(f"{path}: format_version must be an integer, got {version!r:.40}")
    if version > EXPORT_VERSION:
        raise LogFormatError(f"{path}: export format_version {version} is newer than this px4mix")
    try:
        plan = QuantPlan.from_json(meta["plan"])
    except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as e:
        raise LogFormatError(f"{path}: bad plan: {type(e).__name__}: {e}") from None
    files = meta.get("files", {})
    if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        raise LogFormatError(f"{path}: 'files' must map file names to sha256 digests")
    for name, digest in files.items():
        f = directory / name
        if not f.is_file():
            raise InputFileError(f"{directory}: missing {name}")
        if hashlib.sha256(f.read_bytes()).hexdigest() != digest:
            raise LogFormatError(f"{f}: file changed since export (hash mismatch); re-export")
    return ExportDir(directory, meta, plan)


def copy_sources(exp: ExportDir, dest: Path) -> list[Path]:
    dest.mkdir(parents=True, exist_ok=True)
    out = []
    for name in exp.meta.get("files", {}):
        out.append(Path(shutil.copy2(exp.directory / name, dest / name)))
    return out
