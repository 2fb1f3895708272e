"""``firmware-sim replay-imu``: run an attitude observer over a logged IMU file.

    firmware-sim replay-imu --csv IN.csv --out OUT.csv [--observer conditioned|standard]
                            [--mag-ref MX,MY,MZ | --mag-ref auto] [--config firmware.toml]

Input: a CSV file whose first line names the columns.  Required columns (any
order; extra columns are ignored):

    t_s         time, s (any rate, need not be regular; strictly increasing)
    gx, gy, gz  gyro, rad/s, FRD body axes
    ax, ay, az  accelerometer specific force, m/s^2 (level and still: 0, 0, -9.81)
    mx, my, mz  magnetometer, any unit (the same as --mag-ref)

Output: ``t_s,qw,qx,qy,qz,bx,by,bz``, one row per input row: the observer's
attitude quaternion (scalar first, body -> NED) and gyro bias estimate (rad/s),
written with ``repr`` (shortest exact round trip).

Timing: the first row only initialises; row k (k >= 1) is one observer step of
``dt_k = t_k - t_{k-1}`` with row k's measurements.

Initial attitude (so the replay does not open with a large transient): over
the first second of data (``t <= t_0 + 1 s``; the vehicle is assumed roughly
still) the mean accelerometer gives the body "down" direction ``d_B = -a/|a|``
and the mean magnetometer ``m_B``.  TRIAD with gravity as the exact primary
vector and the field as the secondary one,

    body:  t1 = d_B,  t2 = unit(d_B x m_B),   t3 = t1 x t2
    NED:   r1 = e3,   r2 = unit(e3 x m_ref),  r3 = r1 x r2
    R0 = [r1 r2 r3] [t1 t2 t3]^T

sets roll and pitch from gravity alone and yaw from the field's horizontal part
relative to the reference's.  The initial bias estimate is zero.

``--mag-ref auto``: the dip (angle of the field below the horizontal) and the
magnitude come from the same first-second means, ``sin(dip) = d_B . m_B/|m_B|``,
and the reference is ``(|m| cos dip, 0, |m| sin dip)``: the declination is
taken as zero, so the output heading is measured from magnetic north.

The whole input is read and validated before anything is written; the output
goes to a temporary file in the output's directory that replaces ``--out``
only at the end, so on any error ``--out`` is neither created nor touched.
Errors name the file and line (1-based, the header is line 1) and exit with 2.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import os
import secrets
import sys
from pathlib import Path

import numpy as np

from flightmath.params import ConfigError
from flightmath.quaternion import from_matrix

PROG = "replay-imu"
INPUT_COLUMNS = ("t_s", "gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz")
OUTPUT_COLUMNS = ("t_s", "qw", "qx", "qy", "qz", "bx", "by", "bz")
INIT_WINDOW_S = 1.0
_E3 = np.array([0.0, 0.0, 1.0])


class ReplayError(Exception):
    """Bad input or an unusable path; the message is shown to the user as is."""


@dataclasses.dataclass
class ImuLog:
    t: np.ndarray       # (n,) s
    gyro: np.ndarray    # (n, 3) rad/s
    accel: np.ndarray   # (n, 3) m/s^2
    mag: np.ndarray     # (n, 3) any unit


# ----------------------------------------------------------------------------- reading

def _decode(raw: bytes, name: str) -> str:
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ReplayError(f"{name} line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x})") from None


def parse_imu_csv(text: str, name: str = "<csv>") -> ImuLog:
    """Parse and validate the whole file; :class:`ReplayError` names the line."""
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
    except StopIteration:
        raise ReplayError(f"{name} line 1: empty file (expected a header naming "
                          f"{','.join(INPUT_COLUMNS)})") from None
    except csv.Error as exc:
        raise ReplayError(f"{name} line 1: {exc}") from None
    names = [h.strip().lower() for h in header]
    if not any(names):
        raise ReplayError(f"{name} line 1: empty header line (expected the column names "
                          f"{','.join(INPUT_COLUMNS)})")
    for col in INPUT_COLUMNS:
        if names.count(col) > 1:
            raise ReplayError(f"{name} line 1: column {col!r} appears {names.count(col)} times")
    missing = [c for c in INPUT_COLUMNS if c not in names]
    if missing:
        raise ReplayError(f"{name} line 1: missing column{'s' if len(missing) > 1 else ''} "
                          f"{', '.join(missing)} (header has: {','.join(h.strip() for h in header)})")
    idx = [names.index(c) for c in INPUT_COLUMNS]
    ncols = len(header)

    values: list[list[float]] = []
    lines: list[int] = []
    blank_at = None  # a blank line is only allowed if nothing but blank lines follow it
    try:
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                if blank_at is None:
                    blank_at = reader.line_num
                continue
            if blank_at is not None:
                raise ReplayError(f"{name} line {blank_at}: blank line inside the data")
            if len(row) != ncols:
                raise ReplayError(f"{name} line {reader.line_num}: {len(row)} fields, "
                                  f"expected {ncols} as in the header")
            try:
                values.append([float(row[i]) for i in idx])
            except ValueError:
                for col, i in zip(INPUT_COLUMNS, idx):
                    try:
                        float(row[i])
                    except ValueError:
                        raise ReplayError(f"{name} line {reader.line_num}: column {col}: "
                                          f"not a number ({row[i].strip()!r})") from None
                raise  # pragma: no cover (one of the fields failed above)
            lines.append(reader.line_num)
    except csv.Error as exc:
        raise ReplayError(f"{name} line {reader.line_num}: {exc}") from None
    if not values:
        raise ReplayError(f"{name} line 1: header only, no data rows")

    data = np.array(values, dtype=float)
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ReplayError(f"{name} line {lines[r]}: column {INPUT_COLUMNS[c]}: "
                          f"{float(data[r, c])!r} is not a finite number")
    t = data[:, 0]
    dt = np.diff(t)
    nonpos = np.flatnonzero(dt <= 0.0)
    if nonpos.size:
        k = nonpos[0] + 1
        if dt[k - 1] < 0.0:
            problem = f"time goes backwards ({float(t[k])!r} after {float(t[k - 1])!r})"
        else:
            problem = f"time does not increase ({float(t[k])!r} repeated)"
        raise ReplayError(f"{name} line {lines[k]}: {problem}")
    return ImuLog(t=np.ascontiguousarray(t), gyro=np.ascontiguousarray(data[:, 1:4]),
                  accel=np.ascontiguousarray(data[:, 4:7]), mag=np.ascontiguousarray(data[:, 7:10]))


def read_imu_csv(path: str | Path) -> ImuLog:
    name = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise ReplayError(f"{name}: file not found") from None
    except IsADirectoryError:
        raise ReplayError(f"{name}: is a directory, not a CSV file") from None
    except OSError as exc:
        raise ReplayError(f"{name}: cannot read ({exc.strerror})") from None
    return parse_imu_csv(_decode(raw, name), name)


# ----------------------------------------------------------------------------- initial state

def _first_second_means(log: ImuLog, window_s: float = INIT_WINDOW_S):
    sel = log.t <= log.t[0] + window_s
    a = log.accel[sel].mean(axis=0)
    m = log.mag[sel].mean(axis=0)
    a_norm, m_norm = np.linalg.norm(a), np.linalg.norm(m)
    if a_norm < 1e-6:
        raise ReplayError("the first second's mean accelerometer reading is zero: "
                          "no gravity direction to start from")
    if m_norm == 0.0:
        raise ReplayError("the first second's mean magnetometer reading is zero: "
                          "no heading to start from")
    down_b = -a / a_norm
    if np.linalg.norm(np.cross(down_b, m / m_norm)) < 1e-3:
        raise ReplayError("the first second's mean magnetic field is parallel to gravity: "
                          "it gives no heading")
    return down_b, m


def auto_mag_ref(log: ImuLog, window_s: float = INIT_WINDOW_S) -> np.ndarray:
    """``(|m| cos dip, 0, |m| sin dip)`` from the first second (heading from magnetic north)."""
    down_b, m = _first_second_means(log, window_s)
    m_norm = np.linalg.norm(m)
    dip = math.asin(float(np.clip(np.dot(down_b, m) / m_norm, -1.0, 1.0)))
    return np.array([m_norm * math.cos(dip), 0.0, m_norm * math.sin(dip)])


def _unit(v):
    return v / np.linalg.norm(v)


def initial_attitude(log: ImuLog, mag_ref_ned, window_s: float = INIT_WINDOW_S) -> np.ndarray:
    """TRIAD quaternion (w, x, y, z; body -> NED) from the first second's means."""
    down_b, m_b = _first_second_means(log, window_s)
    m_ref = np.asarray(mag_ref_ned, dtype=float)
    t1, r1 = down_b, _E3
    t2, r2 = _unit(np.cross(t1, m_b)), _unit(np.cross(r1, m_ref))
    body = np.column_stack([t1, t2, np.cross(t1, t2)])
    ned = np.column_stack([r1, r2, np.cross(r1, r2)])
    return from_matrix(np.ascontiguousarray(ned @ body.T))


