"""Fleet scale: many logs of many vehicles, per-vehicle trends, change tests and alerts (issue 14).

  store      FLEET_DIR/logs.parquet (one row per log) and the analysis tables beside it, written atomically
  identity   vehicle identity and start time of a log (ULog info fields, manifest overrides)
  scan       the per-log task: read, inspect, health quantities; a corrupt log fails only its own row
  health     per-log estimators: per-motor relative efficiency, thrust-to-weight, battery internal resistance
  execute    the task runner: a local process pool (default) or a Ray cluster, same results bit for bit
  trends     per-vehicle series, change test (segmented regression, Monte Carlo threshold), alerts
  analyses   fleet gap / fit / ident: the existing per-log and per-vehicle analyses over the fleet
  report     the self-contained HTML report (inline SVG plots and JS, nothing fetched)
  synthetic  a generated fleet (px4mix.sim) with known degradations, for the checks and the benchmark
"""
