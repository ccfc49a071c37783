"""Sim-to-real gap diagnosis (issue 7): where the nominal model misses, which unmodelled effect explains it,
and how far the gap shrinks once that effect is added.

Pipeline: ``segments`` (what the log can give: gap_plan) -> ``nominal`` (model from the vehicle description,
missing parameters identified from the log) -> ``residuals`` (one-step residuals and open-loop replay error) ->
``regimes`` (where) -> ``effects`` + ``select`` (which) -> ``shrink`` (how far) -> ``diagnose.diagnose_gap`` (the
JSON) -> ``report`` (HTML + PNG).
"""

__all__ = ["diagnose_gap"]


def __getattr__(name: str):
    # lazy: px4mix.gap.segments (numpy only) is imported by `px4mix inspect`, which must not pull in scipy
    if name == "diagnose_gap":
        from px4mix.gap.diagnose import diagnose_gap

        return diagnose_gap
    raise AttributeError(f"module 'px4mix.gap' has no attribute {name!r}")