# ----------------------------------------------------------------------------- replay

def replay(log: ImuLog, observer_params, mag_ref_ned) -> np.ndarray:
    """``(n, 8)`` rows ``t, qw, qx, qy, qz, bx, by, bz``."""
    from .firmware.observer import Observer, ObserverState

    obs = Observer(observer_params, mag_ref_ned)
    state = ObserverState(q=initial_attitude(log, mag_ref_ned), bias_rad_s=np.zeros(3))
    n = len(log.t)
    out = np.empty((n, 8))
    out[:, 0] = log.t
    q_out, b_out = out[:, 1:5], out[:, 5:8]
    q_out[0], b_out[0] = state.q, state.bias_rad_s
    dts = np.diff(log.t).tolist()
    gyro, accel, mag = list(log.gyro), list(log.accel), list(log.mag)
    step = obs.step
    for k in range(1, n):
        state = step(state, gyro[k], accel[k], mag[k], dts[k - 1])
        q_out[k] = state.q
        b_out[k] = state.bias_rad_s
    return out


def format_output(rows: np.ndarray) -> str:
    lines = [",".join(OUTPUT_COLUMNS)]
    lines.extend(",".join(map(repr, r)) for r in rows.tolist())
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- paths and writing

def check_paths(csv_path: str | Path, out_path: str | Path) -> None:
    """Fail before any work if --out cannot be written or would overwrite --csv."""
    csv_p, out_p = Path(csv_path), Path(out_path)
    same = False
    if out_p.exists() and csv_p.exists():
        same = os.path.samefile(csv_p, out_p)
    elif os.path.realpath(csv_p) == os.path.realpath(out_p):
        same = True
    if same:
        raise ReplayError(f"--out {out_path} is the input file; choose another output path")
    if out_p.is_dir():
        raise ReplayError(f"--out {out_path} is a directory; give a file path")
    parent = out_p.parent
    if not parent.exists():
        raise ReplayError(f"--out {out_path}: directory {str(parent)!r} does not exist")
    if not parent.is_dir():
        raise ReplayError(f"--out {out_path}: {str(parent)!r} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ReplayError(f"--out {out_path}: directory {str(parent)!r} is not writable")


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then ``os.replace`` it."""
    path = Path(path)
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    try:
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o666  # 0o666 is umasked
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    except OSError as exc:
        raise ReplayError(f"--out {path}: cannot create a file in {str(path.parent)!r} "
                          f"({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise ReplayError(f"--out {path}: write failed ({exc.strerror})") from None
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


# ----------------------------------------------------------------------------- command line

def parse_mag_ref(text: str):
    """``"auto"`` or three comma-separated finite numbers -> ``"auto"`` or (3,) array."""
    if text.strip().lower() == "auto":
        return "auto"
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"expected 'auto' or three comma-separated numbers MX,MY,MZ (NED), got {text!r}")
    m = np.array(vals)
    if math.hypot(m[0], m[1]) <= 1e-6 * np.linalg.norm(m):
        raise argparse.ArgumentTypeError(
            f"{text!r} has no horizontal (north/east) part: it cannot give a heading")
    return m


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``replay-imu`` options, for ``firmware_sim.cli`` or this module's own parser."""
    parser.description = __doc__.split("\n\n", 1)[1]
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--csv", required=True, metavar="IN.csv",
                        help="IMU log: header line, then t_s,gx,gy,gz,ax,ay,az,mx,my,mz "
                             "(s, rad/s, m/s^2, any magnetic unit)")
    parser.add_argument("--out", required=True, metavar="OUT.csv",
                        help="output t_s,qw,qx,qy,qz,bx,by,bz (body->NED quaternion, bias rad/s); "
                             "replaced atomically, untouched on error")
    parser.add_argument("--observer", choices=("conditioned", "standard"), default=None,
                        help="which filter (default: the firmware config's observer.kind)")
    parser.add_argument("--mag-ref", type=parse_mag_ref, default=None, metavar="MX,MY,MZ|auto",
                        help="NED reference field in the mag columns' unit (default: the "
                             "config's mag_ref_ned_gauss). 'auto': dip and magnitude from the "
                             "first second (vehicle assumed still), declination taken as 0, so "
                             "heading is measured from magnetic north. Write a negative first "
                             "value as --mag-ref=-0.1,0,0.5")
    parser.add_argument("--config", default=None, metavar="firmware.toml",
                        help="firmware TOML for the gains and defaults (default: configs/firmware.toml)")


