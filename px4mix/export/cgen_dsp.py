"""The ARMv7E-M path of the nn kernel: packed int16-pair tables, SMLAD dual MACs, USAT/SSAT with shift operands.

Same arithmetic as the portable path (and ``intref``): only the instructions differ. Tables are read through an
opaque pointer (an empty asm) so the compiler loads weight pairs instead of synthesising each constant; shifts are
literals so USAT/SSAT take them as an ASR operand. The state term runs over row groups of ``GROUP`` accumulators:
one input pair feeds GROUP rows while it sits in a register, and the group's weight words arrive with one LDM
(inline asm on ARM GCC/Clang, which never merge the loads themselves; plain C loads on other compilers and in the
host emulation). Motors are evaluated two per pass so each state accumulator and weight word is loaded once.
"""

from __future__ import annotations

import numpy as np

from px4mix.export.quantize import QuantPlan

# ascending LDM list avoiding r7 (Thumb frame pointer at -O0) and r9 (platform register in some ABIs)
LDM_REGS = ("r3", "r4", "r5", "r6", "r8")
GROUP = 5  # accumulators per state-term group (measured: 5 gives the fewest M4 instructions of 4, 5, 6)


def pack_pairs(row: np.ndarray) -> list[int]:
    """int16 values -> uint32 words, element 2j in the bottom half (SMLAD/SMLABB operand order)."""
    r = np.asarray(row, dtype=np.int64)
    if len(r) % 2:
        r = np.append(r, 0)
    return [int((int(a) & 0xFFFF) | ((int(b) & 0xFFFF) << 16)) for a, b in zip(r[0::2], r[1::2])]


def _u32_table(P: str, name: str, words: list[int], dims: str) -> str:
    vals = [f"0x{w:08X}u" for w in words] or ["0u"]
    lines = [", ".join(vals[i:i + 8]) for i in range(0, len(vals), 8)]
    return f"static const uint32_t {P}_ALIGN4 {name}{dims} = {{\n    " + ",\n    ".join(lines) + "\n};\n"


