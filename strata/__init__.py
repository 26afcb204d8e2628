"""Strata: the `strata` command line, tying together sta_maps, planning, sitl and daemon."""

__version__ = "0.1.0"
