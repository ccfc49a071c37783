"""`px4mix fleet report`: trends + alerts -> FLEET_DIR/report.html (self-contained: data as inline JSON, plots
drawn as SVG by inline JavaScript, nothing fetched) and FLEET_DIR/alerts.json.

The page: a summary, the table of vehicles needing attention (one row per alert, with its evidence), per-vehicle
interactive plots of every series against flight index, date or flight hours (points with 95 % intervals, the
fitted change model, the onset; hover a point for its log), and the logs that failed to scan.
"""

from __future__ import annotations

import html
import json
import logging
from pathlib import Path

import numpy as np

from px4mix import __version__
from px4mix.io import atomic_write_text

log = logging.getLogger(__name__)


def _series_payload(s: dict) -> dict:
    t = s.get("test")
    fit = None
    if t:
        fit = {k: t[k] for k in ("shape", "onset_index", "baseline", "slope_per_flight", "step", "statistic",
                                 "threshold", "p_value", "onset_interval_index")}
    return {"kind": s["kind"], "motor": s["motor"], "idx": [int(i) for i in s["idx"]],
            "y": [float(v) for v in s["y"]],
            "se": [None if not np.isfinite(v) else float(v) for v in s["se"]], "fit": fit}


def alerts_document(trends: dict) -> list[dict]:
    return [{"vehicle_id": a["vehicle_id"], "kind": a["kind"], "motor": a["motor"], "onset": a["onset"],
             "evidence": a["evidence"]} for a in trends["alerts"]]


def evidence_text(a: dict) -> str:
    e = a["evidence"]
    if e["shape"] == "drift":
        how = f"drift from flight {e['onset_flight']} (interval {e['onset_interval'][0]}-{e['onset_interval'][1]})"
        if e.get("slope_per_10_flights") is not None:
            how += f", {e['slope_per_10_flights']:+.4g} per 10 flights"
    else:
        how = f"step at flight {e['onset_flight']} (interval {e['onset_interval'][0]}-{e['onset_interval'][1]})"
    rel = f" ({100 * e['relative_change']:+.1f} %)" if e.get("relative_change") is not None else ""
    return (f"{how}; total change {e['total_change']:+.4g} +- {1.96 * e['total_change_se']:.2g}{rel} from "
            f"{e['baseline']:.4g}; test statistic {e['statistic']:.3g} > threshold {e['threshold']:.3g} "
            f"(false-alarm rate {e['false_alarm_rate']:.2g} per series, p {e['p_value']:.2g}); "
            f"{e['flight_hours_at_onset']:.2f} flight hours at onset")


def write_report(fdir: Path, rows: list[dict], trends: dict) -> dict[str, Path]:
    fdir = Path(fdir)
    alerts = alerts_document(trends)
    atomic_write_text(fdir / "alerts.json", json.dumps(alerts, indent=1))
    data = {"vehicles": {}, "alerts": alerts, "config": trends["config"], "version": __version__}
    for vid, v in trends["vehicles"].items():
        data["vehicles"][vid] = {"flights": [{"start_utc": f["start_utc"], "hours": f["flight_hours_before"],
                                              "path": Path(f["path"]).name} for f in v["flights"]],
                                 "series": {n: _series_payload(s) for n, s in v["series"].items()}}
    errors = [r for r in rows if r.get("error")]
    n_veh = len(trends["vehicles"])
    alert_rows = "\n".join(
        f'<tr class="alert" data-vehicle="{html.escape(a["vehicle_id"])}" data-kind="{a["kind"]}" '
        f'data-motor="{"" if a["motor"] is None else a["motor"]}" data-onset-flight="{a["evidence"]["onset_flight"]}">'
        f'<td><a href="#v-{html.escape(a["vehicle_id"])}" class="vlink">{html.escape(a["vehicle_id"])}</a></td>'
        f'<td>{a["kind"]}</td><td>{"" if a["motor"] is None else a["motor"]}</td>'
        f'<td>{html.escape(a["onset"])}</td><td>{a["evidence"]["onset_flight"]}</td>'
        f'<td>{html.escape(evidence_text(a))}</td></tr>' for a in alerts) or \
        '<tr><td colspan="6">no vehicle needs attention</td></tr>'
    err_rows = "\n".join(f'<tr><td>{html.escape(Path(r["path"]).name)}</td><td>{html.escape(str(r.get("error_kind")))}'
                         f'</td><td>{html.escape(str(r.get("error")))}</td></tr>' for r in errors) or \
        '<tr><td colspan="3">none</td></tr>'
    cfg = trends["config"]
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    page = _TEMPLATE.format(
        version=__version__, n_logs=len(rows), n_veh=n_veh, n_err=len(errors), n_alerts=len(alerts),
        fam=cfg["family_false_alarm"], alpha=f"{cfg['alpha_per_series']:.2g}", tested=cfg["series_tested"],
        alert_rows=alert_rows, err_rows=err_rows, payload=payload, script=_SCRIPT, style=_STYLE)
    atomic_write_text(fdir / "report.html", page)
    return {"report": fdir / "report.html", "alerts": fdir / "alerts.json"}


_STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222;max-width:1200px}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px;vertical-align:top}
th{background:#eee}tr.alert td{background:#fff3f0}.plots{display:flex;flex-wrap:wrap;gap:10px}
.plot{border:1px solid #ddd;padding:4px}.plot h4{margin:2px 0;font-size:13px}.flag{color:#b00;font-weight:bold}
#tip{position:fixed;pointer-events:none;background:#333;color:#fff;padding:3px 6px;font-size:12px;border-radius:3px;display:none}
"""

_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>px4mix fleet report</title>
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'">
<style>{style}</style></head><body>
<h1>px4mix fleet report</h1>
<p id="summary">{n_logs} logs, {n_veh} vehicles, {n_err} logs failed to scan, <b>{n_alerts} alert(s)</b>.
Change test: segmented regression (drift or step) against a constant, threshold from Monte Carlo under
independent flight-to-flight noise at a false-alarm rate of {alpha} per series ({tested} series tested; at most
{fam} chance of any false alarm in a fleet with no change), plus a minimum relevant change per kind. px4mix {version}.</p>
<h2>Vehicles needing attention</h2>
<table id="alerts"><thead><tr><th>vehicle</th><th>kind</th><th>motor</th><th>onset (UTC)</th><th>onset flight</th>
<th>evidence</th></tr></thead><tbody>
{alert_rows}
</tbody></table>
<h2>Trends per vehicle</h2>
<p>vehicle <select id="vehicle"></select> x axis <select id="xaxis"><option value="flight">flight index</option>
<option value="date">date</option><option value="hours">flight hours</option></select></p>
<div id="plots" class="plots"></div>
<h2>Logs that failed</h2>
<table id="errors"><thead><tr><th>log</th><th>kind</th><th>reason</th></tr></thead><tbody>
{err_rows}
</tbody></table>
<div id="tip"></div>
<script type="application/json" id="fleet-data">{payload}</script>
<script>{script}</script>
</body></html>
"""

_SCRIPT = r"""
"use strict";
const D = JSON.parse(document.getElementById("fleet-data").textContent);
const NS = "http://www.w3.org/2000/svg";
const W = 360, H = 200, M = {l: 56, r: 10, t: 10, b: 30};
const tip = document.getElementById("tip");
function el(tag, attrs, parent) {
  const e = document.createElementNS(NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
function xval(v, k, axis) {
  const f = v.flights[k];
  if (axis === "date") return Date.parse(f.start_utc) / 86400000;
  if (axis === "hours") return f.hours;
  return k;
}
function fmt(x) { return Math.abs(x) >= 1000 ? x.toFixed(0) : String(Number(x.toPrecision(5))); }
function alertFor(vid, name, s) {
  return D.alerts.find(a => a.vehicle_id === vid && a.evidence.series === name);
}
function plot(vid, name, s, axis) {
  const v = D.vehicles[vid];
  const box = document.createElement("div");
  box.className = "plot";
  box.dataset.series = name;
  const a = alertFor(vid, name, s);
  const h = document.createElement("h4");
  h.textContent = name + (a ? "  ALERT" : "");
  if (a) h.className = "flag";
  box.appendChild(h);
  const svg = el("svg", {width: W, height: H, viewBox: `0 0 ${W} ${H}`});
  box.appendChild(svg);
  const xs = s.idx.map(k => xval(v, k, axis));
  const lo = s.y.map((y, i) => s.se[i] == null ? y : y - 1.96 * s.se[i]);
  const hi = s.y.map((y, i) => s.se[i] == null ? y : y + 1.96 * s.se[i]);
  let x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...lo, ...s.y), y1 = Math.max(...hi, ...s.y);
  if (x1 === x0) x1 = x0 + 1;
  if (y1 === y0) { y1 += Math.abs(y1) * 1e-3 + 1e-9; y0 -= Math.abs(y0) * 1e-3 + 1e-9; }
  const pad = 0.05 * (y1 - y0); y0 -= pad; y1 += pad;
  const X = x => M.l + (x - x0) / (x1 - x0) * (W - M.l - M.r);
  const Y = y => H - M.b - (y - y0) / (y1 - y0) * (H - M.t - M.b);
  el("line", {x1: M.l, y1: H - M.b, x2: W - M.r, y2: H - M.b, stroke: "#888"}, svg);
  el("line", {x1: M.l, y1: M.t, x2: M.l, y2: H - M.b, stroke: "#888"}, svg);
  for (const yy of [y0 + pad, (y0 + y1) / 2, y1 - pad]) {
    const t = el("text", {x: M.l - 4, y: Y(yy) + 4, "text-anchor": "end", "font-size": 10}, svg);
    t.textContent = fmt(yy);
  }
  const lab = el("text", {x: (W + M.l) / 2, y: H - 6, "text-anchor": "middle", "font-size": 10}, svg);
  lab.textContent = axis === "date" ? "days since 1970" : axis === "hours" ? "flight hours" : "flight index";
  for (const xx of [x0, x1]) {
    const t = el("text", {x: X(xx), y: H - M.b + 12, "text-anchor": "middle", "font-size": 10}, svg);
    t.textContent = fmt(xx);
  }
  if (s.fit) {  // the fitted model over the flights (constant before the onset)
    const f = s.fit, pts = [];
    s.idx.forEach((k, i) => {
      const y = f.shape === "drift" ? f.baseline + f.slope_per_flight * Math.max(0, i - f.onset_index)
                                    : f.baseline + (i >= f.onset_index ? f.step : 0);
      pts.push(`${X(xs[i])},${Y(y)}`);
    });
    el("polyline", {points: pts.join(" "), fill: "none", stroke: a ? "#c00" : "#4a4", "stroke-width": 1.5,
                    class: "fit"}, svg);
    if (a) {
      const xo = X(xs[f.onset_index]);
      el("line", {x1: xo, y1: M.t, x2: xo, y2: H - M.b, stroke: "#c00", "stroke-dasharray": "4 3", class: "onset"}, svg);
    }
  }
  s.y.forEach((y, i) => {
    if (s.se[i] != null) el("line", {x1: X(xs[i]), x2: X(xs[i]), y1: Y(lo[i]), y2: Y(hi[i]), stroke: "#99b"}, svg);
    const c = el("circle", {cx: X(xs[i]), cy: Y(y), r: 2.5, fill: "#225", class: "pt"}, svg);
    const f = v.flights[s.idx[i]];
    c.addEventListener("mouseenter", ev => {
      tip.style.display = "block"; tip.style.left = (ev.clientX + 12) + "px"; tip.style.top = (ev.clientY + 12) + "px";
      tip.textContent = `${f.path}  flight ${s.idx[i]}  ${f.start_utc}  ${fmt(y)}` +
                        (s.se[i] != null ? ` +- ${fmt(1.96 * s.se[i])}` : "");
    });
    c.addEventListener("mouseleave", () => { tip.style.display = "none"; });
  });
  return box;
}
function draw() {
  const vid = document.getElementById("vehicle").value, axis = document.getElementById("xaxis").value;
  const root = document.getElementById("plots");
  root.replaceChildren();
  if (!vid) return;
  const v = D.vehicles[vid];
  for (const name of Object.keys(v.series)) {
    if (v.series[name].y.length) root.appendChild(plot(vid, name, v.series[name], axis));
  }
}
const sel = document.getElementById("vehicle");
const ids = Object.keys(D.vehicles).sort();
const flagged = new Set(D.alerts.map(a => a.vehicle_id));
for (const id of ids) {
  const o = document.createElement("option");
  o.value = id; o.textContent = id + (flagged.has(id) ? " (alert)" : "");
  sel.appendChild(o);
}
if (D.alerts.length) sel.value = D.alerts[0].vehicle_id;
sel.addEventListener("change", draw);
document.getElementById("xaxis").addEventListener("change", draw);
for (const a of document.querySelectorAll("a.vlink")) {
  a.addEventListener("click", ev => { ev.preventDefault(); sel.value = a.textContent; draw(); });
}
draw();
"""