def dsp_tables(plan: QuantPlan, p: str, P: str) -> str:
    l1 = plan.layers[0]
    nx, H1 = plan.n_x, l1.W.shape[0]
    c = _u32_table(P, f"{p}_alloc_wp", [w for row in plan.alloc.W for w in pack_pairs(row)], f"[{plan.n_motors * 2}]")
    words = []
    for layer in plan.layer1_motors or (l1,):  # per-motor sets one after the other (the state term walks them)
        for g0 in range(0, H1, GROUP):
            rows = range(g0, min(g0 + GROUP, H1))
            packed = [pack_pairs(layer.W[k, :nx]) for k in rows]
            for jp in range((nx + 1) // 2):
                words += [packed[i][jp] for i in range(len(rows))]
    c += f"/* layer 1 state columns, packed pairs in groups of {GROUP} rows: [motor set][group][pair][row] */\n"
    c += _u32_table(P, f"{p}_l1x_wp", words, f"[{max(len(words), 1)}]")
    c += _u32_table(P, f"{p}_l1o_wp", pack_pairs(l1.W[:, nx]), f"[{(H1 + 1) // 2}]")
    for li, layer in enumerate(plan.layers[1:], start=2):
        w = [x for row in layer.W for x in pack_pairs(row)]
        c += _u32_table(P, f"{p}_l{li}_wp", w, f"[{len(w)}]")
    return c


def dsp_state_term(plan: QuantPlan, p: str, P: str) -> str:
    """Row groups of GROUP accumulators; per input pair one LDR of x, one LDM of the group's weight words (inline
    asm on ARM GCC/Clang: GCC never merges these loads into LDM itself; plain C loads elsewhere), GROUP SMLADs."""
    l1 = plan.layers[0]
    nx, H1 = plan.n_x, l1.W.shape[0]
    c = f"    const uint32_t *w = {p}_l1x_wp;\n    const int32_t *b = {p}_l1x_b;\n    {P}_OPAQUE(w);\n    {P}_OPAQUE(b);\n"
    npair = (nx + 1) // 2
    ns = len(plan.layer1_motors) or 1  # per-motor state sets, motor after motor (the table's order)
    groups = [list(range(m * H1 + g0, m * H1 + min(g0 + GROUP, H1))) for m in range(ns) for g0 in range(0, H1, GROUP)]
    for rows in groups:
        g = len(rows)
        regs = LDM_REGS[:g]
        c += "    {\n" + "".join(f"        int32_t a{i} = b[{k}];\n" for i, k in enumerate(rows))
        for jp in range(npair):
            tail = nx % 2 and jp == npair - 1
            xv = f"(int32_t)x_q[{nx - 1}]" if tail else f"{p}_ld2(&x_q[{2 * jp}])"
            c += f"        {{\n            const {'int32_t' if tail else 'uint32_t'} xp = {xv};\n"
            c += f"#if {P}_LDM_ASM\n"
            c += "            register uint32_t " + ", ".join(f"t{i} __asm__(\"{r}\")" for i, r in enumerate(regs)) + ";\n"
            c += (f"            __asm__ volatile(\"ldmia %[p]!, {{{', '.join(regs)}}}\" : [p] \"+r\"(w), "
                  + ", ".join(f"\"=r\"(t{i})" for i in range(g)) + " : : \"memory\");\n")
            c += "#else\n" + "".join(f"            const uint32_t t{i} = w[{i}];\n" for i in range(g))
            c += f"            w += {g};\n#endif\n"
            for i in range(g):
                op = f"{P}_SMLABB(t{i}, xp, a{i})" if tail else f"{P}_SMLAD(xp, t{i}, a{i})"
                c += f"            a{i} = {op};\n"
            c += "        }\n"
        c += "".join(f"        s_acc[{k}] = a{i};\n" for i, k in enumerate(rows)) + "    }\n"
    if not nx:
        c += f"    (void)x_q;\n    (void)w;\n" + "".join(f"    s_acc[{k}] = b[{k}];\n" for k in range(ns * H1))
    return c


def dsp_motor_inputs(plan: QuantPlan, p: str, P: str) -> str:
    c = (f"    const uint32_t *w = {p}_alloc_wp;\n    const uint32_t u01 = {p}_ld2(&u_q[0]), u23 = {p}_ld2(&u_q[2]);\n"
         f"    {P}_OPAQUE(w);\n")
    for i in range(plan.n_motors):
        c += (f"    o_q[{i}] = {P}_SSAT16({P}_SMLAD(u23, w[{2 * i + 1}], {P}_SMLAD(u01, w[{2 * i}], "
              f"{p}_alloc_b[{i}])) >> {int(plan.alloc.shift[i])});\n")
    return c


def dsp_motor(plan: QuantPlan, p: str, P: str) -> str:
    l1 = plan.layers[0]
    H1 = l1.W.shape[0]
    c = f"    const uint32_t *w = {p}_l1o_wp;\n    const int32_t o = o_q;\n    {P}_OPAQUE(w);\n"
    for k in range(H1):
        mac = f"{P}_SMLABB(w[{k // 2}], o, s_acc[{k}])" if k % 2 == 0 else f"{P}_SMLATB(w[{k // 2}], o, s_acc[{k}])"
        c += f"    const uint32_t h1_{k} = {P}_USAT15U({mac} >> {int(l1.shift[k])});\n"
    width = H1
    for li, layer in enumerate(plan.layers[1:], start=2):
        pairs = [f"(h{li - 1}_{2 * kp} | (h{li - 1}_{2 * kp + 1} << 16))" if 2 * kp + 1 < width else f"h{li - 1}_{2 * kp}"
                 for kp in range((width + 1) // 2)]
        npair = len(pairs)
        c += f"    const uint32_t *v{li} = {p}_l{li}_wp;\n    {P}_OPAQUE(v{li});\n"
        c += "".join(f"    const uint32_t hp{li}_{kp} = {pp};\n" for kp, pp in enumerate(pairs))
        last = li == len(plan.layers)
        for k in range(layer.W.shape[0]):
            acc = f"{p}_l{li}_b[{k}]"
            for kp in range(npair):
                acc = f"{P}_SMLAD(hp{li}_{kp}, v{li}[{k * npair + kp}], {acc})"
            if last:
                c += f"    return {p}_clamp_out(({acc}) >> {int(layer.shift[0])});\n"
            else:
                c += f"    const uint32_t h{li}_{k} = {P}_USAT15U(({acc}) >> {int(layer.shift[k])});\n"
        width = layer.W.shape[0]
    return c


def dsp_motor_pair(plan: QuantPlan, p: str, P: str) -> str:
    """Two motors per pass (one hidden layer): each s_acc and weight word is loaded once for both motors."""
    l1, out = plan.layers
    H1 = l1.W.shape[0]
    two = plan.per_motor_state  # each motor its own state accumulators (sa, sb), else one shared s_acc
    sa, sb = ("sa", "sb") if two else ("s_acc", "s_acc")
    c = (f"    const uint32_t *w = {p}_l1o_wp;\n    const uint32_t *v = {p}_l2_wp;\n    const int32_t a = oa, b = ob;\n"
         f"    int32_t ya = {p}_l2_b[0], yb = {p}_l2_b[0];\n    {P}_OPAQUE(w);\n    {P}_OPAQUE(v);\n")
    for kp in range((H1 + 1) // 2):
        k0, k1 = 2 * kp, 2 * kp + 1
        s0a, s0b = ("s0a", "s0b") if two else ("s0", "s0")
        s1a, s1b = ("s1a", "s1b") if two else ("s1", "s1")
        c += f"    {{\n        const uint32_t wk = w[{kp}], vk = v[{kp}];\n"
        c += (f"        const int32_t s0a = {sa}[{k0}], s0b = {sb}[{k0}];\n" if two else f"        const int32_t s0 = s_acc[{k0}];\n")
        c += (f"        const uint32_t ha0 = {P}_USAT15U({P}_SMLABB(wk, a, {s0a}) >> {int(l1.shift[k0])});\n"
              f"        const uint32_t hb0 = {P}_USAT15U({P}_SMLABB(wk, b, {s0b}) >> {int(l1.shift[k0])});\n")
        if k1 < H1:
            c += (f"        const int32_t s1a = {sa}[{k1}], s1b = {sb}[{k1}];\n" if two else f"        const int32_t s1 = s_acc[{k1}];\n")
            c += (f"        const uint32_t ha1 = {P}_USAT15U({P}_SMLATB(wk, a, {s1a}) >> {int(l1.shift[k1])});\n"
                  f"        const uint32_t hb1 = {P}_USAT15U({P}_SMLATB(wk, b, {s1b}) >> {int(l1.shift[k1])});\n"
                  f"        ya = {P}_SMLAD(ha0 | (ha1 << 16), vk, ya);\n        yb = {P}_SMLAD(hb0 | (hb1 << 16), vk, yb);\n")
        else:
            c += f"        ya = {P}_SMLAD(ha0, vk, ya);\n        yb = {P}_SMLAD(hb0, vk, yb);\n"
        c += "    }\n"
    sh = int(out.shift[0])
    c += f"    *ca = {p}_clamp_out(ya >> {sh});\n    *cb = {p}_clamp_out(yb >> {sh});\n"
    return c
