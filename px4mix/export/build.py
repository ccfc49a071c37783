"""Host builds of an exported kernel: strict compile, shared library for ctypes (cached by source hash), sanitizer
binary. Compiler failures become VerificationError with the compiler's first error lines."""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from px4mix.errors import VerificationError
from px4mix.export.exporter import ExportDir
from px4mix.export.harness import host_harness

STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
SANITIZE_FLAGS = ["-std=c99", "-O1", "-g", "-fsanitize=undefined,address", "-fno-sanitize-recover=all",
                  "-fno-omit-frame-pointer"]
CC = os.environ.get("CC", "gcc")


def run_cc(cmd: list[str], what: str) -> None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, errors="replace", timeout=300)  # quotes damaged bytes
    except FileNotFoundError:
        raise VerificationError(f"{what}: compiler '{cmd[0]}' not found") from None
    if r.returncode != 0:
        msg = " | ".join((r.stderr or r.stdout).strip().splitlines()[:6])
        raise VerificationError(f"{what} failed: {msg}")


def _harness_file(exp: ExportDir, dest: Path) -> Path:
    plan = exp.plan
    h1 = plan.layers[0].W.shape[0] if plan.kind == "nn" else 1
    path = dest / f"{exp.prefix}_harness.c"
    path.write_text(host_harness(exp.prefix, plan.n_x, plan.n_motors, plan.kind == "nn", h1,
                                 plan.kind == "nn" and plan.per_motor_state,
                                 quant=(exp.directory / f"{exp.prefix}_quant.h").is_file()))
    return path


def _source_key(exp: ExportDir, flags: list[str]) -> str:
    h = hashlib.sha256(" ".join(flags).encode())
    for f in exp.sources() + [exp.directory / f"{exp.prefix}.h", exp.directory / f"{exp.prefix}_quant.h"]:
        if f.is_file():
            h.update(f.read_bytes())
    h.update(b"harness-quant-v1")  # the harness gained the float quantiser entry point
    return h.hexdigest()[:20]


def build_cache_dir() -> Path:
    d = Path(tempfile.gettempdir()) / f"px4mix-build-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def strict_compile(exp: ExportDir, workdir: Path, extra: list[str] = ()) -> None:
    """gcc -std=c99 -Wall -Wextra -Werror -pedantic on the kernel alone (and its header from C++ too)."""
    run_cc([CC, *STRICT_FLAGS, *extra, "-c", str(exp.sources()[0]), "-o", str(workdir / "strict.o")],
           f"strict C99 compile {' '.join(extra)}".strip())
    headers = [f"{exp.prefix}.h"] + [h for h in (f"{exp.prefix}_quant.h", f"{exp.prefix}_px4.h")
                                      if (exp.directory / h).is_file()]
    includes = "".join(f'#include "{h}"\n' for h in headers)
    probe_c = workdir / "headers_c.c"
    probe_c.write_text(includes + "int main(void) { return 0; }\n")
    run_cc([CC, *STRICT_FLAGS, f"-I{exp.directory}", "-c", str(probe_c), "-o", str(workdir / "headers_c.o")],
           "headers compiled as strict C99")
    cxx = shutil.which("g++")
    if cxx:
        probe = workdir / "header_cxx.cpp"
        probe.write_text(includes + "int main() { return 0; }\n")
        run_cc([cxx, "-std=c++17", "-Wall", "-Wextra", "-Werror", f"-I{exp.directory}", "-c", str(probe), "-o",
                str(workdir / "header_cxx.o")], "headers compiled as C++")


def shared_library(exp: ExportDir, *, emulate_dsp: bool = False, cache_dir: Path | None = None) -> Path:
    """Build (once per source hash) the kernel + batch harness as a host .so."""
    flags = ["-std=c99", "-O2", "-shared", "-fPIC"]
    if emulate_dsp:
        flags.append(f"-D{exp.prefix.upper()}_EMULATE_DSP")
    key = _source_key(exp, flags)
    out_dir = (cache_dir or build_cache_dir()) / key
    lib = out_dir / f"lib{exp.prefix}.so"
    if lib.is_file():
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=out_dir))
    harness = _harness_file(exp, work)
    tmp_lib = work / lib.name
    run_cc([CC, *flags, f"-I{exp.directory}", str(exp.sources()[0]), str(harness), "-o", str(tmp_lib)],
           "host shared library build")
    os.replace(tmp_lib, lib)
    shutil.rmtree(work, ignore_errors=True)
    return lib


