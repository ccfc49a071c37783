"""CSV and other text logs: px4mix's canonical CSV and any table through a TOML mapping (reader)."""
