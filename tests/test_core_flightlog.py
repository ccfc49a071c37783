import os

import numpy as np
import pytest

from px4mix.errors import ConfigError, InsufficientDataError, LogFormatError
from px4mix.flightlog import FlightLog, LogMetadata, Signal, SignalName
from px4mix.io import atomic_output_dir, atomic_write_text


def _log():
    t = np.array([0.0, 0.1, 0.2, 0.3, 1.3, 1.4])  # 1 s gap between 0.3 and 1.3
    pos = np.column_stack([t * 10, np.zeros(6), -t])
    armed = np.array([0, 1, 1, 1, 1, 0])
    q = np.array([[1, 0, 0, 0], [0.0, 0, 0, 1]] + [[1, 0, 0, 0]] * 4, dtype=float)
    sigs = [
        Signal.make(SignalName.POSITION_NED, t, pos, "vehicle_local_position[0]"),
        Signal.make(SignalName.ARMED, t, armed, "vehicle_status[0]"),
        Signal.make(SignalName.ATTITUDE_Q, t, q, "vehicle_attitude[0]"),
    ]
    return FlightLog({s.name: s for s in sigs}, LogMetadata(path="mem", source_format="csv"))


def test_resample_rules_interpolate_hold_and_refuse_gaps():
    log = _log()
    r = log.resample([SignalName.POSITION_NED, SignalName.ARMED], t_s=np.array([0.05, 0.25, 0.8, 1.35, 2.0]))
    pos = r.data[SignalName.POSITION_NED]
    assert pos[0, 0] == pytest.approx(0.5) and pos[1, 0] == pytest.approx(2.5)
    assert np.isnan(pos[2]).all()  # inside the 1 s gap
    assert pos[3, 0] == pytest.approx(13.5)
    assert np.isnan(pos[4]).all()  # no extrapolation
    assert r.data[SignalName.ARMED][:, 0].tolist()[:2] == [0, 1]  # state: previous sample, never blended
    assert [(g.signal, g.t0_s, g.t1_s) for g in r.gaps if g.signal == "position_ned"] == [("position_ned", 0.3, 1.3)]
    frame = r.to_frame()
    assert list(frame.columns[:4]) == ["t_s", "position_ned.north", "position_ned.east", "position_ned.down"]


def test_quaternion_interpolation_stays_unit_and_grid_resample():
    log = _log()
    r = log.resample([SignalName.ATTITUDE_Q], rate_hz=100.0, max_gap_s=2.0)
    q = r.data[SignalName.ATTITUDE_Q]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert r.t_s[0] == 0.0 and r.t_s[-1] == pytest.approx(1.4) and len(r.t_s) == 141


def test_signal_validation_and_errors():
    with pytest.raises(LogFormatError, match="3 times but 2 samples"):
        Signal.make("position_ned", [0, 1, 2], np.zeros((2, 3)), "x")
    s = Signal.make("battery_voltage", [2.0, 1.0, np.nan], [12.0, 11.0, 10.0], "battery_status[0]")
    assert s.t_s.tolist() == [1.0, 2.0] and s.values[:, 0].tolist() == [11.0, 12.0]
    assert s.rate_hz == pytest.approx(1.0)
    log = _log()
    with pytest.raises(InsufficientDataError, match="signal 'motor_output' not in log"):
        log["motor_output"]
    with pytest.raises(ConfigError, match="resample method"):
        log.resample(method="cubic", rate_hz=10)
    with pytest.raises(ConfigError, match="rate_hz > 0"):
        log.resample(rate_hz=-1)


def test_atomic_writes_leave_nothing_on_failure(tmp_path):
    atomic_write_text(tmp_path / "a.txt", "hello")
    assert (tmp_path / "a.txt").read_text() == "hello"
    with pytest.raises(RuntimeError):
        with atomic_output_dir(tmp_path / "out") as d:
            (d / "half.txt").write_text("x")
            raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_outputs_get_ordinary_permissions(tmp_path):
    """Temporary files are private while written; the finished output has the umask's usual mode."""
    import stat

    from px4mix.io import DIR_MODE, FILE_MODE, atomic_output_file

    atomic_write_text(tmp_path / "a.txt", "x")
    with atomic_output_file(tmp_path / "b.bin") as (f, _):
        f.write(b"y")
    with atomic_output_dir(tmp_path / "d") as d:
        (d / "c.txt").write_text("z")
    (tmp_path / "plain.txt").write_text("reference")  # what open() gives under this process's umask
    (tmp_path / "plain_dir").mkdir()
    plain = stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode)
    assert plain == FILE_MODE and stat.S_IMODE((tmp_path / "plain_dir").stat().st_mode) == DIR_MODE
    for name in ("a.txt", "b.bin"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == plain
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == DIR_MODE


def test_atomic_writes_to_a_pipe_or_device_write_in_place(tmp_path):
    """`--json /dev/null` or a FIFO: written through, never replaced by a renamed regular file (replacing /dev/null
    with a file breaks every program on the machine). A FIFO stands in for the device here."""
    import stat
    import threading

    from px4mix.io import atomic_output_file

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    for write in (lambda: atomic_write_text(fifo, "hello"),
                  lambda: _write_through_atomic_output_file(atomic_output_file, fifo, b"bytes")):
        reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
        reader.start()
        write()
        reader.join(timeout=10)
        assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert got == [b"hello", b"bytes"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]  # no temporary files left beside it


def _write_through_atomic_output_file(atomic_output_file, path, data):
    with atomic_output_file(path) as (f, written):
        assert written == path
        f.write(data)
