"""ident's axes on several processes (px4mix/ident/parallel.py): the same result as the serial run."""
import json
import multiprocessing

import numpy as np
import pytest

from px4mix.errors import InsufficientDataError
from px4mix.ident.parallel import worker_count
from px4mix.ident.run import IdentConfig, identify


def _without_seconds(x):
    if isinstance(x, dict):
        return {k: _without_seconds(v) for k, v in x.items() if k != "seconds"}
    if isinstance(x, list):
        return [_without_seconds(v) for v in x]
    return x


@pytest.fixture(scope="module")
def chirp_log(tmp_path_factory):
    from conftest import simulate_rate_chirps

    from px4mix.logs import read_log

    path = tmp_path_factory.mktemp("par") / "flight.ulg"
    simulate_rate_chirps(path, "motor_lag:tau_s=0.03")
    return read_log(path)


def test_worker_count():
    assert worker_count(1, 6) == 1 and worker_count(4, 1) == 1  # serial asked for, or nothing to share
    assert worker_count(4, 6) == 4 and worker_count(8, 6) == 6  # at most one process per task
    assert worker_count(0, 6) == min(6, multiprocessing.cpu_count())


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs fork")
def test_parallel_run_equals_the_serial_one_key_for_key(chirp_log):
    cfg = IdentConfig(models=("arx", "narx_net"), block_s=6.0)
    keep1, keep2 = {}, {}
    serial = identify([chirp_log], cfg, keep=keep1)
    par = identify([chirp_log], IdentConfig(models=("arx", "narx_net"), block_s=6.0, workers=2), keep=keep2)
    # same numbers, same keys in the same order (json.dumps keeps dict order), physical part included
    assert json.dumps(_without_seconds(par)) == json.dumps(_without_seconds(serial))
    for ax in ("roll", "pitch", "yaw"):
        assert "K" in par["axes"][ax]["physical"] and list(par["axes"][ax])[-2:] == ["physical", "seconds"]
        assert par["axes"][ax]["seconds"] > 0
    # the report's intermediates come back from the workers too
    assert set(keep2) == set(keep1) == {"roll", "pitch", "yaw"}
    for ax in keep1:
        assert set(keep2[ax]["models"]) == set(keep1[ax]["models"])
        b1, b2 = keep1[ax]["data"].role("test"), keep2[ax]["data"].role("test")
        assert len(b1) == len(b2) and all(np.array_equal(x.y, y.y) for x, y in zip(b1, b2))


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs fork")
@pytest.mark.parametrize("workers", [1, 2])
def test_an_axis_without_data_is_reported_and_the_others_identified(chirp_log, monkeypatch, workers):
    import px4mix.ident.run as run

    real = run.prepare_axis

    def no_yaw(logs, axis, *a, **kw):
        if axis == "yaw":
            raise InsufficientDataError("yaw: no rate data in this test")
        return real(logs, axis, *a, **kw)

    monkeypatch.setattr(run, "prepare_axis", no_yaw)  # before the fork: the workers see it too
    res = identify([chirp_log], IdentConfig(models=("arx",), intervals=False, block_s=6.0, workers=workers))
    assert list(res["axes"]) == ["roll", "pitch", "yaw"]
    assert res["axes"]["yaw"] == {"error": "yaw: no rate data in this test"}
    assert res["axes"]["roll"]["models"]["arx"]["fit_percent"]["heldout_one_step"] > 80
    assert "K" in res["axes"]["pitch"]["physical"]


def test_cli_refuses_a_negative_worker_count_in_one_line(chirp_log, capsys):
    from px4mix.cli import main
    from px4mix.errors import ConfigError

    assert main(["ident", str(chirp_log.meta.path), "--workers", "-1"]) == ConfigError.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--workers -1" in err[0]


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs fork")
def test_logs_read_in_the_child_equal_the_direct_read_and_errors_come_back(chirp_log, tmp_path):
    from px4mix.errors import InputFileError
    from px4mix.ident.parallel import read_beside_imports
    from px4mix.logs import read_log

    path = chirp_log.meta.path
    (back,) = read_beside_imports(lambda: [read_log(path)], 2, 6)
    assert back is not chirp_log and back.meta.path == path
    assert list(back.signals) == list(chirp_log.signals) and len(back.signals) > 5
    for name, sig in chirp_log.signals.items():
        assert np.array_equal(back.signals[name].t_s, sig.t_s)
        assert np.array_equal(back.signals[name].values, sig.values, equal_nan=True)
    assert back.segments == chirp_log.segments
    with pytest.raises(InputFileError, match="missing.ulg"):
        read_beside_imports(lambda: [read_log(tmp_path / "missing.ulg")], 2, 6)
