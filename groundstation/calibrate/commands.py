"""``groundstation calibrate ...`` and ``groundstation identify ...``: arguments and runners.

    groundstation calibrate mag --connect DEV[,BAUD] [--samples 1000] [--timeout 180]
                                [--save mag_samples.csv] [fit options]
        Collect magnetometer readings (SCALED_IMU) while the vehicle is turned about
        all axes (``firmware-sim --tumble`` does it in SITL), save them as CSV
        ``mx,my,mz`` (gauss), then fit.
    groundstation calibrate mag --csv FILE [fit options]
        Fit saved readings.
      fit options: [--hard-iron] [--config firmware.toml] [--field-gauss F]
                   [--min-coverage 0.5] [--out firmware-calibrated.toml] [--plot FILE.png]
                   [--send --connect DEV]
        Fits (3.1) (``--hard-iron``: offsets only, K_m = I) with |m_I| from the
        config's ``mag_ref_ned_gauss``, prints the parameters, writes a copy of
        the config with ``[mag_calibration]`` replaced (``firmware-sim --firmware
        FILE`` flies it), plots figures 3.6/3.7 and with ``--send`` sets the
        vehicle's MAGCAL_* parameters.
    groundstation calibrate rc --connect DEV[,BAUD] [--duration 15] [--rest 1.0]
                               [--config firmware.toml] [--out FILE.toml] [--send]
        Record RC_CHANNELS while the pilot moves every stick to its ends and then
        releases them; write min/centre/max into ``[rc]`` (and RCn_MIN/TRIM/MAX).
    groundstation calibrate camera --video SRC --pattern 9x6 --square 0.025
                                   --out FILE.toml --picture FILE.png
        Chessboard camera calibration (thesis 3.2.3).
    groundstation identify thrust --tlog FILE [--vehicle vehicle.toml] [--mass KG]
        b from the steady hovers in a logged flight, per (4.16)-(4.17).
    groundstation identify torque (--sample Q,W ... | --csv FILE) [--rotors 4] [--pwm]
        kappa = Q / (n w^2), the corrected (4.19), from measured reactive torque
        (N m) and rotor speed (rad/s, or ESC pulse in us with ``--pwm``).

Every failure is a ``ValueError`` with the file/line or the reason; the CLI
prints it and exits with 2, and nothing is written.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

CONFIGS = Path(__file__).resolve().parent.parent.parent / "configs"
DEFAULT_FIRMWARE = CONFIGS / "firmware.toml"
DEFAULT_VEHICLE = CONFIGS / "vehicle.toml"
DEFAULT_OUT = "firmware-calibrated.toml"


# ------------------------------------------------------------------ arguments
def add_mag_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_argument_group("readings")
    src.add_argument("--connect", metavar="DEV[,BAUD]", default=None,
                     help="vehicle link: collect readings (and/or --send the result)")
    src.add_argument("--csv", type=Path, default=None, help="fit saved readings instead")
    src.add_argument("--samples", type=int, default=1000, help="readings to collect (>= 1000)")
    src.add_argument("--timeout", type=float, default=180.0, help="collection limit (s)")
    src.add_argument("--save", type=Path, default=Path("mag_samples.csv"),
                     help="where collected readings go (CSV mx,my,mz in gauss)")
    src.add_argument("--assume-raw", action="store_true",
                     help="the vehicle's SCALED_IMU is already raw (do not undo MAGCAL_*)")
    src.add_argument("--key", default=None, help="MAVLink 2 signing key file")
    fit = p.add_argument_group("fit")
    fit.add_argument("--hard-iron", action="store_true", help="fit offsets only (K_m = I)")
    fit.add_argument("--config", type=Path, default=DEFAULT_FIRMWARE,
                     help="firmware TOML: |m_I| and the base of --out (default configs/firmware.toml)")
    fit.add_argument("--field-gauss", type=float, default=None, help="|m_I| instead of the config's")
    fit.add_argument("--min-coverage", type=float, default=None,
                     help="fraction of the sphere of directions required (default 0.5)")
    fit.add_argument("--out", type=Path, default=Path(DEFAULT_OUT),
                     help=f"calibrated firmware TOML to write (default {DEFAULT_OUT})")
    fit.add_argument("--plot", type=Path, default=None, help="PNG of figures 3.6/3.7")
    fit.add_argument("--send", action="store_true", help="also set MAGCAL_* on the vehicle")


def add_rc_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", metavar="DEV[,BAUD]", required=True)
    p.add_argument("--key", default=None, help="MAVLink 2 signing key file")
    p.add_argument("--duration", type=float, default=15.0,
                   help="seconds to record (sticks to their ends, then released)")
    p.add_argument("--rest", type=float, default=1.0, help="final seconds with the sticks released")
    p.add_argument("--config", type=Path, default=DEFAULT_FIRMWARE, help="base firmware TOML")
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help="firmware TOML to write")
    p.add_argument("--send", action="store_true", help="also set RCn_MIN/TRIM/MAX on the vehicle")


def add_identify_arguments(sub) -> None:
    thrust = sub.add_parser("thrust", help="thrust constant b from a logged hover (4.17)")
    thrust.add_argument("--tlog", type=Path, required=True,
                        help=".tlog with SERVO_OUTPUT_RAW, DISTANCE_SENSOR (and ATTITUDE)")
    thrust.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE,
                        help="vehicle TOML: mass and ESC curve (4.15)")
    thrust.add_argument("--mass", type=float, default=None, help="mass (kg) instead of the TOML's")
    thrust.add_argument("--min-segment", type=float, default=2.0, help="shortest hover (s)")
    thrust.set_defaults(func=run_identify_thrust)
    torque = sub.add_parser("torque", help="reactive torque constant kappa, corrected (4.19)")
    torque.add_argument("--sample", action="append", default=[], metavar="Q,W",
                        help="measured torque (N m) and rotor speed (rad/s); repeat")
    torque.add_argument("--csv", type=Path, default=None, help="torque_n_m,omega_rad_s per line")
    torque.add_argument("--rotors", type=int, default=4, help="rotors on the stand (thesis: 4)")
    torque.add_argument("--pwm", action="store_true",
                        help="the speed column is the ESC pulse (us), converted by (4.15)")
    torque.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE,
                        help="vehicle TOML (ESC curve for --pwm)")
    torque.set_defaults(func=run_identify_torque)


# ------------------------------------------------------------------ helpers
def _open_client(args):
    from ..link.client import VehicleClient
    key = None
    if getattr(args, "key", None):
        from flightmath.mavlink_codec import key_from_file_contents
        with open(args.key, "rb") as f:
            key = key_from_file_contents(f.read(), args.key)
    client = VehicleClient(args.connect, key=key)
    try:
        client.wait_heartbeat(timeout_s=10.0)
    except TimeoutError:
        client.close()
        raise TimeoutError(f"no heartbeat on {args.connect} within 10 s") from None
    return client


def _send_params(client, params: dict[str, float]) -> None:
    for name, value in params.items():
        got = client.set_param(name, value)
        if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
            raise ValueError(f"vehicle refused {name} = {value:g} (it kept {got:g}); "
                             "see its STATUSTEXT")
        print(f"param {name} = {got:.6g}", flush=True)


def field_magnitude(config: Path, override: float | None) -> float:
    if override is not None:
        return float(override)
    from .toml_out import read_table
    ref = read_table(config, "").get("mag_ref_ned_gauss")
    if not (isinstance(ref, list) and len(ref) == 3
            and all(isinstance(v, (int, float)) and math.isfinite(v) for v in ref)):
        raise ValueError(f"{config}: mag_ref_ned_gauss: expected 3 numbers (gauss), got {ref!r}")
    return math.sqrt(sum(v * v for v in ref))


# ------------------------------------------------------------------ runners
def run_mag(args) -> int:
    from . import mag, mag_csv
    from .mag_collect import calibration_params, collect
    from .toml_out import write_config_with_table
    if args.csv is None and args.connect is None:
        raise ValueError("calibrate mag: give --connect DEV (collect) or --csv FILE (fit)")
    if args.send and args.connect is None:
        raise ValueError("calibrate mag: --send needs --connect")
    field = field_magnitude(args.config, args.field_gauss)
    min_cov = mag.MIN_COVERAGE if args.min_coverage is None else args.min_coverage
    min_samples = mag.MIN_SAMPLES
    client = None
    try:
        if args.csv is not None:
            samples = mag_csv.read_samples(args.csv)
            source = str(args.csv)
        else:
            if args.samples < min_samples:
                raise ValueError(f"--samples {args.samples}: at least {min_samples} (thesis 3.2.2)")
            client = _open_client(args)
            print("turn the vehicle slowly about all three axes, upside down too", file=sys.stderr)
            samples = collect(client, n_samples=args.samples, min_coverage=min_cov,
                              timeout_s=args.timeout, assume_raw=args.assume_raw)
            if len(samples):
                mag_csv.write_samples(args.save, samples)
                print(f"saved {len(samples)} readings to {args.save}")
            source = f"{args.connect}"
        try:
            result = mag.fit(samples, field, hard_iron=args.hard_iron, min_samples=min_samples,
                             min_coverage=min_cov)
        except mag.CalibrationError as exc:
            raise mag.CalibrationError(f"{source}: {exc}; no calibration written") from None
        print(mag.describe(result))
        cal = result.calibration
        if args.plot is not None:
            from .plots import plot_calibration
            plot_calibration(samples, cal.correct(samples), field, args.plot,
                             title=f"magnetometer calibration ({len(samples)} samples)")
            print(f"plot: {args.plot}")
        kind = "hard iron, K_m = I" if args.hard_iron else "model (3.1)"
        write_config_with_table(args.config, args.out, "mag_calibration",
                                {k: [round(float(v), 6) for v in vals]
                                 for k, vals in cal.as_table().items()},
                                comment=f"groundstation calibrate mag: {kind}, {len(samples)} samples")
        print(f"wrote {args.out} (fly it: firmware-sim --firmware {args.out})")
        if args.send:
            if client is None:
                client = _open_client(args)
            _send_params(client, calibration_params(cal))
    finally:
        if client is not None:
            client.close()
    return 0


def run_rc(args) -> int:
    from . import rc
    from .toml_out import write_config_with_table
    client = _open_client(args)
    try:
        t, ch = rc.collect(client, args.duration)
        cal = rc.calibrate(t, ch, rest_s=args.rest)
        print(rc.describe(cal))
        write_config_with_table(args.config, args.out, "rc", cal.as_table())
        print(f"wrote {args.out}")
        if args.send:
            _send_params(client, cal.params())
    finally:
        client.close()
    return 0


def run_camera(args) -> int:
    from . import camera
    return camera.main(args)


def _rotors(path: Path):
    from flightmath.params import load
    from flightmath.vehicle import Vehicle
    return load(path, Vehicle)


def run_identify_thrust(args) -> int:
    from . import identify
    vehicle = _rotors(args.vehicle)
    mass = vehicle.mass_kg if args.mass is None else args.mass
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"--mass must be a positive number of kg, got {mass!r}")
    log = identify.read_flight_log(args.tlog)
    crit = identify.HoverCriteria(min_segment_s=args.min_segment)
    res = identify.thrust_constant(log, mass, vehicle.rotors, crit, source=str(args.tlog))
    for i, s in enumerate(res.segments, 1):
        print(f"hover {i}: {s.t0_s:7.2f}-{s.t1_s:7.2f} s  mean sum w^2 {s.mean_sum_w2:9.1f} "
              f"rad^2/s^2  b = {s.b:.4e}")
    print(f"b = {res.b:.4e} N s^2/rad^2 (+- {res.std_between_segments:.1e} between "
          f"{len(res.segments)} hovers, m = {mass:g} kg)")
    return 0


def run_identify_torque(args) -> int:
    import numpy as np
    from . import identify
    q, w = [], []
    for s in args.sample:
        try:
            a, b = (float(x) for x in s.split(","))
        except ValueError:
            raise ValueError(f"--sample {s!r}: expected TORQUE,SPEED (two numbers)") from None
        q.append(a)
        w.append(b)
    if args.csv is not None:
        cq, cw = identify.read_torque_csv(args.csv)
        q += cq.tolist()
        w += cw.tolist()
    if not q:
        raise ValueError("identify torque: give --sample Q,W or --csv FILE")
    w = np.array(w, dtype=float)
    if args.pwm:
        from flightmath.vehicle import omega_from_pwm
        w = omega_from_pwm(w, _rotors(args.vehicle).rotors)        # (4.15)
    res = identify.torque_constant(q, w, rotors=args.rotors)
    for i, (qq, ww, k) in enumerate(zip(q, w, res.per_measurement), 1):
        print(f"measurement {i}: Q = {qq:.4g} N m, w = {ww:.1f} rad/s -> kappa = {k:.4e}")
    print(f"kappa = {res.kappa:.4e} N m s^2/rad^2 (+- {res.std:.1e}, {args.rotors} rotors)")
    return 0
