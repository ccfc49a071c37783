"""`<prefix>_px4.h`: what the PX4 module (firmware_export/px4_module) needs besides the kernel.

- the model's features as ids of a fixed catalog (``FEATURE_IDS``; the module's C++ computes each from uORB topics
  exactly as ``px4mix.features`` does from a MixerState),
- the 4 x 6 matrix from PX4's normalised setpoints [torque_sp xyz, thrust_sp xyz] to the physical wrench
  [F_z N, M_x, M_y, M_z N m] the model takes (``px4mix.dynamics.wrench.setpoint_wrench``, linear in the setpoints),
  valid only when the export was given the vehicle description.
"""

from __future__ import annotations

import numpy as np

from px4mix.export.cgen import _fmt_f, banner
from px4mix.export.quantize import QuantPlan
from px4mix.features import FEATURES

FEATURE_IDS = {name: i for i, name in enumerate(FEATURES)}  # stable: append new features at the end only


def setpoint_to_wrench_matrix(vehicle) -> np.ndarray:
    """(4, 6) S with wrench = S @ [torque_sp xyz, thrust_sp xyz] (setpoint_wrench is linear)."""
    from px4mix.dynamics.wrench import setpoint_wrench

    eye = np.eye(6)
    return setpoint_wrench(eye[:, 3:], eye[:, :3], vehicle).T


def feature_catalog_header() -> str:
    lines = ["/* px4mix feature catalog: ids shared by every export (px4mix.export.px4gen.FEATURE_IDS). */",
             "#ifndef PX4MIX_FEATURE_IDS_H", "#define PX4MIX_FEATURE_IDS_H"]
    for name, i in FEATURE_IDS.items():
        lines.append(f"#define PX4MIX_FEATURE_{name.upper()} {i}  /* {FEATURES[name][0]} */")
    lines += [f"#define PX4MIX_FEATURE_COUNT {len(FEATURE_IDS)}", "#endif", ""]
    return "\n".join(lines)


def generate_px4_header(plan: QuantPlan, prefix: str, features: list[str], S: np.ndarray | None,
                        vehicle_name: str | None) -> str:
    P = prefix.upper()
    h = banner(plan, prefix, f"{prefix}_px4.h: feature ids and setpoint -> wrench matrix for the PX4 module")
    h += f"#ifndef {P}_PX4_H\n#define {P}_PX4_H\n\n" + feature_catalog_header()
    ids = ", ".join(f"PX4MIX_FEATURE_{f.upper()}" for f in features) or "0"
    h += f"\n/* the model's features, in kernel input order */\n#define {P}_FEATURE_IDS {{{ids}}}\n"
    valid = S is not None
    S = np.zeros((4, 6)) if S is None else np.where(np.abs(S) < 1e-9 * np.abs(S).max(), 0.0, S)  # pinv round-off
    rows = ", \\\n    ".join("{" + ", ".join(_fmt_f(v) for v in row) + "}" for row in S)
    h += (f"\n/* wrench [F_z N, M_x, M_y, M_z N m] = S @ [torque_sp x, y, z, thrust_sp x, y, z] (normalised PX4 "
          f"setpoints)\n * vehicle: {vehicle_name or 'none given at export: the module refuses to run'} */\n"
          f"#define {P}_SETPOINT_TO_WRENCH_VALID {1 if valid else 0}\n"
          f"#define {P}_SETPOINT_TO_WRENCH {{ \\\n    {rows} \\\n}}\n\n#endif\n")
    return h
