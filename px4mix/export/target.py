"""Cortex-M builds of an export run under unicorn: bit-exactness, instructions per control cycle, cycle estimate,
flash/RAM bytes and % CPU.

Instruction counts come from unicorn's code hook. Unicorn does not report conditional instructions an IT block
skips; the core still issues them (one cycle each), so they are added back from the disassembly. Cycles are an
ESTIMATE from the executed instruction mix with Cortex-M4 TRM timings (zero-wait-state memory, no flash wait
states or bus contention): the low end takes loads pipelined (1 cycle) and minimum branch refill, the high end
2-cycle loads and 3-cycle refills. For the dual-issue Cortex-M7 the low end halves the M4 low end. Only perf
counters on hardware give real cycles (firmware_export/README.md).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from px4mix.errors import VerificationError
from px4mix.export.build import run_cc
from px4mix.export.harness import ARM_LINK_SCRIPT
from px4mix.export.intref import int_forward

FLASH_BASE, RAM_BASE = 0x08000000, 0x20000000
FLASH_SIZE, RAM_SIZE = 1 << 20, 256 << 10
STACK_TOP = RAM_BASE + 0x20000
BUF_U, BUF_X, BUF_OUT = RAM_BASE + 0x30000, RAM_BASE + 0x30100, RAM_BASE + 0x30400
RETURN_ADDR = FLASH_BASE + 0xF0000  # mapped, never code: emulation stops when the kernel returns here
CPU_FLAGS = {"cortex-m4": ["-mcpu=cortex-m4", "-mthumb"], "cortex-m7": ["-mcpu=cortex-m7", "-mthumb"]}
FPU_FLAGS = {"cortex-m4": ["-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"], "cortex-m7": ["-mfloat-abi=hard", "-mfpu=fpv5-sp-d16"]}
OPT = "-O3"
ARM_CC = "arm-none-eabi-gcc"
_INSN = re.compile(r"^\s*([0-9a-f]+):\s+([0-9a-f]{4})(?: ([0-9a-f]{4}))?\s+([a-z][\w.]*)\s*(.*)$")
_COND = ("eq", "ne", "cs", "cc", "hs", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")


def toolchain_available() -> tuple[bool, str]:
    if shutil.which(ARM_CC) is None:
        return False, f"{ARM_CC} not found"
    try:
        import unicorn  # noqa: F401
    except ImportError:
        return False, "unicorn not installed: it is a px4mix dependency (pip install px4mix, or pip install unicorn)"
    return True, ""


@dataclass(frozen=True)
class Insn:
    size: int
    mnemonic: str
    operands: str


def disassemble(elf: Path) -> dict[int, Insn]:
    out = subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], capture_output=True, text=True, check=True).stdout
    insns = {}
    for line in out.splitlines():
        m = _INSN.match(line)
        if m and not m.group(4).startswith("."):
            insns[int(m.group(1), 16)] = Insn(4 if m.group(3) else 2, m.group(4), m.group(5))
    return insns


def _base(mn: str) -> str:
    mn = mn.split(".")[0]
    if mn.startswith("it"):
        return "it"
    for c in _COND:
        if mn.endswith(c) and len(mn) > 2 and mn[:-2] in ("b", "bx", "mov", "add", "sub", "ldr", "str", "pop", "usat",
                                                           "ssat", "movs", "adds", "subs", "lsr", "asr", "lsl", "orr"):
            return mn[:-2]
    return mn


def _nregs(ops: str) -> int:
    m = re.search(r"\{([^}]*)\}", ops)
    if not m:
        return 1
    n = 0
    for part in m.group(1).split(","):
        part = part.strip()
        if "-" in part:
            a, b = (int(re.sub(r"\D", "", x) or 0) for x in part.split("-"))
            n += b - a + 1
        elif part:
            n += 1
    return n


def cycle_bounds(insn: Insn, taken: bool) -> tuple[int, int]:
    """(lo, hi) Cortex-M4 cycles for one executed instruction (TRM table 3-1, zero wait states)."""
    b = _base(insn.mnemonic)
    if b == "it":
        return 0, 1
    if b in ("ldr", "ldrh", "ldrsh", "ldrb", "ldrsb", "str", "strh", "strb"):
        return (1, 2) if "pc" not in insn.operands.split(",")[0] else (3, 5)
    if b in ("ldrd", "strd"):
        return 2, 3
    if b in ("ldm", "ldmia", "stm", "stmia", "stmdb", "push", "pop", "vpush", "vpop", "vldmia", "vstmia"):
        n = _nregs(insn.operands)
        extra = (1, 3) if (b == "pop" and "pc" in insn.operands) else (0, 0)
        return 1 + n + extra[0], 1 + n + extra[1]
    if b in ("udiv", "sdiv"):
        return 2, 12
    if b in ("vdiv", "vsqrt"):
        return 14, 14
    if b in ("vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms"):
        return 3, 3
    if b in ("vldr", "vstr", "vmov"):
        return 1, 2
    if b in ("b", "bl", "bx", "blx", "cbz", "cbnz"):
        return (2, 4) if taken else (1, 1)
    return 1, 1


@dataclass(frozen=True)
class ArmBuild:
    elf: Path
    obj: Path
    symbols: dict[str, int]
    insns: dict[int, Insn]
    flash_bytes: int
    ram_bytes: int  # .data + .bss + deepest stack frame of the entry function
    stack_bytes: int


def _size_sections(obj: Path) -> dict[str, int]:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(obj)], capture_output=True, text=True, check=True).stdout
    sizes = Counter()
    for line in out.splitlines()[2:]:
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            name = parts[0]
            key = "text" if name.startswith((".text", ".rodata")) else "data" if name.startswith(".data") else \
                "bss" if name.startswith(".bss") else None
            if key:
                sizes[key] += int(parts[1])
    return sizes


def build_arm(sources: list[Path], include: Path, cpu: str, entry: str, workdir: Path,
              extra: list[str] = ()) -> ArmBuild:
    flags = [*CPU_FLAGS[cpu], OPT, "-std=c99", "-Wall", "-Wextra", "-Werror", "-ffreestanding", "-fstack-usage",
             *extra, f"-I{include}"]
    objs = []
    for src in sources:
        obj = workdir / f"{src.stem}.{cpu}.o"
        run_cc([ARM_CC, *flags, "-c", str(src), "-o", str(obj)], f"{cpu} compile of {src.name}")
        objs.append(obj)
    ld = workdir / "link.ld"
    ld.write_text(ARM_LINK_SCRIPT)
    elf = workdir / f"kernel.{cpu}.elf"
    run_cc([ARM_CC, *CPU_FLAGS[cpu], *extra, "-nostdlib", f"-T{ld}", f"-Wl,-e,{entry}", *map(str, objs), "-lgcc",
            "-o", str(elf)], f"{cpu} link (-nostdlib -lgcc)")
    nm = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    syms = {p[2]: int(p[0], 16) for p in (l.split() for l in nm.splitlines()) if len(p) == 3}
    sz = _size_sections(objs[0])
    stack = 0
    for su in workdir.glob(f"{sources[0].stem}.{cpu}.su"):
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 2 and parts[0].endswith(":" + entry):
                stack = int(parts[1])
    return ArmBuild(elf, objs[0], syms, disassemble(elf), sz["text"] + sz["data"], sz["data"] + sz["bss"] + stack,
                    stack)


class Emulator:
    """A bare Cortex-M in unicorn with the ELF's flash image loaded."""

    def __init__(self, b: ArmBuild, cpu: str, fpu: bool = False):
        from unicorn import UC_ARCH_ARM, UC_MODE_MCLASS, UC_MODE_THUMB, Uc, arm_const

        self.uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        self.uc.ctl_set_cpu_model(arm_const.UC_CPU_ARM_CORTEX_M4 if cpu == "cortex-m4" else arm_const.UC_CPU_ARM_CORTEX_M7)
        self.uc.mem_map(FLASH_BASE, FLASH_SIZE)
        self.uc.mem_map(RAM_BASE, RAM_SIZE)
        with tempfile.TemporaryDirectory() as d:
            binf = Path(d) / "k.bin"
            subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", "-j", ".text", str(b.elf), str(binf)], check=True)
            self.uc.mem_write(FLASH_BASE, binf.read_bytes())
        if fpu:
            self.uc.reg_write(arm_const.UC_ARM_REG_C1_C0_2, self.uc.reg_read(arm_const.UC_ARM_REG_C1_C0_2) | (0xF << 20))
            self.uc.reg_write(arm_const.UC_ARM_REG_FPEXC, 0x40000000)
        self.b, self.ac = b, arm_const
        self._hook = None

    def call(self, entry: str, args: list[int]) -> None:
        ac = self.ac
        for reg, v in zip((ac.UC_ARM_REG_R0, ac.UC_ARM_REG_R1, ac.UC_ARM_REG_R2, ac.UC_ARM_REG_R3), args):
            self.uc.reg_write(reg, v)
        self.uc.reg_write(ac.UC_ARM_REG_SP, STACK_TOP)
        self.uc.reg_write(ac.UC_ARM_REG_LR, RETURN_ADDR | 1)
        self.uc.emu_start(self.b.symbols[entry] | 1, RETURN_ADDR, timeout=2_000_000, count=2_000_000)

    def counted_call(self, entry: str, args: list[int]) -> dict:
        """Run one call with the per-instruction hook: executed counts, IT-skipped count, cycle bounds."""
        from unicorn import UC_HOOK_CODE

        insns = self.b.insns
        order = sorted(insns)
        index = {a: i for i, a in enumerate(order)}
        st = {"n": 0, "skipped": 0, "prev": None, "block": set(), "lo": 0, "hi": 0, "mix": Counter()}

        def settle(addr):
            prev = st["prev"]
            if prev is None:
                return
            ins = insns.get(prev)
            nxt = prev + (ins.size if ins else 2)
            while nxt != addr and nxt in st["block"]:  # conditional instructions the IT block skipped
                st["skipped"] += 1
                nxt += insns[nxt].size
            if ins is not None:
                lo, hi = cycle_bounds(ins, taken=nxt != addr)
                st["lo"] += lo
                st["hi"] += hi

        def hook(uc, addr, size, _):
            settle(addr)
            if addr not in st["block"]:
                st["block"] = set()
            st["n"] += 1
            st["prev"] = addr
            ins = insns.get(addr)
            if ins is not None:
                base = _base(ins.mnemonic)
                st["mix"][base] += 1
                if base == "it":
                    k = len(ins.mnemonic.split(".")[0]) - 1
                    st["block"] = set(order[index[addr] + 1: index[addr] + 1 + k])

        h = self.uc.hook_add(UC_HOOK_CODE, hook, begin=FLASH_BASE, end=FLASH_BASE + FLASH_SIZE - 1)
        try:
            self.call(entry, args)
        finally:
            self.uc.hook_del(h)
        settle(RETURN_ADDR)
        return {"executed": st["n"], "it_skipped": st["skipped"], "cycles_lo": st["lo"] + st["skipped"],
                "cycles_hi": st["hi"] + st["skipped"], "mix": st["mix"]}


