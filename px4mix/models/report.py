"""Fit report: JSON summary, PNG plots (matplotlib Agg) and a self-contained HTML page."""

from __future__ import annotations

import html
import io
import json
from pathlib import Path

import numpy as np

from px4mix.io import atomic_write_bytes, atomic_write_text


def _fig_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def write_plots(out_dir: Path, summary: dict, series: dict | None = None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = summary["models"]
    names = list(models)
    files = []
    fig, ax = plt.subplots(figsize=(7, 3.5))
    w = 0.25
    for j, split in enumerate(("train", "val", "test")):
        ax.bar(np.arange(len(names)) + (j - 1) * w, [models[n]["mse"].get(split, np.nan) for n in names], w, label=split)
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("MSE (command^2)")
    ax.set_title(f"Table I: MSE per model ({summary['split']} split)")
    ax.legend()
    atomic_write_bytes(out_dir / "mse_table.png", _fig_bytes(fig))
    files.append("mse_table.png")
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3), squeeze=False)
    for ax, n in zip(axes[0], names):
        hgm = models[n]["histogram"]
        edges = np.asarray(hgm["edges"])
        ax.bar(0.5 * (edges[1:] + edges[:-1]), hgm["counts"], width=np.diff(edges))
        ax.set_title(f"{n} ({hgm['split']})")
        ax.set_xlabel("error (command)")
    atomic_write_bytes(out_dir / "error_histograms.png", _fig_bytes(fig))
    files.append("error_histograms.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for j, n in enumerate(names):
        pm = models[n]["per_motor"]
        ax.errorbar(np.arange(len(pm)) + 0.1 * j, [p["mean"] for p in pm], [p["std"] for p in pm], fmt="o", capsize=3,
                    label=n)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("motor")
    ax.set_ylabel("error mean +- std (eq. 19)")
    ax.legend()
    atomic_write_bytes(out_dir / "per_motor_error.png", _fig_bytes(fig))
    files.append("per_motor_error.png")
    if series:
        fig, ax = plt.subplots(figsize=(9, 3.5))
        t = series["t_s"]
        ax.plot(t, series["target"], "k.", ms=2, label="logged command (motor 0)")
        for n, y in series["pred"].items():
            ax.plot(t, y, ".", ms=1.5, label=n)
        ax.set_xlabel("t (s), test samples")
        ax.set_ylabel("ESC command")
        ax.legend(markerscale=5, fontsize=8)
        atomic_write_bytes(out_dir / "test_series.png", _fig_bytes(fig))
        files.append("test_series.png")
    return files


def write_html(out_dir: Path, summary: dict, plots: list[str]) -> Path:
    rows = "".join(
        f"<tr><td>{html.escape(n)}</td>" + "".join(f"<td>{m['mse'].get(s, float('nan')):.4g}</td>" for s in ("train", "val", "test"))
        + f"<td>{m['mse_normalised'].get('test', float('nan')):.3f}</td><td>{m['fit_percent']:.1f}</td></tr>"
        for n, m in summary["models"].items()
    )
    params = html.escape(json.dumps(summary.get("px4_params", {}), indent=1))
    notes = "".join(f"<li>{html.escape(s)}</li>" for s in summary.get("notes", []))
    imgs = "".join(f'<p><img src="{p}" alt="{p}"></p>' for p in plots)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>px4mix fit report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}td,th{{padding:2px 8px;border-bottom:1px solid #ccc}}</style>
</head><body><h1>px4mix fit report</h1>
<p>Split: <b>{html.escape(summary['split'])}</b> ({html.escape(json.dumps(summary.get('split_info', {})))}).
Samples: {html.escape(json.dumps(summary['n_samples']))}. Recommended: <b>{html.escape(str(summary.get('recommended')))}</b>.</p>
<table><tr><th>model</th><th>train MSE</th><th>val MSE</th><th>test MSE</th><th>test MSE / var</th><th>fit %</th></tr>{rows}</table>
<ul>{notes}</ul><h2>Fitted parameters</h2><pre>{params}</pre>{imgs}</body></html>"""
    path = out_dir / "report.html"
    atomic_write_text(path, page)
    return path
