"""Fuzz targets: for each reader, the seed corpus, how one input is made from (rng, corpus) and how it is run.

A target's ``make(rng, corpus)`` returns an ``Input`` (files to write, the mutation recipe); ``run(path)`` calls
the library entry point a user's command would call. Seeds come from ../shared/logs (real logs; read, never
copied into the repository) and from px4mix's own files (bundled logs, scenarios, presets, an export).
"""

from __future__ import annotations

import json
import random
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tools.fuzz import mutate as M

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "logs"
NL = b"\n"


@dataclass
class Input:
    files: dict[str, bytes]  # relative name -> content; ``main`` names the one passed to ``run``
    main: str
    recipe: list[str] = field(default_factory=list)
    # the same input before its damage mutations (after the cut): how much of it a damaged copy still yields is
    # the silent-loss check (tools/fuzz/worker.py); None where no undamaged counterpart exists
    clean: dict[str, bytes] | None = None

    @property
    def size(self) -> int:
        return sum(len(b) for b in self.files.values())


@dataclass(frozen=True)
class Target:
    name: str
    make: Callable[[random.Random, dict], Input]
    run: Callable[[Path], object]
    weight: float  # share of the campaign's inputs
    corpus: Callable[[Path], dict]


def _read(p: Path) -> bytes:
    return p.read_bytes()


def _mutate(rng, data: bytes, structured: tuple, recipe: list[str], p_struct: float = 0.6, n_max: int = 3) -> bytes:
    for _ in range(rng.choice((1, 1, 1, 2, n_max))):
        fn = rng.choice(structured) if structured and rng.random() < p_struct else M.byte_damage
        data, how = fn(rng, data)
        recipe.append(f"{fn.__name__}: {how}")
    return data


# --- binary logs ------------------------------------------------------------------------------------------------

def _ulog_corpus(_work: Path) -> dict:
    files = sorted((SHARED / "px4").glob("*.ulg")) + [ROOT / "logs" / "sim_hover.ulg"]
    return {"seeds": {p.name: _read(p) for p in files if p.is_file()}}


def _prefix_at_message(rng, data: bytes, max_bytes: int) -> tuple[bytes, int]:
    """A cut at a message boundary within the first ``max_bytes`` (definitions kept), so most inputs stay small."""
    msgs = M.ulog_messages(data[:max_bytes], 60000)
    ends = [o for o, s, t in msgs if o > 2000]
    if not ends:
        return data, len(data)
    at = rng.choice(ends)
    return data[:at], at


def _make_ulog(rng, corpus) -> Input:
    name = rng.choice(sorted(corpus["seeds"]))
    data = corpus["seeds"][name]
    recipe = [f"seed {name}"]
    if rng.random() < 0.94:  # mostly cuts (definitions + some data): quick; full real logs judge memory and time
        data, at = _prefix_at_message(rng, data, rng.choice((30_000, 60_000, 100_000, 250_000)))
        recipe.append(f"prefix {at} bytes (message boundary)")
    clean = data
    data = _mutate(rng, data, M.ULOG_MUTATORS, recipe, p_struct=0.7)
    return Input({"in.ulg": data}, "in.ulg", recipe, {"in.ulg": clean})


def _run_log(path: Path, **kw):
    from px4mix.logs import read_log

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_log(path, **kw)


def _tlog_corpus(_work: Path) -> dict:
    seeds = {"capture.mav2.battery_status.tlog": _read(SHARED / "mavlink" / "capture.mav2.battery_status.tlog"),
             "sim_hover.tlog": _read(ROOT / "logs" / "sim_hover.tlog")}
    return {"seeds": seeds}


def _make_tlog(rng, corpus) -> Input:
    name = rng.choice(sorted(corpus["seeds"]))
    data = corpus["seeds"][name]
    recipe = [f"seed {name}"]
    if len(data) > 100_000 and rng.random() < 0.95:
        recs = M.tlog_records(data[: rng.choice((200_000, len(data)))])
        a = rng.randrange(len(recs))
        b = min(len(recs), a + rng.choice((10, 50, 200, 1000)))
        start, end = recs[a][0], recs[b - 1][0] + recs[b - 1][1]
        data = data[start:end]
        recipe.append(f"records {a}..{b} (bytes {start}..{end})")
    clean = data
    data = _mutate(rng, data, M.TLOG_MUTATORS, recipe)
    return Input({"in.tlog": data}, "in.tlog", recipe, {"in.tlog": clean})


def _dataflash_corpus(_work: Path) -> dict:
    return {"seeds": {"log171.bin": _read(SHARED / "ardupilot" / "log171.bin"),
                      "test.BIN": _read(SHARED / "mavlink" / "test.BIN")}}


