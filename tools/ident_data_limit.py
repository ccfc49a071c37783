#!/usr/bin/env python3
"""Is ident's low free-run fit on real 50 Hz rate loops the data or the method? A logging/disturbance ladder.

For each log and axis (rate loop: torque setpoint -> body rate, ident's own data preparation at --rate Hz, in-air,
unsaturated, every block) it prints ident's held-out one-step and free-run fit per black-box model (ARX, polynomial
NARX, the NARX net) and data-only numbers: the magnitude-squared coherence between setpoint and rate at 1 Hz and
5 Hz and its median below a quarter of the rate (Welch, --nperseg samples, linear detrend, every block), and the
coherence-weighted R^2 of the detrended content, sum gamma^2 S_yy / sum S_yy. That R^2 is NOT a bound on the
free-run fit: the Welch segments (2.6 s) drop the integrator's slowest content, which a model does predict
(RotorPy: R^2 0.84, "fit" 59 %, ARX 98 %). Low coherence at 1 Hz with a high one-step fit says the slow part of
the rate is moved by something the logged setpoint does not carry.

``--rotorpy-ladder DIR`` first flies one RotorPy flight (tools/rotorpy_gen, nominal vehicle, no effects) twice,
logged at the high profile (250 Hz) and at PX4's default logger profile (50 Hz rates and setpoints, 10 Hz motor
outputs), so the same physics is seen at both logging rates, and a third time at the default profile with gusty
wind (4 m/s, gust sigma 2 m/s) acting through blade flapping and rotor drag: torque disturbances the controller
rejects, which no logged setpoint carries; add those logs to the table.

  python tools/ident_data_limit.py [LOG...] [--rotorpy-ladder DIR] [--rate 50] [--models arx] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def coherence(blocks, rate_hz: float, nperseg: int) -> dict:
    """Welch coherence ceiling over blocks (each block's spectra averaged, weighted by its segment count)."""
    from scipy.signal import csd, welch

    suu = syy = None
    suy = None
    n_used = 0
    for b in blocks:
        if b.u.size < nperseg:
            continue
        f, pu = welch(b.u, fs=rate_hz, nperseg=nperseg, detrend="linear")
        _, py = welch(b.y, fs=rate_hz, nperseg=nperseg, detrend="linear")
        _, puy = csd(b.u, b.y, fs=rate_hz, nperseg=nperseg, detrend="linear")
        w = b.u.size // nperseg
        suu = pu * w if suu is None else suu + pu * w
        syy = py * w if syy is None else syy + py * w
        suy = puy * w if suy is None else suy + puy * w
        n_used += w
    if suu is None:
        return {"coherence_weighted_r2_detrended": None, "segments": 0}
    g2 = np.abs(suy) ** 2 / np.maximum(suu * syy, 1e-300)
    r2 = float(np.sum(g2 * syy) / np.sum(syy))
    band = f <= rate_hz / 4
    return {"coherence_weighted_r2_detrended": round(r2, 3), "segments": int(n_used),
            "median_coherence_below_quarter_rate": round(float(np.median(g2[band])), 3),
            "coherence_at_1hz": round(float(np.interp(1.0, f, g2)), 3),
            "coherence_at_5hz": round(float(np.interp(5.0, f, g2)), 3)}


def _r(v):
    return None if v is None else round(float(v), 1)


def rotorpy_ladder(out_dir: str) -> list[str]:
    from tools.rotorpy_gen import FlightConfig
    from tools.rotorpy_gen.suites import generate_flight

    paths = []
    gusty = ({"name": "wind", "params": {"speed": 4.0, "heading_deg": 0.0, "down": 0.0, "gust_sigma": 2.0,
                                         "gust_altitude_m": 2.0}},
             {"name": "blade_flapping", "params": {"k_flap": 4e-6}},
             {"name": "rotor_drag", "params": {"c": 1.0e-4, "c_z": 0.0}})
    for rates, effects, tag in (("high", (), "nominal_high"), ("default", (), "nominal_default"),
                                ("default", gusty, "gusty_default")):
        cfg = FlightConfig(f"ladder_{tag}" if tag != "nominal_high" and tag != "nominal_default" else
                           f"ladder_{rates}", seed=5, duration_s=90.0, rates=rates, effects=effects)
        p = os.path.join(out_dir, f"rotorpy_{tag}.ulg")
        generate_flight(cfg, p)
        paths.append(p)
    return paths


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*")
    ap.add_argument("--rotorpy-ladder", metavar="DIR")
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--nperseg", type=int, default=128)
    ap.add_argument("--models", default="arx")
    ap.add_argument("--mapping")
    ap.add_argument("--out")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from px4mix.errors import Px4mixError
    from px4mix.ident.data import Loop, PrepConfig, prepare_axis
    from px4mix.ident.run import IdentConfig, identify
    from px4mix.logs import read_log

    logs = list(args.logs)
    if args.rotorpy_ladder:
        os.makedirs(args.rotorpy_ladder, exist_ok=True)
        logs = rotorpy_ladder(args.rotorpy_ladder) + logs
    rows = []
    for path in logs:
        flog = read_log(path, mapping=args.mapping) if args.mapping and not path.endswith((".ulg", ".bin")) \
            else read_log(path)
        t0 = time.process_time()
        try:
            res = identify([flog], IdentConfig(loop=Loop.RATE, rate_hz=args.rate, models=tuple(args.models.split(",")),
                                               physical=False, intervals=False))
        except Px4mixError as e:
            rows.append({"log": os.path.basename(path), "error": str(e)})
            print(json.dumps(rows[-1]), flush=True)
            continue
        for ax, a in res["axes"].items():
            if "error" in a:
                continue
            data = prepare_axis([flog], ax, Loop.RATE, PrepConfig(rate_hz=args.rate))
            row = {"log": os.path.basename(path), "axis": ax, "rate_hz": data.rate_hz,
                   "source_rate_hz": round(data.source_rate_hz, 1), "seconds": round(sum(b.u.size for b in data.blocks)
                                                                                    / data.rate_hz, 1),
                   **coherence(data.blocks, data.rate_hz, args.nperseg),
                   "heldout_free_run": {m: _r(v["fit_percent"]["heldout_free_run"]) for m, v in a["models"].items()},
                   "heldout_one_step": {m: _r(v["fit_percent"]["heldout_one_step"]) for m, v in a["models"].items()},
                   "cpu_s": round(time.process_time() - t0, 1)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    doc = {"rows": rows, "args": vars(args), "loadavg": round(os.getloadavg()[0], 1),
           "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    if args.out:
        with open(args.out, "w") as f:
            json.dump(doc, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
