"""SITL-style MAVLink vehicle: the simulator (or any VehicleBackend) spoken to over MAVLink 2 like PX4 SITL.

Layers: transport (UDP / in-memory links) -> vehicle (parsing, PX4 answers, telemetry) -> commander (arming,
modes, failsafes) -> backend (the simulator step by step, px4mix.mavlink.sim_backend). ``server.serve`` runs the
loop on a clock (real time with deadline statistics, or accelerated lockstep).

    px4mix serve --vehicle quad500 --mixer c out/export      # then MAVSDK: udpin://0.0.0.0:14540
    px4mix loopback-test out/export --mission short           # PX4 mixer vs float model vs exported C

From Python: ``serve_session(SessionOptions(...))``, ``serve(backend, links, clock=...)``,
``run_loopback(export_dir, mission=..., effects=...)``.
"""