def _replay_command(args) -> tuple[np.ndarray, str]:
    from .configs import load_firmware

    check_paths(args.csv, args.out)
    firmware = load_firmware(args.config)
    obs_params = firmware.observer
    if args.observer is not None:
        obs_params = dataclasses.replace(obs_params, kind=args.observer)
    log = read_imu_csv(args.csv)
    mag_ref = args.mag_ref
    if mag_ref is None:
        mag_ref = np.asarray(firmware.mag_ref_ned_gauss, dtype=float)
        try:
            parse_mag_ref(",".join(map(repr, mag_ref.tolist())))
        except argparse.ArgumentTypeError as exc:
            raise ReplayError(f"config mag_ref_ned_gauss: {exc}") from None
        note = ""
    elif isinstance(mag_ref, str):
        mag_ref = auto_mag_ref(log)
        dip = math.degrees(math.atan2(mag_ref[2], mag_ref[0]))
        note = f"; mag ref auto: dip {dip:.2f} deg, |m| {np.linalg.norm(mag_ref):.6g}"
    else:
        note = ""
    rows = replay(log, obs_params, mag_ref)
    write_atomic(args.out, format_output(rows))
    return rows, f"{PROG}: {len(rows)} rows, {obs_params.kind} observer -> {args.out}{note}"


def run(args) -> int:
    """Entry point for ``firmware-sim replay-imu``; 0 on success, 2 on bad input."""
    try:
        _, summary = _replay_command(args)
    except ReplayError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"{PROG}: config error: {exc}", file=sys.stderr)
        return 2
    print(summary)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
