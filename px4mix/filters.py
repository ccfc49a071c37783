"""Low-order linear filters in numpy, equal to scipy.signal's to rounding.

`px4mix inspect` and `gap` filter every log, and importing scipy.signal costs 0.8-1.5 s on the reference 2-core
machine, more than inspect's whole budget (issue 10). A Python loop over samples is too slow at 250 Hz, so each
filter runs as a state-space recursion over blocks of L samples: inside a block the zero-state response is one
lower-triangular Toeplitz matrix product (batched over blocks), and only the n-dimensional state is carried from
block to block in Python.
"""
from __future__ import annotations

import functools

import numpy as np

BLOCK = 64


@functools.lru_cache(maxsize=64)
def _block_matrices(A: tuple, B: tuple, C: tuple, D: float, L: int):
    """The matrices of one block of L samples for the system (A, B, C, D): y = T u + O s, s' = A^L s + R u."""
    A_, B_, C_ = np.array(A), np.array(B), np.array(C)
    n = A_.shape[0]
    powers = [np.eye(n)]
    for _ in range(L):
        powers.append(A_ @ powers[-1])
    obs = np.stack([C_ @ powers[j] for j in range(L)])  # (L, n): C A^j
    impulse = np.array([D] + [C_ @ powers[j] @ B_ for j in range(L - 1)])  # h[0..L-1]
    j = np.arange(L)
    lag = j[:, None] - j[None, :]
    toeplitz = np.where(lag >= 0, impulse[np.clip(lag, 0, L - 1)], 0.0)  # (L, L), lower triangular
    reach = np.stack([powers[L - 1 - i] @ B_ for i in range(L)], axis=1)  # (n, L): A^(L-1-i) B
    return toeplitz, obs, reach, powers[L]


def state_space_filter(x: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: float,
                       s0: np.ndarray) -> np.ndarray:
    """y[k] = C s[k] + D x[k], s[k+1] = A s[k] + B x[k] along axis 0 of x (N, m), from the state s0 (n, m)."""
    N, m = x.shape
    n = A.shape[0]
    L = min(BLOCK, max(N, 1))
    nb = -(-N // L)
    toeplitz, obs, reach, a_block = _block_matrices(tuple(map(tuple, A)), tuple(B), tuple(C), float(D), L)
    xb = np.zeros((nb * L, m))
    xb[:N] = x
    xb = xb.reshape(nb, L, m)
    # per-block products, batched: each is small enough for single-threaded BLAS, whose threads cost more than
    # these products on a busy 2-core machine
    y = np.matmul(toeplitz, xb)  # (nb, L, m): zero-state response of every block
    drive = np.matmul(reach, xb)  # (nb, n, m): each block's input carried to the block's end
    # state at each block's start: z[0] = s0, z[b+1] = a_block z[b] + drive[b], as a Hillis-Steele scan
    z = np.concatenate([np.array(s0, dtype=float).reshape(1, n, m), drive[:-1]])
    power, step = a_block, 1
    while step < nb:
        z[step:] = z[step:] + np.matmul(power, z[:-step])
        power, step = power @ power, 2 * step
    y += np.matmul(obs, z)
    return y.reshape(nb * L, m)[:N]  # zero padding after N cannot reach earlier samples


def first_order_lag(x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """Exact zero-order-hold discretisation of y' = (x - y) / tau along axis 0, starting in steady state (y = x[0]):
    y[k] = c y[k-1] + (1 - c) x[k] with c = exp(-dt / tau)."""
    x = np.asarray(x, dtype=float)
    if tau_s <= 0 or x.shape[0] == 0:
        return x.copy()
    c = float(np.exp(-dt_s / tau_s))
    x2 = x.reshape(x.shape[0], -1)
    # state s[k] = y[k-1]: y = c s + (1 - c) x, s' = y
    y = state_space_filter(x2, np.array([[c]]), np.array([1.0 - c]), np.array([c]), 1.0 - c, x2[:1])
    return y.reshape(x.shape)


def butter2_lowpass(wn: float) -> tuple[np.ndarray, np.ndarray]:
    """2nd-order digital Butterworth low-pass, cut-off wn as a fraction of Nyquist (scipy's butter(2, wn)):
    the bilinear transform of the analog prototype with the cut-off pre-warped."""
    k = np.tan(np.pi * wn / 2.0)
    norm = 1.0 / (1.0 + np.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return (np.array([b0, 2.0 * b0, b0]),
            np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - np.sqrt(2.0) * k + k * k) * norm]))


def _biquad(x: np.ndarray, b: np.ndarray, a: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """scipy's lfilter (transposed direct form II) of one biquad, a[0] = 1, initial state zi (2, m)."""
    A = np.array([[-a[1], 1.0], [-a[2], 0.0]])
    B = np.array([b[1] - a[1] * b[0], b[2] - a[2] * b[0]])
    return state_space_filter(x, A, B, np.array([1.0, 0.0]), b[0], zi)


def filtfilt(b: np.ndarray, a: np.ndarray, x: np.ndarray, padlen: int) -> np.ndarray:
    """Zero-phase forward-backward biquad along axis 0 as scipy.signal.filtfilt(b, a, x, axis=0, padlen=padlen):
    odd extension by padlen samples at each end, each pass started in the steady state of its first sample."""
    x = np.asarray(x, dtype=float)
    x2 = x.reshape(x.shape[0], -1)
    n = x2.shape[0]
    if not 0 <= padlen < n:
        raise ValueError(f"padlen {padlen} must be in [0, {n - 1}] for {n} samples")
    if padlen:
        ext = np.concatenate([2.0 * x2[:1] - x2[padlen:0:-1], x2, 2.0 * x2[-1:] - x2[-2:-padlen - 2:-1]])
    else:
        ext = x2
    # lfilter_zi: the state that a constant unit input holds still
    zi = np.linalg.solve(np.array([[1.0 + a[1], -1.0], [a[2], 1.0]]), b[1:] - a[1:] * b[0])
    y = _biquad(ext, b, a, zi[:, None] * ext[:1])
    y = _biquad(y[::-1], b, a, zi[:, None] * y[-1:])[::-1]
    if padlen:
        y = y[padlen:-padlen]
    return np.ascontiguousarray(y).reshape(x.shape)
