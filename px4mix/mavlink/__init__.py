"""SITL-style MAVLink vehicle: the simulator (or any VehicleBackend) spoken to over MAVLink 2 like PX4 SITL.

Layers: transport (UDP / in-memory links) -> vehicle (parsing, PX4 answers, telemetry) -> commander (arming,
modes, failsafes) -> backend (the simulator step by step). ``server.serve`` runs the loop on a clock.
"""
