"""Ground-truth sidecar: a JSON file next to a simulated log holding what the log itself must not reveal
(the active effects and their parameters), so diagnosis can be scored against the truth.

``flight.ulg`` -> ``flight.truth.json``. Document: ``{"schema": "px4mix.truth", "schema_version": 1,
"log": "<log file name>", "created_by": "px4mix <version>", "truth": {...}}``. Values are converted to plain JSON
(numpy arrays -> lists, enums -> values, dataclasses -> dicts, NaN -> null); infinities are refused.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from px4mix import __version__
from px4mix.errors import ConfigError, InputFileError, LogFormatError
from px4mix.io import atomic_write_text

SCHEMA = "px4mix.truth"
SCHEMA_VERSION = 1


def sidecar_path(ulog_path: str | Path) -> Path:
    """Where the sidecar of a log lives: same folder, the log's suffix replaced by ``.truth.json``."""
    p = Path(ulog_path)
    return p.with_suffix(".truth.json") if p.suffix else p.with_name(p.name + ".truth.json")


def _plain(value: Any, where: str) -> Any:
    if isinstance(value, enum.Enum):
        return _plain(value.value, where)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain(dataclasses.asdict(value), where)
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            key = k.value if isinstance(k, enum.Enum) else k
            if not isinstance(key, str):
                raise ConfigError(f"truth sidecar: key {key!r} at {where or 'top level'} is not a string")
            out[key] = _plain(v, f"{where}.{key}" if where else key)
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where)
    if isinstance(value, np.generic):
        return _plain(value.item(), where)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return None
        if math.isinf(value):
            raise ConfigError(f"truth sidecar: {where}: infinite value cannot be stored in JSON")
        return value
    if value is None or isinstance(value, (bool, int, str)):
        return value
    raise ConfigError(f"truth sidecar: {where}: cannot store a {type(value).__name__} in JSON")


def write_truth_sidecar(ulog_path: str | Path, truth: dict) -> Path:
    """Write ``truth`` atomically to the log's sidecar; returns the sidecar path."""
    if not isinstance(truth, dict):
        raise ConfigError(f"truth sidecar: expected a dict, got {type(truth).__name__}")
    doc = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "log": Path(ulog_path).name,
        "created_by": f"px4mix {__version__}",
        "truth": _plain(truth, ""),
    }
    path = sidecar_path(ulog_path)
    atomic_write_text(path, json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return path


def read_truth_sidecar(ulog_path: str | Path) -> dict | None:
    """The truth dict of a log's sidecar, or None when the log has none."""
    path = sidecar_path(ulog_path)
    if not path.exists():
        return None
    if path.is_dir():
        raise InputFileError(f"{path}: is a directory, expected a truth sidecar file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise LogFormatError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
    except json.JSONDecodeError as e:
        raise LogFormatError(f"{path}: invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    except OSError as e:
        raise InputFileError(f"{path}: cannot read: {e.strerror}") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise LogFormatError(f"{path}: not a px4mix truth sidecar (field 'schema' is not '{SCHEMA}')")
    version = doc.get("schema_version")
    if not isinstance(version, int) or version < 1:
        raise LogFormatError(f"{path}: field 'schema_version' must be a positive integer, got {version!r}")
    if version > SCHEMA_VERSION:
        raise LogFormatError(f"{path}: schema_version {version} is newer than this px4mix reads ({SCHEMA_VERSION})")
    truth = doc.get("truth")
    if not isinstance(truth, dict):
        raise LogFormatError(f"{path}: field 'truth' must be an object")
    return truth
