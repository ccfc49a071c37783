"""CMixer: the exported C kernel as a ``px4mix.mixing.Mixer``, called through ctypes (simulator / MAVLink slot).

The host build is made once per source hash (cached in a temporary directory; the export directory is never
written). Inputs are quantised exactly as export.json says (``px4mix.export.intref.quantize_inputs``), the C
kernel runs, and its output codes are dequantised to commands.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError
from px4mix.export.build import KernelLib, shared_library
from px4mix.export.exporter import load_export
from px4mix.export.intref import dequantize_outputs, quantize_inputs
from px4mix.features import compute_features
from px4mix.mixing import MixerState


class CMixer:
    def __init__(self, export_dir: str | Path, *, cache_dir: str | Path | None = None, emulate_dsp: bool = False):
        self.export = load_export(export_dir)
        self.plan = self.export.plan
        self.features: list[str] = list(self.export.meta.get("features", []))
        lib_path = shared_library(self.export, emulate_dsp=emulate_dsp,
                                  cache_dir=Path(cache_dir) if cache_dir else None)
        self._lib = KernelLib(lib_path, self.export)
        self.n_motors = self.plan.n_motors
        self.name = f"c:{self.export.prefix}"
        # per-call fast path: quantiser constants as arrays, preallocated code buffers (same arithmetic as
        # px4mix.export.quantize.quantize_input_values)
        specs = self.plan.inputs_u + self.plan.inputs_x
        self._off = np.array([s.offset for s in specs])
        self._scale = np.array([2.0**s.frac for s in specs])
        self._lo = np.array([s.q_lo for s in specs], dtype=np.float64)
        self._hi = np.array([s.q_hi for s in specs], dtype=np.float64)
        self._codes = np.zeros(len(specs), dtype=np.int16)
        self._out = np.zeros((1, self.n_motors), dtype=np.int16)
        self._out_lsb = 2.0 ** -self.plan.out_frac
        # the calibrated input box in physical units: the kernel saturates every input to it
        self.input_lo = self._lo / self._scale + self._off
        self.input_hi = self._hi / self._scale + self._off
        self.last_saturated = False

    def reset(self) -> None:
        """The kernel is stateless."""

    def mix_batch(self, wrench_sp: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
        """Commands (N, n_motors) for wrenches (N, 4) and physical features (N, n_x)."""
        u = np.atleast_2d(np.asarray(wrench_sp, dtype=np.float64))
        if u.shape[1] != 4:
            raise ConfigError(f"wrench_sp must have 4 columns [F_z, M_x, M_y, M_z], got shape {u.shape}")
        u_q, x_q = quantize_inputs(self.plan, u, x)
        return dequantize_outputs(self.plan, self._lib.mix(u_q, x_q))

    def inputs(self, wrench_sp: np.ndarray, state: MixerState) -> np.ndarray:
        """The physical input vector [F_z, M_x, M_y, M_z, features...] the kernel quantises."""
        v = np.asarray(wrench_sp, dtype=np.float64).reshape(4)
        if self.features:
            v = np.concatenate([v, compute_features(self.features, state.as_arrays())[0]])
        return v

    def mix(self, wrench_sp: np.ndarray, state: MixerState) -> np.ndarray:
        v = self.inputs(wrench_sp, state)
        q = np.floor((v - self._off) * self._scale + 0.5)
        self.last_saturated = bool(np.any(q < self._lo) or np.any(q > self._hi))
        np.clip(np.where(np.isnan(q), 0.0, q), self._lo, self._hi, out=q)
        self._codes[:] = q
        self._lib.mix_into(self._codes[:4], self._codes[4:], self._out)
        return self._out[0] * self._out_lsb
