#!/usr/bin/env python3
"""Benchmark the ULog writer: a synthetic flight with every PX4 topic written by write_px4_ulog.

Reports the wall time of write_px4_ulog for a DURATION-second flight (median of REPEAT runs), the share spent in
the generic ULogWriter, and, as a same-process baseline, pyulog's own ULog.write_ulog (per-record, per-field
struct.pack) writing the same data on a shorter flight. The ratio is the number to trust on a loaded machine.

    python tools/bench_ulog_writer.py [--duration 180] [--repeat 5] [--baseline-duration 20]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from px4mix.flightlog import FlightLog, LogMessage, LogMetadata, Signal, SignalName as S  # noqa: E402
from px4mix.frames import quat_from_euler  # noqa: E402
from px4mix.logs.px4.ulog_writer import write_px4_ulog  # noqa: E402
from px4mix.vehicle import preset  # noqa: E402


def synthetic_flight(duration_s: float, fast_hz: float = 250.0, slow_hz: float = 50.0, n: int = 4) -> FlightLog:
    """Rates like a high-rate PX4 profile: attitude, rates and accelerations fast; the rest at 50 Hz."""
    rng = np.random.default_rng(1)
    tf, ts = np.arange(0, duration_s, 1 / fast_hz), np.arange(0, duration_s, 1 / slow_hz)
    sig = {}

    def add(name, t, v):
        sig[name] = Signal.make(name, t, v, "bench")

    add(S.POSITION_NED, ts, rng.normal(size=(ts.size, 3)))
    add(S.VELOCITY_NED, ts, rng.normal(size=(ts.size, 3)))
    add(S.ACCELERATION_NED, ts, rng.normal(size=(ts.size, 3)))
    add(S.ATTITUDE_Q, tf, quat_from_euler(rng.normal(scale=0.2, size=(tf.size, 3))))
    add(S.ANGULAR_VELOCITY, tf, rng.normal(size=(tf.size, 3)))
    add(S.ANGULAR_ACCELERATION, tf, rng.normal(size=(tf.size, 3)))
    add(S.SPECIFIC_FORCE, tf, rng.normal(size=(tf.size, 3)))
    add(S.THRUST_SETPOINT, tf, rng.normal(size=(tf.size, 3)))
    add(S.TORQUE_SETPOINT, tf, rng.normal(size=(tf.size, 3)))
    add(S.MOTOR_DEMAND, tf, rng.random((tf.size, n)))
    add(S.MOTOR_OUTPUT, tf, rng.random((tf.size, n)))
    add(S.BATTERY_VOLTAGE, ts, 16 - ts * 0.01)
    add(S.BATTERY_CURRENT, ts, 10 + rng.random(ts.size))
    add(S.BATTERY_SCALE, ts, 1 + 0 * ts)
    add(S.ESC_RPM, ts, 5000 + 100 * rng.random((ts.size, n)))
    add(S.ESC_VOLTAGE, ts, 16 + rng.random((ts.size, n)))
    add(S.ESC_CURRENT, ts, 3 + rng.random((ts.size, n)))
    add(S.LANDED, np.array([0.0, 2.0, duration_s - 2]), [1, 0, 1])
    add(S.ARMED, np.array([0.0, 1.0, duration_s - 1]), [0, 1, 0])
    meta = LogMetadata(path="bench", source_format="sim", rotor_count=n,
                       messages=[LogMessage(float(t), "INFO", f"message {k}") for k, t in enumerate(ts[::500])])
    return FlightLog(sig, meta)


def timed(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=180.0, help="flight length, s")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline-duration", type=float, default=20.0, help="flight length for the pyulog baseline")
    args = ap.parse_args()
    params = dict(preset("sih_quadx").params)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.ulg"
        log = synthetic_flight(args.duration)
        n_samples = sum(len(s) for s in log.signals.values())
        write_px4_ulog(out, log, params)  # warm-up
        times = timed(lambda: write_px4_ulog(out, log, params), args.repeat)
        size_mb = out.stat().st_size / 1e6
        from pyulog import ULog

        u = ULog(str(out))
        n_records = sum(len(d.data["timestamp"]) for d in u.data_list)
        topics = len(u.data_list)

        # baseline: same content, shorter flight, ours vs pyulog's per-record writer in this process
        short = synthetic_flight(args.baseline_duration)
        short_path, ref_path = Path(tmp) / "short.ulg", Path(tmp) / "short_pyulog.ulg"
        ours = statistics.median(timed(lambda: write_px4_ulog(short_path, short, params), 3))
        us = ULog(str(short_path))
        theirs = statistics.median(timed(lambda: us.write_ulog(str(ref_path)), 1))
        back = ULog(str(ref_path))
        assert sum(len(d.data["timestamp"]) for d in back.data_list) == sum(len(d.data["timestamp"]) for d in us.data_list)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    med = statistics.median(times)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"flight: {args.duration:.0f} s, {topics} topics, {n_records} records ({n_samples} canonical samples), "
          f"{size_mb:.1f} MB")
    print(f"write_px4_ulog: median {med:.3f} s over {args.repeat} runs (min {min(times):.3f}, max {max(times):.3f}); "
          f"{n_records / med / 1e6:.2f} M records/s, {size_mb / med:.0f} MB/s")
    print(f"baseline ({args.baseline_duration:.0f} s flight): px4mix {ours:.3f} s, pyulog ULog.write_ulog "
          f"{theirs:.3f} s -> {theirs / ours:.0f}x faster")
    print(f"peak RSS: {peak_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
