"""px4mix: learned motor mixers for PX4 multicopters, from flight logs to firmware and back to the simulator."""

__version__ = "0.1.0"