def _make_dataflash(rng, corpus) -> Input:
    name = rng.choice(sorted(corpus["seeds"]))
    data = corpus["seeds"][name]
    recipe = [f"seed {name}"]
    if len(data) > 200_000 and rng.random() < 0.95:
        at = rng.choice((20_000, 40_000, 80_000, 300_000))
        data = data[:at]
        recipe.append(f"prefix {at} bytes")
    clean = data
    data = _mutate(rng, data, M.DATAFLASH_MUTATORS, recipe)
    return Input({"in.bin": data}, "in.bin", recipe, {"in.bin": clean})


# --- text tables ------------------------------------------------------------------------------------------------

def _acsl_corpus(_work: Path) -> dict:
    from px4mix.logs.csv.reader import MAPPINGS_DIR

    return {"log": _read(SHARED / "acsl" / "log_20240613_115633.log"),
            "mapping": tomllib.loads((MAPPINGS_DIR / "acsl.toml").read_text())}


def _make_csv_mapped(rng, corpus) -> Input:
    recipe = ["seed acsl/log_20240613_115633.log"]
    data = M.csv_lines(rng, corpus["log"], keep=rng.choice((30, 200, 1500)))
    recipe.append(f"line window ({data.count(NL) + 1} lines)")
    files, clean = {}, None
    if rng.random() < 0.25:
        doc, how = M.doc_mutation(rng, corpus["mapping"])
        files["map.toml"] = M.to_toml(doc).encode()
        recipe.append(f"mapping: {how}")
    else:
        clean = {"in.log": data}
        data = _mutate(rng, data, (M.csv_quoting, M.text_damage), recipe, p_struct=0.8)
    files["in.log"] = data
    return Input(files, "in.log", recipe, clean)


def _run_csv_mapped(path: Path):
    mp = path.parent / "map.toml"
    return _run_log(path, mapping=mp if mp.exists() else "acsl")


def _canonical_corpus(work: Path) -> dict:
    out = work / "sim_hover.csv"
    if not out.exists():
        from px4mix.logs import read_log
        from px4mix.logs.convert import convert_log

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            convert_log(read_log(ROOT / "logs" / "sim_hover.ulg"), out, to="csv", rate_hz=50.0)
    return {"csv": out.read_bytes()}


def _make_csv(rng, corpus) -> Input:
    recipe = ["seed sim_hover.ulg -> canonical CSV at 50 Hz"]
    data = M.csv_lines(rng, corpus["csv"], keep=rng.choice((20, 200, 1000)))
    clean = data
    data = _mutate(rng, data, (M.csv_quoting, M.text_damage), recipe, p_struct=0.8)
    return Input({"in.csv": data}, "in.csv", recipe, {"in.csv": clean})


# --- vehicle, params, scenario ---------------------------------------------------------------------------------

def _vehicle_corpus(_work: Path) -> dict:
    from px4mix import vehicle as V

    params = {name: make() for name, (make, _extra) in V.PRESETS.items()}
    heads = {}
    for p in sorted((SHARED / "px4").glob("*.ulg"))[:4]:
        data = _read(p)
        msgs = M.ulog_messages(data, 200000)
        defs_end = next((o for o, s, t in msgs if t in b"ADL"), len(data))
        heads[p.name] = data[: min(len(data), defs_end + 20000)]
    return {"params": params, "ulog_heads": heads}


def _qgc_text(params: dict) -> bytes:
    lines = ["# Vehicle-Id Component-Id Name Value Type"]
    lines += [f"1\t1\t{k}\t{v!r}\t9" for k, v in sorted(params.items())]
    return ("\n".join(lines) + "\n").encode()


def _make_vehicle(rng, corpus) -> Input:
    kind = rng.random()
    name = rng.choice(sorted(corpus["params"]))
    recipe = []
    if kind < 0.5:
        doc = {"name": "fuzz", "preset": name, "params": dict(corpus["params"][name]), "extra": {"rotor_radius_m": 0.12}}
        if rng.random() < 0.5:
            del doc["preset"]
        for _ in range(rng.choice((1, 1, 2, 4))):
            doc, how = M.doc_mutation(rng, doc)
            recipe.append(how)
        data = M.to_toml(doc).encode()
        if rng.random() < 0.2:
            data, how = M.text_damage(rng, data)
            recipe.append(how)
        return Input({"v.toml": data}, "v.toml", [f"vehicle TOML from preset {name}"] + recipe)
    if kind < 0.8:
        data = _qgc_text(corpus["params"][name])
        for _ in range(rng.choice((1, 2, 5))):
            data, how = M.params_lines(rng, data) if rng.random() < 0.8 else M.byte_damage(rng, data)
            recipe.append(how)
        return Input({"v.params": data}, "v.params", [f".params from preset {name}"] + recipe)
    hname = rng.choice(sorted(corpus["ulog_heads"]))
    data = _mutate(rng, corpus["ulog_heads"][hname], (M.ulog_info_or_param, M.ulog_format_definition), recipe, 0.8)
    return Input({"v.ulg": data}, "v.ulg", [f"ULog definitions of {hname}"] + recipe)


