"""QGroundControl .params files (read and written) and the text-file reading vehicle files share; no vehicle
model here (px4mix.vehicle builds descriptions from what these read)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from px4mix.errors import InputFileError, LogFormatError


def read_qgc_params(path: str | Path) -> dict[str, float]:
    """QGroundControl .params: lines ``sysid compid NAME VALUE TYPE`` (tab separated), ``#`` comments."""
    path = Path(path)
    params: dict[str, float] = {}
    for lineno, line in enumerate(read_text(path).splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 4:
            raise LogFormatError(f"{path}:{lineno}: expected 'sysid compid NAME VALUE TYPE', got '{line[:60]}'")
        try:
            params[parts[2]] = float(parts[3])
        except ValueError:
            raise LogFormatError(f"{path}:{lineno}: value of {parts[2]} is not a number: '{parts[3]}'") from None
    if not params:
        raise LogFormatError(f"{path}: no parameters found")
    return params


def write_qgc_params(path: str | Path, params: Mapping[str, float], comments: list[str] | None = None) -> None:
    """Write a QGroundControl .params file (type 6 for integral values, 9 otherwise)."""
    from px4mix.io import atomic_write_text

    lines = [f"# {c}" for c in (comments or [])]
    lines.append("# Vehicle-Id Component-Id Name Value Type")
    for k in sorted(params):
        v = float(params[k])
        is_int = v.is_integer() and (k.startswith(("CA_ROTOR_COUNT", "MC_AIRMODE", "BAT1_N_CELLS")) or k.endswith("_EN"))
        lines.append(f"1\t1\t{k}\t{int(v) if is_int else repr(v)}\t{6 if is_int else 9}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_text(path: Path) -> str:
    """A UTF-8 text file, or the error naming why it is not one."""
    if not path.exists():
        raise InputFileError(f"{path}: no such file")
    if path.is_dir():
        raise InputFileError(f"{path}: is a directory, expected a file")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise LogFormatError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
