"""``groundstation``: the ground station's command line.

    groundstation link --connect DEV[,BAUD] [--tlog FILE] [--key FILE] [--params]
                       [--set NAME=VALUE ...] [--mode NAME] [--duration S]
        Open the MAVLink link to a vehicle (real APM or ``firmware-sim``),
        request the telemetry streams the flow pipeline needs, and print the
        vehicle's state and the link statistics once a second.

    groundstation figure thesis-sim2 [--out DIR] [--k 15] [--w-star 0.2] [--h0 1.5]
        Thesis simulation 2 (figures 5.5-5.7): the landing law on ideal flow
        over a still, a sinusoidal and a sum-of-sines platform, as PNG files.

    groundstation calibrate mag  (--connect DEV[,BAUD] | --csv FILE) [--hard-iron] [--out FILE.toml]
                                 [--plot FILE.png] [--send] ...
    groundstation calibrate rc   --connect DEV[,BAUD] [--duration S] [--out FILE.toml] [--send]
    groundstation calibrate camera --video SRC --pattern 9x6 --square 0.025 --out FILE.toml
                                   --picture FILE.png
    groundstation identify thrust --tlog FILE [--vehicle vehicle.toml] [--mass KG]
    groundstation identify torque (--sample Q,W ... | --csv FILE) [--rotors 4] [--pwm]
        Calibration (thesis 3.2) and model identification (4.4); see
        ``groundstation.calibrate.commands`` for the details of each.

    groundstation run --connect DEV[,BAUD] --video SRC [--config FILE] [--mission hover|land]
                      [--rerun spawn|connect[:ADDR]|save:PATH.rrd] [--key FILE] [--tlog FILE]
                      [--camera FILE] [--vehicle FILE] [--capture-latency-ms MS]
                      [--max-time S] [--timeout S] [--json]
        Fly the mission on hardware (or on firmware-sim's port and video):
        keys h hold, l land, a abort, d disarm, q quit; see ``groundstation.run``.

    groundstation sweep SWEEP.toml --out DIR [--scheduler ADDRESS] [--workers N] [--retry-failed]
    groundstation sweep --replay DIR/missions/ID [--json]
        Many lockstep SITL missions on Dask, each in a world perturbed from its seed
        (vehicle, sensors, radio, video, deck, start pose, camera); one Parquet row each,
        resumable; a report (DIR/report.html).  See ``groundstation.sweep``.

    groundstation tune TUNE.toml --out DIR [--trials N] [--scheduler ADDRESS] [--workers N]
        Optuna searches the flow-law gains, each trial a sweep of the tune file's missions;
        the study resumes; the best gains (DIR/tuned_gains.toml) are judged against the
        defaults on held-out seeds (DIR/report.html).  See ``groundstation.tune``.

The flow pipeline and the mission (``groundstation run`` / ``groundstation
sitl``) come with issues 4 and 5.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time


def cmd_link(args) -> int:
    from flightmath.mavlink_codec import read_key_file
    from flightmath.quaternion import to_euler
    from .link.client import VehicleClient
    key = read_key_file(args.key) if args.key else None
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
    from .figures import thesis_sim2
    results = thesis_sim2.main(Path(args.out), k=args.k, w_star=args.w_star, h0=args.h0,
                               seed=args.seed)
    for r in results:
        print(json.dumps(r))
    return 0


def cmd_sitl(args) -> int:
    from . import sitl
    return sitl.main(args)


def cmd_run(args) -> int:
    from . import run
    return run.main(args)


def cmd_sweep(args) -> int:
    from .sweep import run
    return run.main(args)


def cmd_tune(args) -> int:
    from .tune import run
    return run.main(args)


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
    sitl.add_argument("--scenario", default="land_static",
                      help="a scenario folder (world.toml + mission.toml) or the name of a "
                           "built-in one (hover_static, land_static, land_sine, "
                           "land_sum_of_sines, land_moving_deck); default land_static")
    sitl.add_argument("--seed", type=int, default=0)
    sitl.add_argument("--scene", default=None, metavar="FILE",
                      help="scene TOML (floor/deck textures, camera effects) instead of the "
                           "scenario's own scene.toml")
    sitl.add_argument("--json", action="store_true", help="print one JSON summary line")
    sitl.add_argument("--max-time", type=float, default=120.0,
                      help="wall-clock limit (s); in lockstep also the simulated-time limit")
    sitl.add_argument("--gains", default=None, metavar="FILE",
                      help="flow-law gains TOML (groundstation.control.flow_control.FlowGains), "
                           "e.g. configs/gains_thesis.toml")
    sitl.add_argument("--rerun", default=None, metavar="spawn|connect[:ADDR]|save:PATH.rrd",
                      help="live telemetry to Rerun (viewer, running viewer, or a recording)")
    sitl.add_argument("--lockstep", action="store_true",
                      help="the emulator steps with the ground station: repeatable, as fast as "
                           "the machine allows")
    sitl.add_argument("--forward", default=None, metavar="udp:HOST:PORT",
                      help="relay the vehicle's MAVLink to another ground station (MAVProxy "
                           "--master udpin:HOST:PORT) and its commands back, checked")
    sitl.add_argument("--record", default=None, metavar="DIR",
                      help="record the flight into a new folder: frames (lossless), tlog, "
                           "per-frame table (groundstation.record); replay/report read it")
    sitl.set_defaults(func=cmd_sitl)
    _add_run_parser(sub)
    _add_sweep_parser(sub)
    _add_recording_parsers(sub)
    _add_calibrate_parsers(sub)
    return parser


def _add_run_parser(sub) -> None:
    import flowland_configs
    configs = flowland_configs.DIR
    run = sub.add_parser("run", help="fly the mission on hardware (serial radio + video)",
                         description="Fly the mission: take off, hover on flow, land (or hover "
                                     "until told).  Keys (stdin): h hold, l land, a abort (the "
                                     "vehicle's LAND mode), d disarm, q quit; Ctrl-C aborts, "
                                     "twice exits.  Exit 0: mission done, 1: aborted or "
                                     "stopped early, 2: error.")
    run.add_argument("--connect", required=True, metavar="DEV[,BAUD]",
                     help="serial device (default 57600 baud), tcp:HOST:PORT or udp:HOST:PORT")
    run.add_argument("--video", required=True, metavar="SRC",
                     help="capture device (0, usb:0, /dev/video0), video file, image folder or "
                          "sitl:HOST:PORT")
    run.add_argument("--config", default=str(configs / "groundstation.toml"), metavar="FILE",
                     help="ground-station TOML: [mission] and [gains] tables "
                          "(default configs/groundstation.toml)")
    run.add_argument("--mission", choices=["hover", "land"], default=None,
                     help="overrides the config's mission.mission")
    run.add_argument("--camera", default=str(configs / "camera.toml"), metavar="FILE",
                     help="camera intrinsics (default configs/camera.toml)")
    run.add_argument("--vehicle", default=str(configs / "vehicle.toml"), metavar="FILE",
                     help="airframe and rotors (default configs/vehicle.toml)")
    run.add_argument("--rerun", default=None, metavar="spawn|connect[:ADDR]|save:PATH.rrd",
                     help="live telemetry to Rerun (viewer, running viewer, or a recording)")
    run.add_argument("--key", default=None, metavar="FILE", help="MAVLink 2 signing key file")
    run.add_argument("--tlog", default=None, metavar="FILE",
                     help="record every packet (MAVProxy .tlog format)")
    run.add_argument("--forward", default=None, metavar="udp:HOST:PORT",
                     help="relay the vehicle's MAVLink to another ground station (MAVProxy "
                          "--master udpin:HOST:PORT) and its commands back, checked")
    run.add_argument("--record", default=None, metavar="DIR",
                     help="record the flight into a new folder: frames (lossless), tlog, "
                          "per-frame table (groundstation.record); replay/report read it")
    run.add_argument("--capture-latency-ms", type=float, default=0.0, metavar="MS",
                     help="USB capture: exposure to grab delay subtracted from frame times")
    run.add_argument("--max-time", type=float, default=None, metavar="S",
                     help="wall-clock limit of the flight; at it the vehicle is put in LAND mode")
    run.add_argument("--timeout", type=float, default=5.0, metavar="S",
                     help="seconds to wait for a heartbeat (default 5)")
    run.add_argument("--json", action="store_true", help="print one JSON summary line at the end")
    run.set_defaults(func=cmd_run)


def _add_sweep_parser(sub) -> None:
    from .sweep import run as sweep_run
    sw = sub.add_parser("sweep", help="many lockstep SITL missions with perturbed worlds, on Dask",
                        description=sweep_run.__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("sweep", nargs="?", default=None, metavar="SWEEP.toml",
                    help="the sweep file (e.g. configs/sweeps/example.toml)")
    sw.add_argument("--out", default=None, metavar="DIR",
                    help="output folder: rows, mission folders, results.parquet, report.html; "
                         "a rerun into the same folder resumes")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="an existing Dask scheduler (tcp://HOST:8786) instead of a LocalCluster")
    sw.add_argument("--workers", type=int, default=None, metavar="N",
                    help="LocalCluster worker processes (default: one per core)")
    sw.add_argument("--retry-failed", action="store_true",
                    help="resuming: fly the missions whose row failed again too")
    sw.add_argument("--no-report", action="store_true", help="no report at the end")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--replay", default=None, metavar="MISSION_DIR",
                    help="fly one mission again from its kept folder (DIR/missions/ID)")
    sw.add_argument("--json", action="store_true", help="--replay: one JSON summary line")
    sw.set_defaults(func=cmd_sweep)
    from .tune import run as tune_run
    tu = sub.add_parser("tune", help="Optuna searches the flow-law gains over sweeps, on Dask",
                        description=tune_run.__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    tu.add_argument("tune", metavar="TUNE.toml", help="the tune file (e.g. configs/tune/landing.toml)")
    tu.add_argument("--out", required=True, metavar="DIR",
                    help="output folder: the study journal, trial sweeps, tuned_gains.toml, "
                         "report.html; a rerun into the same folder resumes")
    tu.add_argument("--trials", type=int, default=None, metavar="N",
                    help="finished trials to reach (default: the tune file's tune.trials)")
    tu.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="an existing Dask scheduler instead of a LocalCluster")
    tu.add_argument("--workers", type=int, default=None, metavar="N",
                    help="LocalCluster worker processes (default: one per core)")
    tu.add_argument("--no-held-out", action="store_true",
                    help="skip the judgement on the held-out seeds")
    tu.add_argument("--no-progress", action="store_true", help="no progress bar")
    tu.set_defaults(func=cmd_tune)


def _add_recording_parsers(sub) -> None:
    from . import replay
    rp = sub.add_parser("replay", help="run the flow pipeline and the laws again on a recording",
                        description=replay.__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_arguments(rp)
    rp.set_defaults(func=replay.main)
    from . import report
    rep = sub.add_parser("report", help="a flight review page (HTML + PNG plots) of a recording",
                         description=report.__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    report.add_arguments(rep)
    rep.set_defaults(func=report.main)


def _add_calibrate_parsers(sub) -> None:
    from .calibrate import commands
    cal = sub.add_parser("calibrate", help="calibrate the magnetometer, transmitter or camera")
    cal_sub = cal.add_subparsers(dest="what", required=True)
    mag = cal_sub.add_parser("mag", help="magnetometer, model (3.1) (thesis 3.2.2)")
    commands.add_mag_arguments(mag)
    mag.set_defaults(func=commands.run_mag)
    rc = cal_sub.add_parser("rc", help="RC transmitter end points (thesis 3.2.1)")
    commands.add_rc_arguments(rc)
    rc.set_defaults(func=commands.run_rc)
    cam = cal_sub.add_parser("camera", help="camera intrinsics from a chessboard video (3.2.3)")
    try:
        from .calibrate import camera
    except ImportError as exc:   # the camera tool is optional; the others must still work
        cam.set_defaults(func=lambda _a, _e=exc: _missing(_e))
    else:
        camera.add_arguments(cam)
        cam.set_defaults(func=commands.run_camera)
    ident = sub.add_parser("identify", help="model parameters b and kappa (thesis 4.4)")
    commands.add_identify_arguments(ident.add_subparsers(dest="what", required=True))


def _missing(exc) -> int:
    print(f"groundstation: calibrate camera is not available: {exc}", file=sys.stderr)
    return 2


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
