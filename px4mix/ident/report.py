"""Identification report: PNG plots (fit overlay, correlations with 95 % bands, Bode, step) and one HTML page."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from px4mix.io import atomic_write_bytes, atomic_write_text


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())


def plot_overlay(axis: str, kept: dict, best: str, path: Path) -> None:
    """The most excited held-out block: measured output, one-step and free-run of every model."""
    plt = _plt()
    data, models = kept["data"], kept["models"]
    blk = max(data.role("test"), key=lambda b: float(np.sum((b.y - b.y.mean()) ** 2)))
    t = np.arange(blk.y.size) / data.rate_hz
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    a1.plot(t, blk.y, "k", lw=1.2, label="measured")
    a2.plot(t, blk.y, "k", lw=1.2, label="measured")
    for name, m in models.items():
        s = m.orders.start if hasattr(m, "orders") else m.start
        lw = 1.4 if name == best else 0.8
        a1.plot(t[s:], m.simulate(blk.u, blk.y), lw=lw, label=name)
        a2.plot(t[s:], m.one_step(blk.u, blk.y), lw=lw, label=name)
    for a, title in ((a1, "free-run simulation"), (a2, "one-step prediction")):
        a.set_title(f"{axis}: {title} on a held-out block", fontsize=9)
        a.grid(alpha=0.3)
    lo, hi = np.percentile(blk.y, [0.5, 99.5])
    pad = 0.5 * (hi - lo) + 1e-9
    a1.set_ylim(lo - pad, hi + pad)
    a1.legend(fontsize=7, ncol=5)
    a2.set_xlabel("s from block start")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_correlations(axis: str, entry: dict, name: str, path: Path) -> None:
    plt = _plt()
    c = entry["correlations"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3))
    b = c["band_95"]
    a1.stem(c["autocorr"]["lags"], c["autocorr"]["r"], basefmt=" ")
    a2.stem(c["crosscorr"]["lags"], c["crosscorr"]["r"], basefmt=" ")
    for a in (a1, a2):
        a.axhline(b, color="r", ls="--", lw=1)
        a.axhline(-b, color="r", ls="--", lw=1)
        a.grid(alpha=0.3)
    a1.set_title(f"{axis} {name}: residual autocorrelation (95 % band)", fontsize=8)
    a2.set_title("input-residual cross-correlation (lags >= 0 tested; < 0 feedback)", fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_bode_step(axis: str, a: dict, path: Path) -> None:
    plt = _plt()
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(11, 3))
    for name, m in a["models"].items():
        if not m.get("bode"):
            continue
        bd = m["bode"]
        a1.semilogx(bd["f_hz"], 20 * np.log10(np.maximum(bd["mag"], 1e-12)), label=name)
        a2.semilogx(bd["f_hz"], bd["phase_deg"], label=name)
        if m.get("step"):
            a3.plot(m["step"]["t_s"], m["step"]["y"], label=name)
    a1.set_title(f"{axis}: |G| dB", fontsize=9)
    a2.set_title("phase deg", fontsize=9)
    a3.set_title("step response", fontsize=9)
    for x in (a1, a2, a3):
        x.grid(alpha=0.3)
    a1.set_xlabel("Hz")
    a2.set_xlabel("Hz")
    a3.set_xlabel("s")
    a3.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _f(v, spec=".1f"):
    return "-" if v is None else format(v, spec)


def write_report(result: dict, out_dir: str | Path, keep: dict | None) -> Path:
    """Plots and report.html in ``out_dir`` (each file written atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"<h1>px4mix ident</h1><p>logs: {html.escape(', '.join(result['logs']))}<br>loop "
             f"<b>{result['loop']}</b>, black-box models at {result['rate_hz']:g} Hz, split "
             f"{html.escape(result['split']['method'])} ({html.escape(result['split']['pattern'])}). Fit % = 100 (1 - "
             "||y - y_hat|| / ||y - mean y||) on held-out blocks that no choice looked at.</p>"]
    for ax, a in result["axes"].items():
        parts.append(f"<h2>{ax}</h2>")
        if "error" in a:
            parts.append(f"<p>not identified: {html.escape(a['error'])}</p>")
            continue
        parts.append("<p>" + "<br>".join(html.escape(n) for n in a.get("notes", [])) + "</p>")
        parts.append("<table border=1 cellpadding=3><tr><th>model</th><th>orders</th><th>held-out one-step</th>"
                     "<th>held-out free-run</th><th>validation free-run</th><th>train free-run</th><th>white</th>"
                     "<th>r_ue</th><th>offset</th><th>bandwidth Hz</th></tr>")
        for name, m in a["models"].items():
            f = m["fit_percent"]
            star = " (best)" if name == a["best"] else ""
            parts.append(f"<tr><td>{name}{star}</td><td>{html.escape(str(m.get('orders')))}</td>"
                         f"<td>{_f(f['heldout_one_step'])}</td><td>{_f(f['heldout_free_run'])}</td>"
                         f"<td>{_f(f['val_free_run'])}</td><td>{_f(f['train'])}</td>"
                         f"<td>{'ok' if m['whiteness_ok'] else 'no'}</td><td>{'ok' if m['independence_ok'] else 'no'}"
                         f"</td><td>{_f(m.get('input_offset'), '+.4f')}</td><td>{_f(m.get('bandwidth_hz'), '.2f')}</td>"
                         "</tr>")
        parts.append("</table>")
        exp = next((m["offset_experiment"] for m in a["models"].values() if m.get("offset_experiment")), None)
        if exp:
            parts.append(f"<p>constant input disturbance (ARX): held-out free-run fit without "
                         f"{_f(exp['without']['heldout_free_run'])} %, with {_f(exp['with']['heldout_free_run'])} % "
                         f"(offset {_f(exp['input_offset'], '+.4f')}; kept: {exp['kept']})</p>")
        p = a.get("physical")
        if p and "error" not in p:
            ci = p.get("intervals", {})
            rows = []
            for k, label, sc in (("K", "K rad/s^2 per unit", 1), ("tau_s", "motor tau ms", 1e3),
                                 ("delay_s", "delay ms", 1e3), ("inertia_kgm2", "inertia kg m^2", 1),
                                 ("offset", "input offset", 1)):
                val = p.get("input_offset" if k == "offset" else k)
                c = ci.get(k)
                rows.append(f"<tr><td>{label}</td><td>{_f(None if val is None else val * sc, '.4g')}</td><td>"
                            + (f"[{c['ci95'][0] * sc:.4g}, {c['ci95'][1] * sc:.4g}]" if c and None not in c["ci95"]
                               else "-") + "</td></tr>")
            parts.append(f"<h3>rate plant, physical ({p['rate_hz']:g} Hz)</h3><p>{html.escape(p['model'])}; "
                         f"{html.escape(p['inertia_basis'])}</p><p>" + "<br>".join(html.escape(n) for n in
                                                                        p.get("notes", [])) +
                         "</p><table border=1 cellpadding=3><tr><th>parameter"
                         "</th><th>estimate</th><th>95 % interval</th></tr>" + "".join(rows) + "</table>")
        if keep and ax in keep:
            plot_overlay(ax, keep[ax], a["best"], out / f"{ax}_overlay.png")
            parts.append(f'<img src="{ax}_overlay.png">')
        if a["best"]:
            plot_correlations(ax, a["models"][a["best"]], a["best"], out / f"{ax}_correlations.png")
            parts.append(f'<img src="{ax}_correlations.png">')
        plot_bode_step(ax, a, out / f"{ax}_bode_step.png")
        parts.append(f'<img src="{ax}_bode_step.png">')
    ag = result.get("against")
    if ag:
        parts.append("<h2>sim-to-real: where the dynamics differ</h2>")
        parts.append(f"<p>{html.escape(ag.get('sim_source', ''))}</p><table border=1 cellpadding=3><tr><th>axis</th>"
                     "<th>parameter</th><th>real</th><th>sim</th><th>difference [95 %]</th><th>differs</th></tr>")
        for ax, rows in ag.get("axes", {}).items():
            for k, r in rows.get("parameters", {}).items():
                parts.append(f"<tr><td>{ax}</td><td>{k}</td><td>{_f(r['real'], '.4g')}</td><td>{_f(r['sim'], '.4g')}"
                             f"</td><td>{_f(r['diff'], '.4g')} [{_f(r['ci95'][0], '.3g')}, {_f(r['ci95'][1], '.3g')}]"
                             f"</td><td>{'yes' if r['differs'] else 'no'}</td></tr>")
        parts.append("</table>")
        ev = ag.get("gap_evidence", [])
        if ev:
            parts.append("<p>evidence for gap: " + "; ".join(html.escape(f"{e['axis']}: {e['effects']} ({e['why']})")
                                                          for e in ev) + "</p>")
    page = "<!doctype html><html><head><meta charset='utf-8'><title>px4mix ident</title></head><body>" + \
        "\n".join(parts) + "</body></html>"
    atomic_write_text(out / "report.html", page)
    return out / "report.html"
