"""MAVLink telemetry logs (.tlog): record framing (framing), messages -> signals (signals), reading (reader) and
writing (writer)."""
