"""C harnesses around an exported kernel: a host batch library (ctypes) / stdin-stdout binary, and the bare-metal
link script for running the Cortex-M build under unicorn. Test scaffolding only; never part of the export."""

from __future__ import annotations

HOST_HARNESS = r"""/* px4mix verification harness (host): batch entry points for ctypes and a stdin/stdout driver. */
#include "@P@.h"

void @P@_batch_mix(const int16_t *u_q, const int16_t *x_q, int16_t *cmd_q, int32_t n)
{
    int32_t i;
    for (i = 0; i < n; ++i)
        @P@_mix(u_q + 4 * i, @NX@ ? x_q + (int32_t)@NX@ * i : 0, cmd_q + (int32_t)@NM@ * i);
}

#if @NN@
/* one state, many motor-input codes for motor m (its own state accumulators when the model has per-motor
   inputs): the exhaustive motor-input sweep */
void @P@_batch_motor(const int16_t *x_q, const int16_t *o_q, int16_t *cmd_q, int32_t n, int32_t m)
{
    int32_t s_acc[@NS@];
    int32_t i;
    @P@_state_term(x_q, s_acc);
    for (i = 0; i < n; ++i) cmd_q[i] = @P@_motor(s_acc + @STRIDE@ * m, o_q[i]);
}
#endif

#if @QUANT@
#include "@P@_quant.h"
/* physical float inputs -> codes through the exported float helper (<prefix>_quant.h), as the PX4 module feeds the
   kernel: verify checks them against the Python quantiser, also far outside the saturation range */
void @P@_batch_quantize(const float *u, const float *x, int16_t *u_q, int16_t *x_q, int32_t n)
{
    int32_t i;
    for (i = 0; i < n; ++i) {
        @P@_quantize_u(u + 4 * i, u_q + 4 * i);
        if (@NX@) @P@_quantize_x(x + (int32_t)@NX@ * i, x_q + (int32_t)@NX@ * i);
    }
}
#endif

#ifdef HARNESS_MAIN
#include <stdio.h>
/* records on stdin: int16 u[4], x[NX]; stdout: int16 cmd[NM] per record */
int main(void)
{
    int16_t in[4 + @NX@ + 1], out[@NM@];
    while (fread(in, sizeof(int16_t), 4 + @NX@, stdin) == (size_t)(4 + @NX@)) {
        @P@_mix(in, in + 4, out);
        if (fwrite(out, sizeof(int16_t), @NM@, stdout) != (size_t)@NM@) return 2;
    }
    return 0;
}
#endif
"""

ARM_LINK_SCRIPT = """/* bare-metal layout for the unicorn run: code + const tables in flash, stack in RAM */
MEMORY
{
  FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1M
  RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 256K
}
SECTIONS
{
  .text : { *(.text*) *(.rodata*) } > FLASH
  .data : { *(.data*) } > RAM AT > FLASH
  .bss : { *(.bss*) *(COMMON) } > RAM
  /DISCARD/ : { *(.ARM.exidx*) *(.comment) }
}
"""

# float32 version of the same network (state term shared too), for the cost comparison on the M4 FPU
FLOAT_KERNEL = r"""/* float32 reference kernel of the same network, for instruction-count comparison only */
#include <stdint.h>
@TABLES@
void @P@_float_mix(const float *u, const float *x, float *cmd)
{
    float s[@H1@], o[@NM@], h[@H1@];
    int i, j, k;
    for (k = 0; k < @H1@; ++k) {
        float a = fb1[k];
        for (j = 0; j < @NX@; ++j) a += fw1x[k][j] * x[j];
        s[k] = a;
    }
    for (i = 0; i < @NM@; ++i) {
        float a = fab[i];
        for (j = 0; j < 4; ++j) a += faw[i][j] * u[j];
        o[i] = a;
    }
    for (i = 0; i < @NM@; ++i) {
        float y = fb2;
        for (k = 0; k < @H1@; ++k) {
            float a = s[k] + fw1o[k] * o[i];
            h[k] = a > 0.0f ? a : 0.0f;
        }
        for (k = 0; k < @H1@; ++k) y += fw2[k] * h[k];
        cmd[i] = y < @LO@ ? @LO@ : y > @HI@ ? @HI@ : y;
    }
}
"""


def host_harness(prefix: str, n_x: int, n_motors: int, nn: bool, h1: int, per_motor_state: bool = False,
                 quant: bool = False) -> str:
    """``quant``: also the float -> code entry point (needs <prefix>_quant.h in the include path)."""
    ns = max(h1, 1) * (n_motors if per_motor_state else 1)
    return (HOST_HARNESS.replace("@QUANT@", "1" if quant else "0").replace("@P@", prefix).replace("@NX@", str(n_x)).replace("@NM@", str(n_motors))
            .replace("@NN@", "1" if nn else "0").replace("@H1@", str(max(h1, 1))).replace("@NS@", str(ns))
            .replace("@STRIDE@", str(max(h1, 1) if per_motor_state else 0)))
