"""ULog, the format only: parsing with pyulog (reader), 'F' formats and packed records (format), writing (writer).
PX4 topic meaning lives in px4mix.logs.px4."""
