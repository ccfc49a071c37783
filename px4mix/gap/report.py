"""HTML report with PNG plots: residual by regime, before/after overlays, effect scores."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from px4mix.gap.residuals import CHANNEL_UNITS, CHANNELS
from px4mix.io import atomic_output_dir


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_effect_scores(result: dict, path: Path) -> None:
    plt = _plt()
    eff = [e for e in result["effects"] if e.get("heldout_reduction") is not None]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    if eff:
        names = [e["name"] for e in eff]
        red = np.array([100 * e["heldout_reduction"] for e in eff])
        lo = np.array([100 * (e["ci"][0] if e["ci"][0] is not None else e["heldout_reduction"]) for e in eff])
        hi = np.array([100 * (e["ci"][1] if e["ci"][1] is not None else e["heldout_reduction"]) for e in eff])
        y = np.arange(len(names))
        ax.barh(y, red, xerr=[red - lo, hi - red], color="tab:blue", alpha=0.8)
        for yi, e in zip(y, eff):
            ax.text(max(red.max(), 1) * 1.02, yi, f"sel {e['selection_freq']:.2f}  BIC w {e['bic_weight']:.2f}",
                    va="center", fontsize=7)
        ax.set_yticks(y, names)
        ax.invert_yaxis()
    ax.set_xlabel("held-out residual reduction (%) with 95 % CI")
    ax.set_title(f"verdict: {result['verdict']['effect']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_regimes(result: dict, path: Path) -> None:
    plt = _plt()
    rows = result["where"]
    fig, ax = plt.subplots(figsize=(7, max(2.5, 0.25 * len(rows) + 1)))
    if rows:
        y = np.arange(len(rows))
        rms = np.array([r["rms"] for r in rows])
        lo = np.array([r["ci"][0] if r["ci"][0] is not None else r["rms"] for r in rows])
        hi = np.array([r["ci"][1] if r["ci"][1] is not None else r["rms"] for r in rows])
        colors = ["tab:red" if r["concentrated"] else "tab:gray" for r in rows]
        ax.barh(y, rms, xerr=[np.maximum(rms - lo, 0), np.maximum(hi - rms, 0)], color=colors)
        ax.axvline(rows[0]["baseline_rms"], color="k", ls="--", lw=1, label="clean-regime baseline")
        ax.set_yticks(y, [r["regime"] for r in rows], fontsize=7)
        ax.invert_yaxis()
        ax.legend(fontsize=7)
    ax.set_xlabel("nominal residual RMS (noise units); red = gap concentrates here")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_overlay(keep: dict, result: dict, path: Path, seconds: float = 20.0) -> None:
    """Measured vs nominal vs nominal + fitted effect on held-out data, for the channels the effect moves most."""
    from px4mix.gap.shrink import heldout_correction

    plt = _plt()
    data, prep, scores = keep["data"], keep["prep"], keep["scores"]
    lead = result["verdict"].get("leading", result["verdict"]["effect"])
    win = keep.get("set") or next((s for s in scores if s.name.value == lead), None)
    if keep.get("set") is not None:
        lead = " + ".join(m.name.value for m in keep["set"].members)
    meas = data.lowpass(data.meas)
    pred = data.lowpass(data.pred)
    corr = np.zeros_like(pred) if win is None else data.lowpass(
        win.heldout_correction(prep)[0] if hasattr(win, "heldout_correction") else heldout_correction(prep, win)[0])
    amp = np.sqrt(np.mean(corr[data.ok] ** 2, axis=0)) / data.noise_sigma if win is not None else np.ones(6)
    chans = np.argsort(-amp)[:3]
    # window where the fitted effect is largest (that is where before/after differ)
    mag = np.sqrt(np.sum((corr / data.noise_sigma) ** 2, axis=1)) * data.ok
    w = max(1, int(seconds / data.dt_s))
    centre = int(np.argmax(np.convolve(mag, np.ones(w) / w, mode="same"))) if win is not None else data.n // 2
    sl = slice(max(centre - w // 2, 0), min(centre + w // 2, data.n))
    fig, axes = plt.subplots(len(chans), 1, figsize=(8, 2.2 * len(chans)), sharex=True)
    for ax, j in zip(np.atleast_1d(axes), chans):
        t = data.t_s[sl]
        ax.plot(t, meas[sl, j] - pred[sl, j], "k", lw=0.8, label="before: measured - nominal")
        if win is not None:
            ax.plot(t, meas[sl, j] - pred[sl, j] - corr[sl, j], "tab:green", lw=0.8,
                    label=f"after: measured - (nominal + {lead}), held out")
            ax.plot(t, corr[sl, j], "tab:blue", lw=0.8, ls="--", label=f"fitted {lead}")
        ax.axhline(0, color="gray", lw=0.5)
        ax.set_ylabel(f"{CHANNELS[j]} [{CHANNEL_UNITS[j]}]", fontsize=8)
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(result: dict, out_dir: str | Path, keep: dict | None = None) -> Path:
    """Write report.html, result.json and PNG plots into ``out_dir`` (atomically replaced)."""
    out_dir = Path(out_dir)
    with atomic_output_dir(out_dir) as tmp:
        plots = []
        if result.get("effects"):
            plot_effect_scores(result, tmp / "effect_scores.png")
            plots.append(("Effect scores", "effect_scores.png"))
        if result.get("where"):
            plot_regimes(result, tmp / "residual_by_regime.png")
            plots.append(("Residual by regime", "residual_by_regime.png"))
        if keep and "data" in keep:
            plot_overlay(keep, result, tmp / "before_after.png")
            plots.append(("Before / after on held-out data", "before_after.png"))
        (tmp / "result.json").write_text(json.dumps(result, indent=2))
        (tmp / "report.html").write_text(_html(result, plots))
    return out_dir / "report.html"


def _html(r: dict, plots: list[tuple[str, str]]) -> str:
    v = r["verdict"]
    e = html.escape
    head = f"<h1>Sim-to-real gap: {e(str(r.get('log', {}).get('path', '')))}</h1>"
    verdict = (f"<h2>Verdict: {e(str(v['effect']))}" + (f" (motor {v['motor']}, CA_ROTOR{v.get('rotor_index')})"
                                                         if v.get("motor") is not None else "")
               + f", confidence {v['confidence']:.2f}</h2>"
               + (f"<p>{e(v['summary'])}" + (f" &mdash; {100 * v['share']:.0f} % of the gap" if v.get("share") is not None
                                             else "") + "</p>" if v.get("summary") else "")
               + f"<p>{e(v.get('reason', ''))}</p>")
    if v.get("also"):
        verdict += "<p>Also:</p><ul>" + "".join(
            f"<li>{e(a['effect'])}"
            + (f" (or {e(' / '.join(a['ambiguous_with']))}: not separable on this log)" if a.get("ambiguous_with") else "")
            + f": {e(a.get('summary', ''))} &mdash; "
            + (f"confidence {a['confidence']:.2f}, " if a.get("confidence") is not None else "")
            + f"{_pct(a['share'])} of the gap "
            f"(CI {_pct(a['share_ci'][0])}..{_pct(a['share_ci'][1])})</li>" for a in v["also"]) + "</ul>"
    if v.get("separating_manoeuvre"):
        verdict += f"<p>Separating manoeuvre: {e(v['separating_manoeuvre'])}</p>"
    s = r.get("shrink") or {}
    shrink = ""
    if s.get("before") is not None:
        shrink = (f"<h2>How far it shrinks</h2><p>{e(s['metric'])}: {s['before']:.3g} &rarr; {s['after']:.3g} "
                  f"(fraction {s['fraction'] if s['fraction'] is not None else float('nan'):.2f})</p>")
        rep = s.get("replay")
        if rep:
            vel, rate = rep["vel_rmse_mps"], rep["rate_rmse_radps"]
            shrink += (f"<p>Replay ({rep['windows']} windows of {rep['window_s']} s): velocity RMSE "
                       f"{_f(vel['before'])} &rarr; {_f(vel['after'])} m/s, rate RMSE {_f(rate['before'])} &rarr; "
                       f"{_f(rate['after'])} rad/s</p>")
    rows = "".join(
        f"<tr><td>{e(x['name'])}</td><td>{_pct(x.get('heldout_reduction'))}</td><td>{_ci(x.get('ci'))}</td>"
        f"<td>{_pct(x.get('share')) if x.get('in_set') else '-'}</td><td>{_ci(x.get('share_ci'))}</td>"
        f"<td>{_f(x.get('bic_weight'))}</td><td>{_f(x.get('selection_freq'))}</td>"
        f"<td>{e(x.get('summary') or x.get('reason', ''))}</td></tr>" for x in r.get("effects", []))
    table = ("<h2>Effects</h2><table border=1 cellpadding=3><tr><th>effect</th><th>held-out reduction alone</th>"
             "<th>95 % CI</th><th>share of the gap in the set</th><th>95 % CI</th><th>BIC weight</th>"
             "<th>bootstrap selection</th><th>parameters / why not testable</th></tr>"
             f"{rows}</table>")
    where = "".join(f"<li>{e(w)}</li>" for w in (r.get("where_detail") or {}).get("concentrated", []))
    where = f"<h2>Where the gap concentrates</h2><ul>{where or '<li>nowhere beyond the baseline</li>'}</ul>"
    nom = r.get("nominal", {})
    ident = "".join(f"<li>{e(i['name'])} = {i['value']:.4g} +- {i['std']:.2g} ({e(i['method'])}, R^2 {i['r2']:.2f})</li>"
                    for i in nom.get("identified", []))
    ident = ident or "<li>nothing identified from the log</li>"
    nominal = f"<h2>Nominal model</h2><p>source: {e(str(nom.get('source')))}</p><ul>{ident}</ul>"
    figs = "".join(f"<h2>{e(t)}</h2><img src='{f}'>" for t, f in plots)
    return f"<html><head><meta charset='utf-8'><title>px4mix gap</title></head><body>{head}{verdict}{shrink}{table}" \
           f"{where}{nominal}{figs}</body></html>"


def _f(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def _pct(x) -> str:
    if x is None:
        return "-"
    return f"{100 * x:.2g} %" if abs(x) < 0.01 else f"{100 * x:.1f} %"


def _ci(ci) -> str:
    return "-" if not ci or ci[0] is None else f"{100 * ci[0]:.1f}..{100 * ci[1]:.1f} %"
