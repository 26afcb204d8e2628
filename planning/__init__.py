"""planning: collision world, cell routes, flyable trajectories, missions and the DDRRT.

Pure library: deterministic for a given seed, no network, no MAVLink, no wall clock.
"""
