"""daemon: the companion-computer process — MAVLink, zenoh, config, systemd, logs, supervisor.

Holds no planning algorithm of its own; it calls `planning`.
"""
