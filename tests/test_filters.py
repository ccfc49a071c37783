"""px4mix.filters against scipy.signal, whose results gap's numbers were pinned with."""
import numpy as np
import pytest
from scipy.signal import butter, filtfilt as scipy_filtfilt, lfilter

from px4mix.filters import BLOCK, butter2_lowpass, filtfilt, first_order_lag


@pytest.mark.parametrize("wn", [0.001, 0.02, 0.3, 0.9])
def test_butterworth_coefficients_equal_scipy(wn):
    b, a = butter(2, wn)
    b2, a2 = butter2_lowpass(wn)
    np.testing.assert_allclose(b2, b, rtol=1e-12, atol=0)
    np.testing.assert_allclose(a2, a, rtol=1e-12, atol=1e-15)


# lengths around the block size catch an off-by-one in the block recursion; 1-D input keeps its shape
@pytest.mark.parametrize("n", [16, BLOCK - 1, BLOCK, BLOCK + 1, 3 * BLOCK + 7, 20_000])
@pytest.mark.parametrize("wn", [0.004, 0.05, 0.4])
def test_filtfilt_equals_scipy(n, wn):
    rng = np.random.default_rng(n)
    x = 50.0 + np.cumsum(rng.standard_normal((n, 3)), axis=0)
    b, a = butter(2, wn)
    padlen = min(6, n - 1)
    expected = scipy_filtfilt(b, a, x, axis=0, padlen=padlen)
    np.testing.assert_allclose(filtfilt(b, a, x, padlen=padlen), expected, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(filtfilt(b, a, x[:, 0], padlen=padlen), expected[:, 0], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(filtfilt(b, a, x, padlen=0), scipy_filtfilt(b, a, x, axis=0, padlen=0),
                               rtol=1e-10, atol=1e-10)


def test_filtfilt_refuses_a_pad_longer_than_the_signal():
    b, a = butter2_lowpass(0.1)
    with pytest.raises(ValueError, match="padlen 10"):
        filtfilt(b, a, np.zeros(10), padlen=10)


@pytest.mark.parametrize("n", [1, 2, BLOCK, 5 * BLOCK + 3])
def test_first_order_lag_equals_lfilter_from_steady_state(n):
    x = np.random.default_rng(1).standard_normal((n, 4)) + 3.0
    dt, tau = 0.004, 0.034
    alpha = 1.0 - np.exp(-dt / tau)
    expected, _ = lfilter([alpha], [1.0, -(1.0 - alpha)], x, axis=0, zi=(1.0 - alpha) * x[:1])
    np.testing.assert_allclose(first_order_lag(x, dt, tau), expected, rtol=1e-12, atol=1e-12)
    # a step settles to 1 - exp(-t/tau) exactly
    step = np.r_[0.0, np.ones(n)]
    np.testing.assert_allclose(first_order_lag(step, dt, tau)[1:], 1.0 - np.exp(-dt * np.arange(1, n + 1) / tau),
                               rtol=1e-12, atol=1e-12)
    assert np.array_equal(first_order_lag(x, dt, 0.0), x)
