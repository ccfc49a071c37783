"""Firmware export: fixed-point C (integer reference, verification, cost report) and ONNX.

Main entry points:
  export_model(model_dir, out_dir, target=..., calibration=..., prefix=...)  -> ExportInfo
  verify(export_dir, VerifyOptions(...))                                      -> report dict (report["ok"])
  CMixer(export_dir)                                                         -> px4mix.mixing.Mixer via ctypes
"""

from px4mix.export.exporter import ExportInfo, Target, export_model, load_export
from px4mix.export.quantize import QuantOptions, QuantPlan, build_plan

__all__ = ["ExportInfo", "Target", "export_model", "load_export", "QuantOptions", "QuantPlan", "build_plan"]