def run_kernel(emu: Emulator, prefix: str, n_x: int, n_motors: int, u_q: np.ndarray, x_q: np.ndarray) -> np.ndarray:
    out = np.empty((len(u_q), n_motors), dtype=np.int64)
    for i in range(len(u_q)):
        emu.uc.mem_write(BUF_U, np.asarray(u_q[i], dtype="<i2").tobytes())
        if n_x:
            emu.uc.mem_write(BUF_X, np.asarray(x_q[i], dtype="<i2").tobytes())
        emu.call(f"{prefix}_mix", [BUF_U, BUF_X, BUF_OUT])
        out[i] = np.frombuffer(bytes(emu.uc.mem_read(BUF_OUT, 2 * n_motors)), dtype="<i2")
    return out


def verify_target(exp, cpu: str, opts) -> dict:
    ok, why = toolchain_available()
    if not ok:
        return {"available": False, "reason": why}
    from px4mix.export.verify import corner_vectors, random_vectors

    plan, prefix = exp.plan, exp.prefix
    work = Path(tempfile.mkdtemp(prefix=f"px4mix-{cpu}-"))
    try:
        b = build_arm(exp.sources(), exp.directory, cpu, f"{prefix}_mix", work)
        emu = Emulator(b, cpu)
        v = np.concatenate([corner_vectors(plan, n_random=50)[:200], random_vectors(plan, opts.target_vectors, opts.seed + 7)])
        got = run_kernel(emu, prefix, plan.n_x, plan.n_motors, v[:, :4], v[:, 4:])
        bad = int(np.any(got != int_forward(plan, v[:, :4], v[:, 4:]), axis=1).sum())
        counts = []
        emu = Emulator(b, cpu)  # fresh: unicorn only instruments blocks translated after a hook is added
        for row in random_vectors(plan, 20, opts.seed + 11):
            emu.uc.mem_write(BUF_U, np.asarray(row[:4], dtype="<i2").tobytes())
            emu.uc.mem_write(BUF_X, np.asarray(row[4:], dtype="<i2").tobytes())
            counts.append(emu.counted_call(f"{prefix}_mix", [BUF_U, BUF_X, BUF_OUT]))
    except VerificationError as e:
        return {"available": True, "bit_exact": False, "error": str(e)}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    issued = [c["executed"] + c["it_skipped"] for c in counts]
    lo = int(min(c["cycles_lo"] for c in counts))
    hi = int(max(c["cycles_hi"] for c in counts))
    if cpu == "cortex-m7":
        lo = int(np.ceil(lo / 2))
    budget = opts.cpu_mhz * 1e6 / opts.rate_hz
    return {
        "available": True, "bit_exact": bad == 0, "n_vectors": int(len(v)), "mismatches": bad,
        "instructions_per_cycle": int(max(issued)), "instructions_per_cycle_mean": float(np.mean(issued)),
        "unicorn_executed": int(max(c["executed"] for c in counts)),
        "it_skipped_added": int(max(c["it_skipped"] for c in counts)),
        "cycles_est": [lo, hi], "cycles_note": "estimate from the instruction mix (Cortex-M4 TRM timings, zero wait "
                                                "states); measure on hardware with perf counters",
        "flash_bytes": b.flash_bytes, "ram_bytes": b.ram_bytes, "stack_bytes": b.stack_bytes,
        "cpu_percent": 100.0 * hi / budget, "cpu_percent_range": [100.0 * lo / budget, 100.0 * hi / budget],
        "rate_hz": opts.rate_hz, "cpu_mhz": opts.cpu_mhz, "cflags": " ".join(CPU_FLAGS[cpu] + [OPT]),
    }
