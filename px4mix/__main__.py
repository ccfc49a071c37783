from px4mix.cli import run

raise SystemExit(run())
