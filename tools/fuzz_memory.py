"""Peak memory of each log reader against the input's size: what is fixed and what grows (issue 15's 10x target).

  nice -n 10 python tools/fuzz_memory.py [--repeats 3] [--json OUT.json]

Undamaged windows of growing size of the campaign's seeds (canonical CSV from logs/sim_hover.ulg, the ACSL log
through its mapping, ULog / DataFlash prefixes of the real logs sample.ulg and log171.bin, prefixes of px4mix's sim_hover.tlog) are read in this one process, the way
a campaign worker measures (tools/fuzz/worker.py: malloc_trim, reset the peak-RSS mark, VmHWM above the RSS
before). Each size is read once to warm imports and caches, then ``--repeats`` times; the minimum peak is kept.
A least-squares line peak = fixed + slope * size per reader separates the fixed allocations (parser buffers,
pandas' per-call set-up) from what grows with the input: a ratio peak/size above 10 on a small input with a
slope well under 10 is the fixed part, not the reader scaling with its input.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tools.fuzz import mutate as M  # noqa: E402
from tools.fuzz.worker import peak_rss, reset_peak  # noqa: E402

SHARED = ROOT.parent / "shared" / "logs"


def _lines(data: bytes, n: int) -> bytes:
    return b"\n".join(data.split(b"\n")[:n]) + b"\n"


def _ulog_prefix(data: bytes, n: int) -> bytes:
    ends = [o for o, _, _ in M.ulog_messages(data) if o >= n]
    return data[: ends[0]] if ends else data


def inputs(work: Path) -> dict[str, tuple[dict, list[bytes]]]:
    """reader -> (read_log keyword arguments, inputs of growing size)."""
    from px4mix.logs import read_log
    from px4mix.logs.convert import convert_log

    csv = work / "sim_hover.csv"
    convert_log(read_log(ROOT / "logs" / "sim_hover.ulg"), csv, to="csv", rate_hz=50.0)
    canonical = csv.read_bytes()
    acsl = (SHARED / "acsl" / "log_20240613_115633.log").read_bytes()
    ulog = (SHARED / "px4" / "sample.ulg").read_bytes()
    tlog = (ROOT / "logs" / "sim_hover.tlog").read_bytes()  # px4mix-made: the real capture is 70 bytes
    df = (SHARED / "ardupilot" / "log171.bin").read_bytes()
    kb = 1024
    return {
        "csv": ({}, [_lines(canonical, n) for n in (20, 100, 200, 400, 800, 1600)]),
        "csv_mapped": ({"mapping": "acsl"}, [_lines(acsl, n) for n in (30, 100, 200, 500, 1000, 2000, 3261)]),
        "ulog": ({}, [_ulog_prefix(ulog, n * kb) for n in (64, 256, 512, 1024, 2048)] + [ulog]),
        "tlog": ({}, [tlog[: n * kb] for n in (64, 256, 512, 1024)] + [tlog]),
        "dataflash": ({}, [df[: n * kb] for n in (64, 256, 512, 1024)] + [df]),
    }


def measure(work: Path, repeats: int) -> dict:
    from px4mix.logs import read_log

    out = {}
    for reader, (kw, datas) in inputs(work).items():
        rows = []
        for data in datas:
            p = work / f"in_{reader}"
            p.write_bytes(data)
            read_log(p, **kw)  # warm: first-time imports and caches are not the input's
            peaks = []
            for _ in range(repeats):
                r0 = reset_peak()
                read_log(p, **kw)
                peaks.append(max(0, peak_rss() - r0))
            rows.append({"bytes": len(data), "peak_bytes": min(peaks), "ratio": round(min(peaks) / len(data), 2)})
        n = len(rows)
        xs, ys = [r["bytes"] for r in rows], [r["peak_bytes"] for r in rows]
        mx, my = sum(xs) / n, sum(ys) / n
        slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
        out[reader] = {"rows": rows, "fixed_mb": round((my - slope * mx) / 2**20, 2), "slope": round(slope, 2)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    logging.disable(logging.CRITICAL)
    with tempfile.TemporaryDirectory(dir="/dev/shm" if Path("/dev/shm").is_dir() else None) as tmp:
        res = measure(Path(tmp), args.repeats)
    for reader, r in res.items():
        cells = "  ".join(f"{x['bytes'] / 1024:.0f} kB {x['ratio']}x" for x in r["rows"])
        print(f"{reader:<11} fixed {r['fixed_mb']:5.2f} MB + {r['slope']:5.2f} x size | {cells}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
