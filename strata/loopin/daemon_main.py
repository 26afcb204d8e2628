"""The daemon process of a loop-in run: `strata daemon` with the DDRRT tuned to the flown
aircraft (`python -m strata.loopin.daemon_main ...`).

`strata daemon` builds its planner with `daemon.planner_adapter.planner_for`, which gives the
DDRRT its default `DdrrtParams` (turn radius 250 m, 30 m/s) whatever the aircraft flies; on
the Jacksboro map a 100 m obstacle clearance then finds no reroute at all. This entry point
is the same daemon (`daemon.app.Daemon`, the same config file and flags, SIGTERM/SIGINT stop
it) with `DdrrtPort(params=DdrrtParams(airspeed_mps=V, turn_radius_m=R, step_s=None))`:
R = V²/(g·tan φ) of the planned mission, and the free extension (range 1 km) that
`planning.experiments` uses, about twice as fast to a decision as the V·Δt step on the
Jacksboro demo situation (0.2–0.4 s vs 0.4–1.1 s, 8 seeds). `--stock` runs exactly what
`strata daemon` runs.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="strata.loopin.daemon_main")
    p.add_argument("--config", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--log-dir", required=True)
    p.add_argument("--map", default=None)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--airspeed", type=float, default=30.0, help="m/s")
    p.add_argument("--turn-radius", type=float, default=250.0, help="m")
    p.add_argument("--stock", action="store_true", help="the stock planner_for() port")
    p.add_argument("--no-zenoh", action="store_true", help="do not open a zenoh session")
    p.add_argument("--time-scale", type=float, default=None,
                   help="daemon clock = wall clock x N (the SITL's speed-up)")
    args = p.parse_args(argv)

    from daemon import config
    from daemon.app import Daemon
    from daemon.planner_adapter import DdrrtPort, planner_for
    from planning.ddrrt import DdrrtParams
    from strata.errors import UserError

    try:
        cfg, _ = config.load(args.config)
        cfg = config.with_overrides(cfg, connect=args.connect, map_path=args.map,
                                    log_dir=args.log_dir,
                                    zenoh_enabled=False if args.no_zenoh else None,
                                    time_scale=args.time_scale)
        sta_map = None
        if cfg.map.path:
            from sta_maps.io import load

            sta_map = load(cfg.map.path)
        if sta_map is None or args.stock:
            planner = planner_for(sta_map, cfg)
        else:
            planner = DdrrtPort(
                sta_map, r_safe_m=cfg.supervisor.r_safe_m,
                obstacle_clearance_m=cfg.supervisor.obstacle_clearance_m,
                layer=cfg.map.layer if cfg.map.layer >= 0 else None,
                params=DdrrtParams(airspeed_mps=args.airspeed, turn_radius_m=args.turn_radius,
                                   step_s=None))
        daemon = Daemon(cfg, planner=planner, sta_map=sta_map)
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        return daemon.run(stop, duration_s=args.duration)
    except UserError as exc:
        print(f"strata daemon: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
