#!/usr/bin/env python3
"""Held-out fit of ident's black-box models (ARX, polynomial NARX, the study's NARX net) per log, loop and axis.

For each LOG and each loop (rate: torque setpoint -> body rate; attitude: attitude setpoint -> attitude, ULog
only) runs `identify` with the black-box models only (no physical fit, no intervals) and prints one JSON row per
(log, loop, axis): held-out one-step and free-run fit % per model, the net's chosen training checkpoint and the
process CPU seconds. Fit % on held-out test blocks (segment split), never on training data.

  python tools/ident_fit_table.py LOG... [--loops rate,attitude] [--models arx,narx_poly,narx_net] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--loops", default="rate,attitude")
    ap.add_argument("--models", default="arx,narx_poly,narx_net")
    ap.add_argument("--out")
    ap.add_argument("--mapping", help="CSV column mapping (e.g. acsl) for text logs")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    from px4mix.errors import Px4mixError
    from px4mix.ident.data import Loop
    from px4mix.ident.run import IdentConfig, identify
    from px4mix.logs import read_log

    rows = []
    for path in args.logs:
        flog = read_log(path, mapping=args.mapping) if args.mapping and not path.endswith((".ulg", ".bin"))\
            else read_log(path)
        for loop in args.loops.split(","):
            cfg = IdentConfig(models=tuple(args.models.split(",")), loop=Loop(loop), physical=False,
                              intervals=False)
            t = time.process_time()
            try:
                res = identify([flog], cfg)
            except Px4mixError as e:
                rows.append({"log": os.path.basename(path), "loop": loop, "error": str(e)})
                print(json.dumps(rows[-1]), flush=True)
                continue
            cpu = time.process_time() - t
            for ax, a in res["axes"].items():
                if "error" in a:
                    row = {"log": os.path.basename(path), "loop": loop, "axis": ax, "error": a["error"]}
                else:
                    row = {"log": os.path.basename(path), "loop": loop, "axis": ax, "rate_hz": a["rate_hz"],
                           "source_rate_hz": round(a["source_rate_hz"], 1), "best": a["best"],
                           "heldout": {m: [_r(v["fit_percent"]["heldout_one_step"]),
                                           _r(v["fit_percent"]["heldout_free_run"])]
                                       for m, v in a["models"].items()}}
                    net = a["models"].get("narx_net")
                    if net:
                        row["net_checkpoint"] = net["training"]["chosen"]
                        row["net_nk"] = net["orders"]["nk"]
                    row["cpu_s_all_axes"] = round(cpu, 2)
                rows.append(row)
                print(json.dumps(rows[-1]), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"rows": rows, "loadavg": os.getloadavg()[0]}, f, indent=1)
    return 0


def _r(v):
    return None if v is None else round(v, 1)


if __name__ == "__main__":
    raise SystemExit(main())
