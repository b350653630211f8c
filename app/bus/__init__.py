"""The server's side of the robot bridge over Zenoh: session (opening, retrying), subscriber,
publisher, event_relay (live events shared by instances) and bridge (the lifespan's wiring).

The wire contract itself (keys, payload schemas, session configuration) is the
:mod:`hcbench_wire` package, shared with robots and documented in `docs/robot-integration.md`.
"""
