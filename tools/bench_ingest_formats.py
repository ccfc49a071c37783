#!/usr/bin/env python3
"""Ingestion benchmark for the tlog, DataFlash and CSV readers against the bare parsers they build on.

Each round runs every method once, interleaved, so machine load hits all alike; the median of ``--rounds`` and
the ratio reader/bare are reported, plus the tracemalloc peak of one reader call as a multiple of the file size.
  DataFlash  bare: pymavlink DFReader, every message decoded (recv_msg loop)   reader: read_dataflash
  tlog       bare: pymavlink mavutil.mavlink_connection(.tlog) recv_msg loop   reader: read_tlog
             (on a 180 s synthetic flight written by write_tlog: every message type the reader maps)
  CSV        bare: pandas.read_csv of the same file                           reader: read_csv_log + acsl mapping

    python tools/bench_ingest_formats.py [--rounds 5] [--tlog-duration 180]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from measure import time_call, traced_peak  # noqa: E402
LOGS = REPO.parent / "shared" / "logs"

from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName as S  # noqa: E402
from px4mix.frames import quat_from_euler  # noqa: E402
from px4mix.logs.csv.reader import read_csv_log  # noqa: E402
from px4mix.logs.dataflash.reader import read_dataflash  # noqa: E402
from px4mix.logs.tlog.reader import read_tlog  # noqa: E402
from px4mix.logs.tlog.writer import write_tlog  # noqa: E402


def bare_dataflash(path):
    from pymavlink import DFReader

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        r = DFReader.DFReader_binary(str(path))
        n = 0
        while r.recv_msg() is not None:
            n += 1
    return n


def bare_tlog(path):
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path))
    n = 0
    while m.recv_msg() is not None:
        n += 1
    return n


def bare_csv(path):
    import pandas as pd

    return len(pd.read_csv(path, sep=",", header=0, skipinitialspace=True))


def synthetic_tlog(path: Path, duration_s: float) -> Path:
    t = np.arange(0.0, duration_s, 0.02)  # 50 Hz attitude/position, 25 Hz IMU/motors, 2 Hz battery
    eul = np.stack([0.2 * np.sin(t), 0.1 * np.cos(t), np.sin(0.05 * t)], axis=1)
    log = FlightLog({}, LogMetadata(path="bench", source_format="synthetic", autopilot="px4",
                                    vehicle_type="multicopter", rotor_count=4))
    for name, tt, v in [(S.EULER, t, eul), (S.ATTITUDE_Q, t, quat_from_euler(eul)), (S.ANGULAR_VELOCITY, t, eul),
                        (S.POSITION_NED, t, eul * 10), (S.VELOCITY_NED, t, eul), (S.SPECIFIC_FORCE, t[::2], eul[::2]),
                        (S.MOTOR_OUTPUT, t[::2], 0.5 + 0.1 * np.sin(np.outer(t[::2], [1, 2, 3, 4]))),
                        (S.MOTOR_DEMAND, t[::2], 0.4 + 0.1 * np.sin(np.outer(t[::2], [1, 2, 3, 4]))),
                        (S.BATTERY_VOLTAGE, t[::25], 16.8 - 0.001 * t[::25]), (S.BATTERY_CURRENT, t[::25], 12 + 0 * t[::25])]:
        log.add(Signal.make(name, tt, v, "bench"))
    write_tlog(path, log)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--tlog-duration", type=float, default=180.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tlog = synthetic_tlog(Path(tmp) / "bench.tlog", args.tlog_duration)
        cases = [
            ("DataFlash log171.bin", LOGS / "ardupilot" / "log171.bin", bare_dataflash, read_dataflash),
            (f"tlog synthetic {args.tlog_duration:g} s", tlog, bare_tlog, read_tlog),
            ("CSV ACSL log", LOGS / "acsl" / "log_20240613_115633.log", bare_csv,
             lambda p: read_csv_log(p, mapping="acsl")),
        ]
        print(f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
              f"load average {os.getloadavg()[0]:.1f}, {args.rounds} rounds")
        print("| file | size | bare parse (median) | reader (median) | reader / bare | peak memory bare / reader "
              "(x file size) |")
        print("|---|---|---|---|---|---|")
        for label, path, bare, reader in cases:
            if not path.exists():
                print(f"| {label} | missing: {path} | | | | |")
                continue
            tb, tr = [], []
            for _ in range(args.rounds):
                tb.append(time_call(bare, path))
                tr.append(time_call(reader, path))
            b, r = statistics.median(tb), statistics.median(tr)
            size = path.stat().st_size
            pb, pr = traced_peak(bare, path), traced_peak(reader, path)
            print(f"| {label} | {size / 1e6:.2f} MB | {b:.3f} s | {r:.3f} s | {r / b:.2f}x | "
                  f"{pb / 1e6:.1f} MB ({pb / size:.1f}x) / {pr / 1e6:.1f} MB ({pr / size:.1f}x) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