def sanitizer_binary(exp: ExportDir, workdir: Path) -> Path:
    harness = _harness_file(exp, workdir)
    exe = workdir / f"{exp.prefix}_san"
    run_cc([CC, *SANITIZE_FLAGS, "-DHARNESS_MAIN", f"-I{exp.directory}", str(exp.sources()[0]), str(harness),
            "-o", str(exe)], "sanitizer build (-fsanitize=undefined,address)")
    return exe


class KernelLib:
    """ctypes view of the batch entry points of a host build."""

    def __init__(self, lib_path: Path, exp: ExportDir):
        self.lib = ctypes.CDLL(str(lib_path))
        self.plan, p = exp.plan, exp.prefix
        i16p = np.ctypeslib.ndpointer(np.int16, flags="C_CONTIGUOUS")
        self._mix = getattr(self.lib, f"{p}_batch_mix")
        self._mix.argtypes = [i16p, ctypes.c_void_p, i16p, ctypes.c_int32]
        self._mix.restype = None
        self._quant = getattr(self.lib, f"{p}_batch_quantize", None)
        if self._quant is not None:
            f32p = np.ctypeslib.ndpointer(np.float32, flags="C_CONTIGUOUS")
            self._quant.argtypes = [f32p, ctypes.c_void_p, i16p, ctypes.c_void_p, ctypes.c_int32]
            self._quant.restype = None
        self._motor = None
        if self.plan.kind == "nn":
            self._motor = getattr(self.lib, f"{p}_batch_motor")
            self._motor.argtypes = [ctypes.c_void_p, i16p, i16p, ctypes.c_int32, ctypes.c_int32]
            self._motor.restype = None

    def mix(self, u_q: np.ndarray, x_q: np.ndarray | None) -> np.ndarray:
        u = np.ascontiguousarray(u_q, dtype=np.int16).reshape(-1, 4)
        n = len(u)
        out = np.empty((n, self.plan.n_motors), dtype=np.int16)
        if self.plan.n_x:
            x = np.ascontiguousarray(x_q, dtype=np.int16).reshape(n, self.plan.n_x)
            self._mix(u, x.ctypes.data, out, n)
        else:
            self._mix(u, None, out, n)
        return out

    @property
    def has_quantizer(self) -> bool:
        return self._quant is not None

    def quantize(self, u: np.ndarray, x: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Physical inputs (float32 as the PX4 module has them) -> codes through <prefix>_quant.h."""
        if self._quant is None:
            raise VerificationError("this export has no <prefix>_quant.h (exported before the float helper)")
        uf = np.ascontiguousarray(u, dtype=np.float32).reshape(-1, 4)
        n = len(uf)
        u_q = np.empty((n, 4), dtype=np.int16)
        x_q = np.empty((n, self.plan.n_x), dtype=np.int16)
        if self.plan.n_x:
            xf = np.ascontiguousarray(x, dtype=np.float32).reshape(n, self.plan.n_x)
            self._quant(uf, xf.ctypes.data, u_q, x_q.ctypes.data, n)
        else:
            self._quant(uf, None, u_q, None, n)
        return u_q, x_q

    def mix_into(self, u_q: np.ndarray, x_q: np.ndarray, out: np.ndarray) -> None:
        """One vector, caller-owned int16 buffers (no allocation; the simulator's per-step path)."""
        self._mix(u_q, x_q.ctypes.data if self.plan.n_x else None, out, 1)

    def motor_sweep(self, x_q_one: np.ndarray, o_q: np.ndarray, motor: int = 0) -> np.ndarray:
        """Motor ``motor``'s commands for one state and many motor-input codes (every motor has the same network
        unless the model has per-motor inputs)."""
        x = np.ascontiguousarray(x_q_one, dtype=np.int16).reshape(-1)
        o = np.ascontiguousarray(o_q, dtype=np.int16)
        out = np.empty(len(o), dtype=np.int16)
        self._motor(x.ctypes.data if x.size else None, o, out, len(o), int(motor))
        return out


def run_sanitized(exe: Path, u_q: np.ndarray, x_q: np.ndarray, n_motors: int) -> tuple[np.ndarray, str]:
    rec = np.concatenate([np.asarray(u_q, np.int16).reshape(len(u_q), 4),
                          np.asarray(x_q, np.int16).reshape(len(u_q), -1)], axis=1)
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
    r = subprocess.run([str(exe)], input=np.ascontiguousarray(rec).tobytes(), capture_output=True, timeout=600,
                       env=env)
    err = r.stderr.decode(errors="replace")
    if r.returncode != 0 or "runtime error" in err or "AddressSanitizer" in err:
        return np.zeros((0, n_motors), np.int16), err.strip().splitlines()[0] if err.strip() else f"exit {r.returncode}"
    return np.frombuffer(r.stdout, dtype=np.int16).reshape(-1, n_motors), ""
