"""ArduPilot DataFlash (.bin) logs: reading through pymavlink's index (reader) and damage the indexer leaves (damage)."""