def _run_vehicle(path: Path):
    from px4mix.vehicle import load_vehicle

    return load_vehicle(path)


def _scenario_corpus(_work: Path) -> dict:
    d = ROOT / "px4mix" / "data" / "scenarios"
    return {"docs": {p.stem: tomllib.loads(p.read_text()) for p in sorted(d.glob("*.toml"))}}


def _make_scenario(rng, corpus) -> Input:
    name = rng.choice(sorted(corpus["docs"]))
    doc = corpus["docs"][name]
    recipe = [f"scenario {name}"]
    for _ in range(rng.choice((1, 1, 2, 3))):
        doc, how = M.doc_mutation(rng, doc)
        recipe.append(how)
    data = M.to_toml(doc).encode()
    if rng.random() < 0.15:
        data, how = M.text_damage(rng, data)
        recipe.append(how)
    return Input({"s.toml": data}, "s.toml", recipe)


def _run_scenario(path: Path):
    from px4mix.sim.scenario import compile_mission, load_scenario

    sc = load_scenario(path)
    return compile_mission(sc, 1.0 / sc.physics.controller_rate_hz)


# --- export directories (verify) --------------------------------------------------------------------------------

def _export_corpus(work: Path) -> dict:
    d = work / "export_seed"
    if not (d / "e" / "export.json").exists():
        from px4mix.export import export_model
        from px4mix.export.examples import paper_nn_artifact, sample_inputs
        from px4mix.models.artifact import save_artifact

        save_artifact(d / "m", paper_nn_artifact())
        export_model(d / "m", d / "e", calibration=sample_inputs(6000, 1), onnx=False)
    files = {str(p.relative_to(d / "e")): p.read_bytes() for p in sorted((d / "e").rglob("*")) if p.is_file()}
    return {"files": files}


def _make_export(rng, corpus) -> Input:
    import hashlib

    files = dict(corpus["files"])
    meta = json.loads(files["export.json"])
    recipe = []
    if rng.random() < 0.6:
        for _ in range(rng.choice((1, 1, 2, 3))):
            meta, how = M.doc_mutation(rng, meta)
            recipe.append(f"export.json: {how}")
        files["export.json"] = json.dumps(meta, allow_nan=True).encode()
        if rng.random() < 0.1:
            files["export.json"], how = M.text_damage(rng, files["export.json"])
            recipe.append(f"export.json text: {how}")
    else:
        name = rng.choice(sorted(k for k in files if k != "export.json"))
        files[name], how = M.byte_damage(rng, files[name])
        recipe.append(f"{name}: {how}")
        if name in meta.get("files", {}) and rng.random() < 0.7:  # keep the hash valid: hostile content gets in
            meta["files"][name] = hashlib.sha256(files[name]).hexdigest()
            files["export.json"] = json.dumps(meta).encode()
            recipe.append(f"{name}: hash updated")
        if rng.random() < 0.1:
            del files[name]
            recipe.append(f"{name}: removed")
    return Input(files, ".", recipe)


def _run_export(path: Path):
    """What `px4mix verify` reads and checks, with small vector counts (the full build only for some inputs)."""
    from px4mix.export.verify import VerifyOptions, load_checked_export, verify, verify_accuracy

    exp = load_checked_export(path)
    acc = verify_accuracy(exp)
    if (path / ".full").exists():
        return verify(path, VerifyOptions(n_vectors=2000, sanitizer_vectors=200, targets=()))
    return acc


def _make_export_full(rng, corpus) -> Input:
    inp = _make_export(rng, corpus)
    inp.files[".full"] = b""
    return inp


TARGETS = {t.name: t for t in (
    Target("ulog", _make_ulog, _run_log, 0.30, _ulog_corpus),
    Target("tlog", _make_tlog, _run_log, 0.12, _tlog_corpus),
    Target("dataflash", _make_dataflash, _run_log, 0.12, _dataflash_corpus),
    Target("csv_mapped", _make_csv_mapped, _run_csv_mapped, 0.08, _acsl_corpus),
    Target("csv", _make_csv, _run_log, 0.08, _canonical_corpus),
    Target("vehicle", _make_vehicle, _run_vehicle, 0.12, _vehicle_corpus),
    Target("scenario", _make_scenario, _run_scenario, 0.10, _scenario_corpus),
    Target("export", _make_export, _run_export, 0.075, _export_corpus),
    Target("export_build", _make_export_full, _run_export, 0.005, _export_corpus),
)}
