"""CSV column mappings in the fleet: given per log (manifest column ``mapping``) or for a whole scan
(``fleet scan --mapping``), stored in logs.parquet (``mapping``, ``mapping_sha256``), so every later fleet command
(gap, fit, ident) reads the log the way the scan did and a re-run uses the same mapping without being told again.

A mapping is a TOML file (a path: absolute, or relative to the manifest's folder / the working directory) or the
name of a bundled one (px4mix/data/mappings, e.g. ``acsl``). It applies only to logs detected as CSV/text: a
scan-wide mapping leaves the ULog, tlog and DataFlash logs of the same folder alone. Its content hash is stored so
that editing the file rescans the logs that use it and recomputes their analyses.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from px4mix.errors import InputFileError


def resolve_mapping(value: str | Path | None, base_dir: str | Path | None = None) -> tuple[str, str] | None:
    """(stored name, sha256 of the TOML) of a mapping: the absolute path of a file, or a bundled mapping's name.
    None for no mapping. Raises InputFileError naming the bundled mappings when neither exists."""
    if value is None or str(value).strip() == "":
        return None
    from px4mix.logs.csv.reader import MAPPINGS_DIR

    text = str(value).strip()
    p = Path(text)
    candidates = [p] if p.is_absolute() else ([Path(base_dir) / p] if base_dir is not None else []) + [p]
    for c in candidates:
        if c.is_file():
            c = c.resolve()
            return str(c), hashlib.sha256(c.read_bytes()).hexdigest()
    bundled = MAPPINGS_DIR / f"{text}.toml"
    if bundled.is_file():
        return text, hashlib.sha256(bundled.read_bytes()).hexdigest()
    names = ", ".join(sorted(q.stem for q in MAPPINGS_DIR.glob("*.toml"))) or "none"
    raise InputFileError(f"{text}: no such mapping file (bundled mappings: {names})")


def read_fleet_log(path: str | Path, mapping: str | None):
    """read_log with ``mapping`` applied where the log is CSV/text (detected), without it otherwise."""
    from px4mix.logs import detect_format, read_log

    if mapping and detect_format(path) == "csv":
        return read_log(path, mapping=mapping)
    return read_log(path)
