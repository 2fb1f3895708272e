"""``groundstation``: the ground station's command line.

    groundstation link --connect DEV[,BAUD] [--tlog FILE] [--key FILE] [--params]
                       [--set NAME=VALUE ...] [--mode NAME] [--duration S]
        Open the MAVLink link to a vehicle (real APM or ``firmware-sim``),
        request the telemetry streams the flow pipeline needs, and print the
        vehicle's state and the link statistics once a second.

    groundstation figure thesis-sim2 [--out DIR] [--k 15] [--w-star 0.2] [--h0 1.5]
        Thesis simulation 2 (figures 5.5-5.7): the landing law on ideal flow
        over a still, a sinusoidal and a sum-of-sines platform, as PNG files.

The flow pipeline and the mission (``groundstation run`` / ``groundstation
sitl``) come with issues 4 and 5.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time


def _read_key(path: str) -> bytes:
    from flightmath.mavlink_codec import key_from_file_contents
    with open(path, "rb") as f:
        return key_from_file_contents(f.read(), path)


def cmd_link(args) -> int:
    from flightmath.quaternion import to_euler
    from .link.client import VehicleClient
    key = _read_key(args.key) if args.key else None
    with VehicleClient(args.connect, key=key, tlog_path=args.tlog) as gcs:
        try:
            state = gcs.wait_heartbeat(timeout_s=args.timeout)
        except TimeoutError:
            print(f"groundstation: no heartbeat on {args.connect} within {args.timeout:g} s",
                  file=sys.stderr)
            return 2
        print(f"vehicle: type {state.mav_type}, mode {state.mode_name}, "
              f"{'armed' if state.armed else 'disarmed'}", flush=True)
        for name, result in gcs.request_streams().items():
            if result != 0:
                print(f"stream {name}: not accepted ({result})", file=sys.stderr)
        for assignment in args.set or []:
            name, _, value = assignment.partition("=")
            got = gcs.set_param(name.strip(), float(value))
            print(f"param {name.strip()} = {got:g}", flush=True)
        if args.mode:
            print(f"mode {args.mode}: result {gcs.set_mode(args.mode)}", flush=True)
        if args.params:
            for name, value in gcs.fetch_params().items():
                print(f"{name:<16} {value:g}")
        end = None if args.duration is None else time.monotonic() + args.duration
        while end is None or time.monotonic() < end:
            time.sleep(1.0)
            st, now = gcs.vehicle_state, gcs.now_s()
            att = gcs.attitude_at(now - 0.05) if gcs.timesync_synced else None
            rpy = "-" if att is None else " ".join(f"{math.degrees(a):6.1f}" for a in to_euler(att[0]))
            sonar = gcs.latest("DISTANCE_SENSOR")
            height = "-" if sonar is None else f"{sonar.current_distance / 100:.2f} m"
            print(f"{st.mode_name:<12} {'ARMED' if st.armed else 'disarmed':<8} rpy {rpy}  "
                  f"sonar {height}  {gcs.link_report().summary()}", flush=True)
    return 0


def cmd_figure(args) -> int:
    import json
    from pathlib import Path
    from .figures import thesis_sim2
    results = thesis_sim2.main(Path(args.out), k=args.k, w_star=args.w_star, h0=args.h0,
                               seed=args.seed)
    for r in results:
        print(json.dumps(r))
    return 0


def cmd_sitl(args) -> int:
    from . import sitl
    return sitl.main(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="groundstation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    link = sub.add_parser("link", help="connect to a vehicle and show its state")
    link.add_argument("--connect", required=True, metavar="DEV[,BAUD]",
                      help="serial device (default 57600 baud), tcp:HOST:PORT or udp:HOST:PORT")
    link.add_argument("--tlog", default=None, help="record every packet (MAVProxy .tlog format)")
    link.add_argument("--key", default=None, help="MAVLink 2 signing key file")
    link.add_argument("--params", action="store_true", help="fetch and print all parameters")
    link.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    link.add_argument("--mode", default=None, help="change the flight mode (e.g. GUIDED_NOGPS)")
    link.add_argument("--duration", type=float, default=None, help="seconds to run (default: forever)")
    link.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for a heartbeat")
    link.set_defaults(func=cmd_link)
    fig = sub.add_parser("figure", help="reproduce thesis figures 5.5-5.7 (landing on ideal flow)")
    fig.add_argument("name", choices=["thesis-sim2"])
    fig.add_argument("--out", default="figures", help="folder for the PNG files")
    fig.add_argument("--k", type=float, default=15.0, help="landing gain k of (4.30)")
    fig.add_argument("--w-star", type=float, default=0.2, help="desired divergence w* (1/s)")
    fig.add_argument("--h0", type=float, default=1.5, help="initial height above the deck (m)")
    fig.add_argument("--seed", type=int, default=0, help="seed of the sum-of-sines motion")
    fig.set_defaults(func=cmd_figure)
    sitl = sub.add_parser("sitl", help="fly the mission against firmware-sim in its own process")
    sitl.add_argument("--scenario", default=str(Path(__file__).resolve().parent.parent
                                                / "configs" / "scenarios" / "land_static"),
                      help="scenario folder (world.toml + mission.toml); default land_static")
    sitl.add_argument("--seed", type=int, default=0)
    sitl.add_argument("--json", action="store_true", help="print one JSON summary line")
    sitl.add_argument("--max-time", type=float, default=120.0, help="wall-clock limit (s)")
    sitl.set_defaults(func=cmd_sitl)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 0
    except (ValueError, TimeoutError, OSError) as exc:
        print(f"groundstation: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
