"""PX4 meaning of logged data: uORB topics -> canonical signals (topics, outputs), parameters (params), and the
inverse mapping used to write PX4-style ULogs (formats, tables, ulog_writer)."""
