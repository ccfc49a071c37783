"""Ground-truth sidecar next to a simulated log: round trip, schema checks, atomicity, bad input."""

from __future__ import annotations

import enum
import json
import os
from dataclasses import dataclass

import numpy as np
import pytest

from px4mix.errors import ConfigError, LogFormatError
from px4mix.logs.sidecar import SCHEMA_VERSION, read_truth_sidecar, sidecar_path, write_truth_sidecar


class Effect(str, enum.Enum):
    GROUND_EFFECT = "ground_effect"
    WEAK_MOTOR = "weak_motor"


@dataclass(frozen=True)
class WeakMotor:
    motor: int
    efficiency: float


def test_round_trip_converts_numpy_enums_dataclasses(tmp_path):
    log = tmp_path / "flight.ulg"
    truth = {
        "effects": [Effect.GROUND_EFFECT, Effect.WEAK_MOTOR],
        "weak_motor": WeakMotor(motor=np.int64(2), efficiency=np.float32(0.75)),
        "wind_ned_mps": np.array([1.5, -0.25, 0.0]),
        "seed": 7,
        "gust": float("nan"),
        Effect.GROUND_EFFECT: {"rotor_radius_m": 0.1},
    }
    path = write_truth_sidecar(log, truth)
    assert path == tmp_path / "flight.truth.json" == sidecar_path(log)
    doc = json.loads(path.read_text())
    assert doc["schema"] == "px4mix.truth" and doc["schema_version"] == SCHEMA_VERSION and doc["log"] == "flight.ulg"
    back = read_truth_sidecar(log)
    assert back == {
        "effects": ["ground_effect", "weak_motor"],
        "weak_motor": {"motor": 2, "efficiency": 0.75},
        "wind_ned_mps": [1.5, -0.25, 0.0],
        "seed": 7,
        "gust": None,
        "ground_effect": {"rotor_radius_m": 0.1},
    }
    assert sorted(os.listdir(tmp_path)) == ["flight.truth.json"]  # no temporary file left behind


def test_absent_sidecar_is_none_and_bad_ones_are_log_format_errors(tmp_path):
    log = tmp_path / "f.ulg"
    assert read_truth_sidecar(log) is None
    side = sidecar_path(log)
    side.write_text("{not json")
    with pytest.raises(LogFormatError, match=r"f\.truth\.json: invalid JSON at line 1"):
        read_truth_sidecar(log)
    side.write_text(json.dumps({"schema": "other", "truth": {}}))
    with pytest.raises(LogFormatError, match="not a px4mix truth sidecar"):
        read_truth_sidecar(log)
    side.write_text(json.dumps({"schema": "px4mix.truth", "schema_version": SCHEMA_VERSION + 1, "truth": {}}))
    with pytest.raises(LogFormatError, match="newer than this px4mix reads"):
        read_truth_sidecar(log)
    side.write_text(json.dumps({"schema": "px4mix.truth", "schema_version": 1, "truth": [1]}))
    with pytest.raises(LogFormatError, match="field 'truth' must be an object"):
        read_truth_sidecar(log)
    side.write_bytes(b"\xff\xfe")
    with pytest.raises(LogFormatError, match="not a text file"):
        read_truth_sidecar(log)


def test_unstorable_values_are_refused_without_touching_the_existing_sidecar(tmp_path):
    log = tmp_path / "f.ulg"
    write_truth_sidecar(log, {"a": 1})
    before = sidecar_path(log).read_bytes()
    with pytest.raises(ConfigError, match=r"wind\.gust_max: infinite value"):
        write_truth_sidecar(log, {"wind": {"gust_max": float("inf")}})
    with pytest.raises(ConfigError, match=r"obj: cannot store a object"):
        write_truth_sidecar(log, {"obj": object()})
    with pytest.raises(ConfigError, match="expected a dict"):
        write_truth_sidecar(log, [1, 2])
    assert sidecar_path(log).read_bytes() == before
    assert read_truth_sidecar(log) == {"a": 1}
