"""sitl: a Python fixed-wing aircraft with an ArduPlane-like MAVLink autopilot and ground truth.

Talks to the daemon only over MAVLink; never imports `daemon`; its truth is computed from the
raw DEM and exact obstacle geometry, independently of the planner's collision code.
"""
