"""`px4mix demo`: the main job end to end on a bundled default.

Each step is the px4mix command a user would type, run in this process and printed before it runs:
simulate a rich flight with effects a static thrust curve cannot capture, inspect it, fit the four mixers,
export the neural mixer as fixed-point C and verify it, fly it over MAVLink against PX4's mixer and the float
model, then diagnose the sim-to-real gap of a second flight whose two effects are withheld from the diagnoser,
identify the first flight's attitude dynamics, and follow a small generated fleet (a healthy vehicle, one with a
wearing motor, one with an ageing battery) from its logs to the alerts.
"""

from __future__ import annotations

import html
import json
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from px4mix.io import atomic_write_text

SCENARIO = "fit_and_diagnose"
FIT_EFFECTS = "ground_effect,rotor_drag,battery_sag:capacity_mah=1500"
# two effects withheld from the diagnoser; Motor 3 is PX4's 1-based number (CA_ROTOR2), as gap prints it
WITHHELD_EFFECT = "motor_weak:motor=3:eta=0.85,wind:speed=4:heading_deg=60"
# the generator's vehicle 2 wears Motor 4 from flight 7 and vehicle 3's battery ages from flight 4 (seed 0)
FLEET_VEHICLES, FLEET_FLIGHTS = 3, 16


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the end-to-end demo on a bundled default")
    p.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    p.add_argument("--vectors", type=int, default=1_000_000, help="random vectors for the host bit-exact check")
    p.set_defaults(func=run)


@dataclass
class Step:
    title: str
    argv: list[str]
    status: int | None = None
    seconds: float = 0.0


def plan(out: Path, vectors: int) -> list[Step]:
    flight, withheld = out / "flight.ulg", out / "withheld.ulg"
    s = str
    return [
        Step("simulate a 3-minute flight with ground effect, rotor drag and battery sag",
             ["sim", SCENARIO, "--out", s(flight), "--tlog", s(out / "flight.tlog"), "--effects", FIT_EFFECTS,
              "--seed", "1"]),
        Step("inspect the simulated ULog", ["inspect", s(flight)]),
        Step("inspect the simulated tlog (same flight over MAVLink)", ["inspect", s(out / "flight.tlog")]),
        Step("fit the sqrt baseline, its feature variants and the neural mixer on what the vehicle did (kinematic "
             "wrench; flight-blocked split)",
             ["fit", s(flight), "--model", "all", "--split", "flight", "--wrench", "kinematic", "--out", s(out / "fit")]),
        Step("export the neural mixer as fixed-point C and ONNX",
             ["export", s(out / "fit" / "models" / "nn"), "--out", s(out / "export"), "--calibration", s(flight),
              "--vehicle", "sih_quadx"]),
        Step("verify the export: host bit-exactness, accuracy, Cortex-M4/M7 cost",
             ["verify", s(out / "export"), "--vectors", s(vectors)]),
        Step("fly PX4's mixer, the float model and the exported C over MAVLink",
             ["loopback-test", s(out / "export"), "--mission", "short", "--out", s(out / "loopback")]),
        Step(f"simulate a second flight with two effects withheld from the diagnoser ({WITHHELD_EFFECT})",
             ["sim", SCENARIO, "--out", s(withheld), "--effects", WITHHELD_EFFECT, "--seed", "2"]),
        Step("diagnose the sim-to-real gap of that flight: a primary effect plus secondaries, PX4 motor numbers",
             ["gap", s(withheld), "--json", s(out / "gap.json"), "--report", s(out / "gap")]),
        Step("identify the first flight's attitude dynamics (rate loop: ARX, ARMAX, NARX, physical plant)",
             ["ident", s(flight), "--out", s(out / "ident")]),
        Step(f"generate a small fleet: {FLEET_VEHICLES} vehicles x {FLEET_FLIGHTS} flights, one motor wearing, one "
             "battery ageing", ["fleet", "generate", "--out", s(out / "fleet_logs"), "--vehicles", s(FLEET_VEHICLES),
                                "--flights", s(FLEET_FLIGHTS)]),
        Step("scan the fleet's logs into a columnar store (one row per log, per-flight health with intervals)",
             ["fleet", "scan", s(out / "fleet_logs"), "--db", s(out / "fleet")]),
        Step("trends per vehicle and the alerts: which vehicle, motor and onset flight need attention",
             ["fleet", "report", "--db", s(out / "fleet")]),
    ]


def run(args) -> int:
    from px4mix.cli import main as px4mix_main

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps = plan(out, args.vectors)
    global_flags = (["--debug"] if args.debug else []) + (["--quiet"] if args.quiet else [])
    for i, step in enumerate(steps, 1):
        print(f"\n=== [{i}/{len(steps)}] {step.title}\n$ px4mix {shlex.join(step.argv)}", flush=True)
        t0 = time.perf_counter()
        step.status = px4mix_main(global_flags + step.argv)
        step.seconds = time.perf_counter() - t0
        sys.stdout.flush()
    write_index(out, steps)
    failed = [s for s in steps if s.status != 0]
    print("\n=== summary")
    for i, s in enumerate(steps, 1):
        print(f"  [{i}] {'ok  ' if s.status == 0 else f'FAIL({s.status})'} {s.seconds:6.1f} s  {s.title}")
    print(f"reports: {out / 'index.html'}")
    return 0 if not failed else max(s.status for s in failed)


def write_index(out: Path, steps: list[Step]) -> None:
    """One page linking every report, plot and artifact the demo produced."""
    links = [("fit report", "fit/report.html"), ("gap report", "gap/report.html"),
             ("identification report", "ident/report.html"), ("fleet report", "fleet/report.html"),
             ("fleet alerts (JSON)", "fleet/alerts.json"),
             ("export verification", "export"), ("loopback report", "loopback/loopback_report.json"),
             ("fit summary (JSON)", "fit/fit.json"), ("gap result (JSON)", "gap.json")]
    rows = "".join(
        f"<tr><td>{i}</td><td>{html.escape(s.title)}</td><td><code>px4mix {html.escape(shlex.join(s.argv))}</code>"
        f"</td><td>{'ok' if s.status == 0 else f'FAILED ({s.status})'}</td><td>{s.seconds:.1f} s</td></tr>"
        for i, s in enumerate(steps, 1)
    )
    items = "".join(f'<li><a href="{h}">{html.escape(t)}</a></li>' for t, h in links if (out / h).exists())
    page = (
        "<!doctype html><meta charset=utf-8><title>px4mix demo</title>"
        "<style>body{font-family:sans-serif;max-width:70em;margin:2em auto}td{padding:.2em .6em;"
        "border-bottom:1px solid #ddd}code{font-size:.85em}</style>"
        f"<h1>px4mix demo</h1><ul>{items}</ul><table><tr><th>#</th><th>step</th><th>command</th><th>result</th>"
        f"<th>time</th></tr>{rows}</table>"
    )
    atomic_write_text(out / "index.html", page)
    atomic_write_text(out / "demo.json", json.dumps(
        [{"title": s.title, "argv": s.argv, "status": s.status, "seconds": round(s.seconds, 2)} for s in steps],
        indent=2))
