"""Fitting on the real logs in ../shared/logs: the tool says what the data supports (read in place, never copied)."""

from __future__ import annotations

import pytest

from px4mix.errors import InsufficientDataError
from px4mix.models.pipeline import FitConfig, fit_logs

FAST = dict(epochs=3, ensemble=2, progress=False)


def test_px4_sitl_hover_at_10hz_cannot_support_a_fit(shared_logs, tmp_path):
    """sample_px4_events.ulg: 11 s in air at 10 Hz actuator outputs, a near-constant hover."""
    s = fit_logs([shared_logs / "px4" / "sample_px4_events.ulg"], FitConfig(**FAST), out_dir=tmp_path)
    assert s["n_samples"]["total"] < 150
    assert s["recommended"] is None
    assert any("cannot support a mixer fit" in n for n in s["notes"])
    assert s["px4_params"]["THR_MDL_FAC"] is None and not s["px4_params"]["fit"]["identified"]
    assert not (tmp_path / "px4_params.params").exists()  # no parameter snippet from unidentified data
    assert s["px4_params"]["logged"]["THR_MDL_FAC"] == 0.0


def test_short_hops_are_refused_with_the_reason(shared_logs):
    with pytest.raises(InsufficientDataError, match=r"no motor_output sample in air with kinematics logged \(2.7 s in air"):
        fit_logs([shared_logs / "px4" / "robologs_short_hops.ulg"], FitConfig(**FAST))


def test_real_pixhawk_flight_esc_commands_at_9hz(shared_logs):
    """esc_status_log.ulg: real quad, UAVCAN ESC commands at ~9.6 Hz, 1 flight -> segment-blocked split."""
    s = fit_logs([shared_logs / "px4" / "esc_status_log.ulg"], FitConfig(models=("baseline", "nn"), **FAST))
    assert s["split_info"]["unit"] == "segment"
    assert 200 < s["n_samples"]["total"] < 400
    assert not s["px4_params"]["fit"]["identified"]
    assert s["recommended"] in (None, "baseline")
