"""Sim-to-real gap diagnosis (issue 7): where the nominal model misses, which unmodelled effect explains it,
and how far the gap shrinks once that effect is added.

Pipeline: ``nominal`` (model from the vehicle description, missing parameters identified from the log) ->
``residuals`` (one-step residuals and open-loop replay error) -> ``regimes`` (where) -> ``effects`` + ``select``
(which) -> ``shrink`` (how far) -> ``diagnose.diagnose_gap`` (the JSON) -> ``report`` (HTML + PNG).
"""

from px4mix.gap.diagnose import diagnose_gap

__all__ = ["diagnose_gap"]
