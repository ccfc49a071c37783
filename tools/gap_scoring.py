"""Scoring for tools/gap_benchmark.py: read a `px4mix gap` result defensively, compare it with the truth, summarise.

The diagnoser's JSON is changing while this runs (issue 11): ``verdict.also`` (secondary effects), ``onset_s``,
``share``, 1-based ``motor`` with a 0-based ``rotor_index``. ``parse_result`` accepts both the old shape (0-based
``motor``, no ``also``) and the new; motors here are always PX4's 1-based Motor N.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

NON_EFFECTS = {"none", "ambiguous", None}
TARGETS = {"top1": 0.90, "none_fp": 0.10, "pairs_both": 0.80, "onset_within_0p5": 1.0, "shrink": 0.60,
           "ece": 0.10, "s_per_3min": 30.0}


def parse_result(r: dict) -> dict:
    """{primary, motor (1-based), confidence, reported [(effect, motor, onset_s, share)], supported, ...}."""
    v = r.get("verdict") or {}
    effects = [e for e in (r.get("effects") or []) if isinstance(e, dict)]
    also_raw = [a for a in (v.get("also") or []) if isinstance(a, dict)]
    one_based = "rotor_index" in v or any("rotor_index" in d for d in also_raw + effects)

    def motor_of(d: dict):
        if d.get("rotor_index") is not None:
            return int(d["rotor_index"]) + 1
        m = d.get("motor")
        if m is None:
            return None
        try:
            return int(m) + (0 if one_based else 1)
        except (TypeError, ValueError):
            return None

    def onset_of(name, d: dict):
        if "onset_s" in d:  # the member's own form: None is "throughout", not "unknown"
            return None if d["onset_s"] is None else float(d["onset_s"])
        # the old shape (no onset_s on the verdict): the effect's own entry. Never for a member that has the key:
        # a set member fitted throughout read the single-effect onset here, and three lag + thrust-scale pairs
        # were scored "thrust scale from 15.6-30.1 s" that the diagnoser had reported throughout (session 5)
        for e in effects:
            if e.get("name") == name and e.get("onset_s") is not None:
                return float(e["onset_s"])
        return None

    primary = v.get("effect")
    reported = []
    lead = v.get("leading") if primary == "ambiguous" else primary
    if lead not in NON_EFFECTS:
        reported.append({"effect": lead, "motor": motor_of(v), "onset_s": onset_of(lead, v), "share": v.get("share"),
                         "primary": True})
    for a in also_raw:
        name = a.get("effect") or a.get("name")
        if name not in NON_EFFECTS:
            reported.append({"effect": name, "motor": motor_of(a), "onset_s": onset_of(name, a),
                             "share": a.get("share"), "primary": False,
                             "ambiguous_with": list(a.get("ambiguous_with") or []),
                             "keep_freq": a.get("keep_freq"), "confidence": a.get("confidence")})
    shrink = r.get("shrink") or {}
    return {"primary": primary if primary is not None else "none", "motor": motor_of(v),
            "confidence": float(v.get("confidence") or 0.0), "reported": reported,
            "ambiguous_with": list(v.get("ambiguous_with") or []), "supported": v.get("supported", True),
            "reason": v.get("reason"), "shrink": shrink.get("fraction"), "replay": shrink.get("replay"),
            "motor_numbering": "1-based" if one_based else "0-based (converted)"}


def _match(truth: dict, item: dict) -> bool:
    return item["effect"] == truth["name"] and (truth.get("motor") is None or item.get("motor") == truth["motor"])


def score_flight(truth: list[dict], parsed: dict) -> dict:
    """Per-flight scores. ``truth``: [{"name", "motor" (1-based or None), "onset_s"}], [] for a clean flight."""
    rep = parsed["reported"]
    prim = next((x for x in rep if x["primary"]), None)
    if not truth:
        top1 = parsed["primary"] == "none"
    else:
        top1 = parsed["primary"] != "ambiguous" and prim is not None and any(_match(t, prim) for t in truth)
    found = [any(_match(t, x) for x in rep) for t in truth]
    # ... or named as the alternative of a member flagged ambiguous (thrust scale / mass change the log cannot
    # tell apart): reported beside the strict count, never instead of it
    found_amb = [f or any(t["name"] in x.get("ambiguous_with", []) for x in rep)
                 or t["name"] in parsed.get("ambiguous_with", []) for f, t in zip(found, truth)]
    onset_err = []
    for t in truth:
        if t.get("onset_s") is None:
            continue
        hit = next((x for x in rep if _match(t, x)), None)
        onset_err.append(None if hit is None or hit["onset_s"] is None else abs(hit["onset_s"] - t["onset_s"]))
    fp = [x["effect"] for x in rep if not any(_match(t, x) for t in truth)]
    return {"top1": bool(top1), "found": found, "found_or_ambiguous": found_amb, "onset_err_s": onset_err, "false_effects": fp}


def calibration(conf: list[float], correct: list[bool], n_bins: int = 10) -> tuple[list[dict], float | None]:
    """Reliability table (equal-width confidence bins) and the expected calibration error sum n_b/N |acc - conf|."""
    if not conf:
        return [], None
    c = np.clip(np.asarray(conf, dtype=float), 0.0, 1.0)
    y = np.asarray(correct, dtype=float)
    idx = np.minimum((c * n_bins).astype(int), n_bins - 1)
    rows, ece = [], 0.0
    for b in range(n_bins):
        m = idx == b
        if not m.any():
            continue
        acc, mc = float(y[m].mean()), float(c[m].mean())
        rows.append({"bin": f"{b / n_bins:.1f}-{(b + 1) / n_bins:.1f}", "n": int(m.sum()), "mean_confidence": mc,
                     "accuracy": acc})
        ece += m.sum() / len(c) * abs(acc - mc)
    return rows, float(ece)


def secondary_confidence(item: dict, verdict_confidence: float) -> float:
    """A secondary's own confidence (``also[].confidence``) where the diagnoser gives one; else the verdict's,
    which is what a reader takes it at (session 5: a wrong secondary reported beside a 0.98 verdict)."""
    c = item.get("confidence")
    return float(verdict_confidence if c is None else c)


def secondaries(rows: list[dict]) -> dict:
    """Calibration of the secondaries (``also``), not only of the primary: each secondary of every flight with its
    confidence and whether a true effect matches it; confident wrong ones (>= 0.9) listed."""
    conf, right, keep, wrong = [], [], [], []
    for r in rows:
        truth = r["truth"]
        for x in r["parsed"]["reported"]:
            if x["primary"]:
                continue
            c = secondary_confidence(x, r["parsed"]["confidence"])
            # right: a true effect of that name (and motor) with the same form, throughout or from an onset
            ok = any(_match(t, x) and (t.get("onset_s") is None) == (x.get("onset_s") is None) for t in truth)
            conf.append(c)
            right.append(ok)
            keep.append(x.get("keep_freq"))
            if not ok and c >= 0.9:
                wrong.append({"name": r.get("name"), "effect": x["effect"], "confidence": c})
    table, ece = calibration(conf, right)
    kf = [(k, ok) for k, ok in zip(keep, right) if k is not None]
    _, ece_keep = calibration([k for k, _ in kf], [ok for _, ok in kf])
    return {"n": len(conf), "right": int(sum(right)), "ece": ece, "calibration": table,
            "ece_of_keep_freq": ece_keep, "confident_wrong": wrong}


def summarise(rows: list[dict], library: set[str]) -> dict:
    """Benchmark metrics over flight rows (each: kind, truth, parsed, score, diagnose_s, log_s)."""
    def mean(xs):
        xs = [x for x in xs if x is not None]
        return float(np.mean(xs)) if xs else None

    single = [r for r in rows if r["kind"] == "single"]
    none = [r for r in rows if r["kind"] == "none"]
    pairs = [r for r in rows if r["kind"] == "pair"]
    onset = [r for r in rows if r["kind"] == "onset"]
    in_lib = [r for r in single if r["truth"][0]["name"] in library]
    all_true = [f for r in rows for f in r["score"]["found"]]
    errs = [e for r in onset + pairs for e in r["score"]["onset_err_s"]]
    shr = [r["parsed"]["shrink"] for r in single + onset + pairs if r["score"]["top1"] and r["parsed"]["shrink"] is not None]
    per3 = [r["diagnose_s"] * 180.0 / max(r["log_s"], 1.0) for r in rows if r.get("diagnose_s") is not None]
    cpu3 = [r["diagnose_cpu_s"] * 180.0 / max(r["log_s"], 1.0) for r in rows if r.get("diagnose_cpu_s") is not None]
    table, ece = calibration([r["parsed"]["confidence"] for r in rows], [r["score"]["top1"] for r in rows])
    labels = sorted({r["truth"][0]["name"] for r in single + onset}) + ["none"]
    cols = Counter()
    conf: dict[str, Counter] = {t: Counter() for t in labels}
    for r in single + onset + none:
        t = r["truth"][0]["name"] if r["truth"] else "none"
        p = r["parsed"]["primary"]
        if r["truth"] and p == t and not r["score"]["top1"]:
            p = "wrong_motor"
        conf[t][p] += 1
        cols[p] += 1
    return {
        "flights": len(rows), "single": len(single), "none": len(none), "pairs": len(pairs), "onset": len(onset),
        "top1": mean([r["score"]["top1"] for r in single]),
        "top1_in_library": mean([r["score"]["top1"] for r in in_lib]),
        "top1_onset": mean([r["score"]["top1"] for r in onset]),
        "top1_pairs_primary_in_truth": mean([r["score"]["top1"] for r in pairs]),
        "recall_true_effects": mean(all_true),
        "pairs_both_found": mean([all(r["score"]["found"]) for r in pairs]),
        "pairs_both_found_or_ambiguous": mean([all(r["score"].get("found_or_ambiguous", r["score"]["found"]))
                                               for r in pairs]),
        "none_false_positive_rate": mean([not r["score"]["top1"] for r in none]),
        "onset_found": len([e for e in errs if e is not None]), "onset_total": len(errs),
        "onset_mean_abs_err_s": mean(errs), "onset_within_0p5": mean([e is not None and e <= 0.5 for e in errs]),
        "mean_heldout_shrink_correct": mean(shr),
        "ece": ece, "calibration": table, "secondaries": secondaries(rows),
        "diagnose_s_per_3min_mean": mean(per3), "diagnose_s_per_3min_max": max(per3) if per3 else None,
        "diagnose_cpu_s_per_3min_mean": mean(cpu3), "diagnose_cpu_s_per_3min_max": max(cpu3) if cpu3 else None,
        "unsupported": sum(1 for r in rows if r["parsed"]["supported"] is False),
        "confusion": {t: dict(conf[t]) for t in labels}, "confusion_columns": sorted(cols),
        "not_in_library": sorted({r["truth"][0]["name"] for r in single + onset} - library),
        "listing": [{"name": r.get("name"), "kind": r["kind"], "truth": _label(r["truth"]),
                     "reported": _label([{"name": x["effect"], "motor": x["motor"], "onset_s": x["onset_s"]}
                                         for x in r["parsed"]["reported"]]) or r["parsed"]["primary"],
                     "confidence": r["parsed"]["confidence"], "found": r["score"]["found"],
                     "onset_err_s": r["score"]["onset_err_s"]} for r in pairs + onset],
    }


def _label(items: list[dict]) -> str:
    return " + ".join(f"{t['name']}{'' if t.get('motor') is None else ' motor ' + str(t['motor'])}"
                      f"{'' if t.get('onset_s') is None else ' from ' + format(t['onset_s'], '.1f') + ' s'}"
                      for t in items)


def _f(x, pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.0f} %" if pct else f"{x:.3g}"


def markdown(s: dict, generator: str, header: str = "") -> str:
    """A markdown report of one generator's summary (the same numbers print_summary shows)."""
    T = TARGETS
    lines = [f"### generator `{generator}`", header, "",
             "| metric | value | target |", "|---|---|---|",
             f"| flights (single / none / pairs / onset) | {s['single']} / {s['none']} / {s['pairs']} / {s['onset']} | |",
             f"| top-1, one effect | {_f(s['top1'], True)} | >= {T['top1']:.0%} |",
             f"| top-1, one effect the library has | {_f(s['top1_in_library'], True)} | |",
             f"| top-1, faults with an onset | {_f(s['top1_onset'], True)} | |",
             f"| pairs: primary is one of the two | {_f(s['top1_pairs_primary_in_truth'], True)} | |",
             f"| pairs: both effects reported | {_f(s['pairs_both_found'], True)} | >= {T['pairs_both']:.0%} |",
             f"| pairs: both reported, or one as a flagged ambiguous alternative | "
             f"{_f(s.get('pairs_both_found_or_ambiguous'), True)} | |",
             f"| recall of every true effect | {_f(s['recall_true_effects'], True)} | |",
             f"| `none` false positives | {_f(s['none_false_positive_rate'], True)} | <= {T['none_fp']:.0%} |",
             f"| onset found / within 0.5 s / mean error | {s['onset_found']}/{s['onset_total']} / "
             f"{_f(s['onset_within_0p5'], True)} / {_f(s['onset_mean_abs_err_s'])} s | within 0.5 s |",
             f"| mean held-out shrink (correct) | {_f(s['mean_heldout_shrink_correct'], True)} | >= {T['shrink']:.0%} |",
             f"| expected calibration error | {_f(s['ece'])} | <= {T['ece']} |",
             f"| diagnose s per 3-min log (mean / max) | {_f(s['diagnose_s_per_3min_mean'])} / "
             f"{_f(s['diagnose_s_per_3min_max'])} | <= {T['s_per_3min']:.0f} |",
             f"| diagnose CPU s per 3-min log (mean / max) | {_f(s.get('diagnose_cpu_s_per_3min_mean'))} / "
             f"{_f(s.get('diagnose_cpu_s_per_3min_max'))} | |",
             f"| refused (unsupported) | {s['unsupported']} | |"]
    if s["not_in_library"]:
        lines.append(f"\nTruth effects the diagnoser has no name for (always a miss): {', '.join(s['not_in_library'])}.")
    cols = s["confusion_columns"]
    lines += ["", "Confusion (rows truth, columns primary verdict; single-effect, onset and clean flights):", "",
              "| truth \\ verdict | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for t, row in s["confusion"].items():
        lines.append(f"| {t} | " + " | ".join(str(row.get(c, 0)) or "" for c in cols) + " |")
    if s.get("listing"):
        lines += ["", "Two-effect and onset flights:", "", "| flight | truth | reported (primary first) | confidence |",
                  "|---|---|---|---|"]
        lines += [f"| {x['name']} | {x['truth']} | {x['reported']} | {x['confidence']:.2f} |" for x in s["listing"]]
    lines += ["", "Calibration (reliability bins):", "", "| confidence | n | mean confidence | accuracy |",
              "|---|---|---|---|"]
    lines += [f"| {b['bin']} | {b['n']} | {b['mean_confidence']:.2f} | {b['accuracy']:.2f} |" for b in s["calibration"]]
    sec = s.get("secondaries")
    if sec and sec["n"]:
        lines += ["", f"Secondaries (`also`): {sec['right']}/{sec['n']} right, ECE {_f(sec['ece'])} (of keep_freq: "
                      f"{_f(sec['ece_of_keep_freq'])}); confident (>= 0.9) wrong: "
                      + (", ".join(f"{w['name']} {w['effect']} {w['confidence']:.2f}" for w in sec["confident_wrong"])
                         or "none"), "", "| confidence | n | mean confidence | accuracy |", "|---|---|---|---|"]
        lines += [f"| {b['bin']} | {b['n']} | {b['mean_confidence']:.2f} | {b['accuracy']:.2f} |"
                  for b in sec["calibration"]]
    return "\n".join(lines) + "\n"


def print_summary(s: dict, generator: str, out) -> None:
    print(markdown(s, generator), file=out)
