"""Convert trials of the Inria "benchmarks-attitude-smartphones" data set to replay-imu CSV.

Source: github.com/tyrex-team/benchmarks-attitude-smartphones (CeCILL 2.1), read
through a local git mirror (``--repo``, the commit is recorded in README.md).
This script is a record of the conversion, not a test dependency: the tests
read only the ``*.csv.gz`` files it writes.

    python tests/data/imu/tyrex/convert.py --repo /path/to/mirror.git [--commit HEAD]

What it does, per trial (see README.md for the why):

1. Phone sensors (Android, Nexus 5): ``accelerometer.txt`` (m/s^2) corrected
   with the per-axis scale and bias fitted on the authors' static
   calibration recording for that trial (``calib_acc_Nexus5_dX``, see
   :func:`accel_calibration`; the Nexus 5 reads about 0.15 m/s^2 off on y
   and z, i.e. ~1 deg of tilt that no estimator could remove),
   ``gyroscope-calibrated.txt`` (rad/s, Android's own bias removal) and
   ``magnetometer-calibrated.txt`` (uT, Android's hard-iron removal).  Android
   axes: x right, y to the top of the screen, z out of the screen; the
   accelerometer gives specific force (+9.81 on z lying face up).
2. Body frame B = the phone frame turned 180 deg about its x axis,
   ``v_B = diag(1, -1, -1) v_phone`` (x right, y to the bottom edge, z into
   the screen), so that lying face up is "level" in the project's FRD sense:
   specific force (0, 0, -9.81).  Right-handed, a pure relabelling.
3. Truth: Qualisys ``RigidBodies.Rotations`` (9 x N, column-major 3 x 3
   rotation matrices, phone rigid body -> room frame, room frame ENU with z
   up; verified here: gravity from the matrices matches the accelerometer at
   rest within a degree, the row-major reading does not).  Converted to
   body -> NED: ``R_NB = T_NE R_EP diag(1, -1, -1)``, ``T_NE`` swapping x/y
   and negating z.  Frames with NaN (marker loss) are dropped before
   interpolation; a grid time farther than 50 ms from a valid frame gets
   empty truth fields.
4. Time: ``t_qualisys = t_phone + timeAlignment.txt`` (the authors' offset,
   found at 10 ms resolution from the acceleration norm), then refined on a
   1 ms grid within +-60 ms by least squares between the gyro and the
   rate differentiated from the mocap rotations.  The same fit also gives
   the constant rotation between the rigid body the markers define and the
   gyro axes (Wahba / Kabsch on the rate vectors, samples above 0.5 rad/s);
   it is applied to the truth (``R_NB <- R_NB C``), so that the truth is the
   IMU's attitude and not the marker body's.  Both numbers are printed and
   recorded in README.md.  Neither uses any attitude estimator.
5. A uniform 100 Hz grid over the span where all sensors and the mocap
   overlap.  Gyro and accelerometer: the mean over each 10 ms interval
   ending at the grid time (the exact increment of the integrated signal,
   trapezoid on the raw samples), matching replay-imu's "row k covers
   (t_{k-1}, t_k]"; magnetometer (about 50 Hz): linear interpolation.  Truth:
   slerp of the mocap rotations at the grid time.
"""
from __future__ import annotations

import argparse
import gzip
import io
import subprocess
from pathlib import Path

import numpy as np
import scipy.io as sio
from scipy.spatial.transform import Rotation, Slerp

# trial -> accelerometer calibration recording.  The authors pair each trial with one
# (src/Benchmark/AttitudeBenchmarks.m, loadTest(..., 'N5dX')): d2 for the NoDist trials,
# d4 for RunningHand, d3 for the Dist ones.  d1, d2 and d4 agree (x: scale 1.003-1.004,
# bias 0.01-0.02 m/s^2); d3 alone gives x scale 0.987, bias -0.15, and applied to the
# Dist trials it makes their near-static x residual worse (0.03 -> 0.29 m/s^2), so those
# use d2, the calibration the other recordings corroborate.
TRIALS = {
    "Guillaume_Nexus5_NoDist_Texting": "d2",
    "Guillaume_Nexus5_NoDist_Swinging": "d2",
    "Guillaume_Nexus5_NoDist_FrontPocket": "d2",
    "Guillaume_Nexus5_NoDist_RunningHand": "d4",
    "Guillaume_Nexus5_Dist_Texting": "d2",
    "Guillaume_Nexus5_Dist_AR": "d2",
}
RATE_HZ = 100.0
G_M_S2 = 9.81  # the magnitude the calibration fits |a| to (the authors' choice too)
FLIP = np.diag([1.0, -1.0, -1.0])                                        # phone -> B
T_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU -> NED
HEADER = "t_s,gx,gy,gz,ax,ay,az,mx,my,mz,qw,qx,qy,qz"


def _show(repo, commit, path) -> bytes:
    return subprocess.run(["git", "-C", str(repo), "show", f"{commit}:{path}"],
                          capture_output=True, check=True).stdout


def _interval_means(t_raw, x_raw, grid):
    """Mean of x over (grid[k-1], grid[k]]: differences of the trapezoid integral."""
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (x_raw[1:] + x_raw[:-1]) * np.diff(t_raw))])
    at = np.interp(grid, t_raw, integral)
    out = np.empty_like(grid)
    out[1:] = np.diff(at) / np.diff(grid)
    out[0] = np.interp(grid[0], t_raw, x_raw)
    return out


def accel_calibration(repo, commit, which):
    """Per-axis scale and bias from the static poses of ``calib_acc_Nexus5_<which>``.

    As the authors' findStaticPositionsAccelerometer.m: a pose is a stretch of
    more than 1 s where |a| stays within 0.2 m/s^2 of its 0.2 s moving
    average; its mean (edges trimmed) is one sample.  Fit (least squares)
    ``|s * (a - b)| = 9.81`` -- a 6-parameter version of their Kumar fit.
    """
    from scipy.optimize import least_squares

    path = f"datasets/android/calib_acc_Nexus5_{which}/accelerometer.txt"
    acc = np.loadtxt(io.BytesIO(_show(repo, commit, path)))
    t, a = acc[:, 0], acc[:, 1:4]
    n = np.linalg.norm(a, axis=1)
    w = max(1, int(round(0.2 / np.mean(np.diff(t)))))
    still = np.abs(n - np.convolve(n, np.ones(w) / w, mode="same")) < 0.2
    poses, k = [], 0
    while k < len(n):
        if not still[k]:
            k += 1
            continue
        j = k
        while j < len(n) and still[j]:
            j += 1
        if t[j - 1] - t[k] > 1.0:
            poses.append(a[k + w:j - w].mean(axis=0))
        k = j
    poses = np.array(poses)
    fit = least_squares(lambda p: np.linalg.norm((poses - p[3:]) * p[:3], axis=1) - G_M_S2,
                        np.r_[1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    return fit.x[:3], fit.x[3:], len(poses), float(np.sqrt(np.mean(fit.fun ** 2)))


def convert(repo, commit, name, calib):
    d = f"datasets/android/{name}/"
    acc = np.loadtxt(io.BytesIO(_show(repo, commit, d + "accelerometer.txt")))
    scale, bias, n_poses, fit_rms = accel_calibration(repo, commit, calib)
    acc[:, 1:4] = (acc[:, 1:4] - bias) * scale
    gyr = np.loadtxt(io.BytesIO(_show(repo, commit, d + "gyroscope-calibrated.txt")))
    mag = np.loadtxt(io.BytesIO(_show(repo, commit, d + "magnetometer-calibrated.txt")))
    offset0 = float(_show(repo, commit, d + "timeAlignment.txt"))
    mat = sio.loadmat(io.BytesIO(_show(repo, commit, f"datasets/qualisys/{name}.mat")),
                      squeeze_me=True, struct_as_record=False)
    q = mat[next(k for k in mat if not k.startswith("__"))]  # the variable's name varies
    rot9 = np.asarray(q.RigidBodies.Rotations, float)
    n_frames = int(q.Frames)
    t_q = np.arange(n_frames) / float(q.FrameRate)
    good = ~np.isnan(rot9).any(axis=0)
    r_ep = np.transpose(rot9[:, good].T.reshape(-1, 3, 3), (0, 2, 1))  # column-major
    t_good = t_q[good]
    r_nb = Rotation.from_matrix(T_NE @ r_ep @ FLIP)

    # Mocap body rate (in B) between consecutive valid frames, for the time and axis fit.
    step = np.diff(t_good)
    close = step < 0.02
    w_q = ((r_nb[:-1].inv() * r_nb[1:]).as_rotvec() / step[:, None])[close]
    t_w = (0.5 * (t_good[1:] + t_good[:-1]))[close]
    g_b = gyr[:, 1:4] @ FLIP.T
    best = None
    for extra in np.arange(-0.06, 0.0605, 0.001):
        tg = gyr[:, 0] + offset0 + extra
        gi = np.column_stack([np.interp(t_w, tg, g_b[:, c]) for c in range(3)])
        res = float(np.mean(np.sum((gi - w_q) ** 2, axis=1)))
        if best is None or res < best[0]:
            best = (res, extra, gi)
    _, extra, gi = best
    offset = offset0 + extra
    fast = np.linalg.norm(w_q, axis=1) > 0.5
    # C maps gyro axes to marker-body axes: w_q ~ C g  (Kabsch on the fast samples).
    c_rot, _ = Rotation.align_vectors(w_q[fast], gi[fast])
    r_nb = r_nb * c_rot  # R_NB(imu) = R_NB(markers) C

    t_acc, t_gyr, t_mag = acc[:, 0] + offset, gyr[:, 0] + offset, mag[:, 0] + offset
    start = max(t_acc[0], t_gyr[0], t_mag[0], t_good[0]) + 0.05
    stop = min(t_acc[-1], t_gyr[-1], t_mag[-1], t_good[-1]) - 0.05
    grid = np.round(np.arange(np.ceil(start * RATE_HZ), np.floor(stop * RATE_HZ) + 1) / RATE_HZ, 6)
    a_b = acc[:, 1:4] @ FLIP.T
    m_b = mag[:, 1:4] @ FLIP.T
    cols = [grid]
    cols += [_interval_means(t_gyr, g_b[:, c], grid) for c in range(3)]
    cols += [_interval_means(t_acc, a_b[:, c], grid) for c in range(3)]
    cols += [np.interp(grid, t_mag, m_b[:, c]) for c in range(3)]
    quat = Slerp(t_good, r_nb)(grid).as_quat(scalar_first=True)
    quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)
    near = np.abs(t_good[np.clip(np.searchsorted(t_good, grid), 0, len(t_good) - 1)] - grid)
    near = np.minimum(near, np.abs(t_good[np.clip(np.searchsorted(t_good, grid) - 1, 0, None)] - grid))
    no_truth = near > 0.05
    data = np.column_stack(cols + [quat])
    lines = [HEADER]
    for k, row in enumerate(data):
        fields = [f"{row[0]:.2f}"] + [f"{v:.6g}" for v in row[1:10]]
        fields += [""] * 4 if no_truth[k] else [f"{v:.7f}" for v in row[10:]]
        lines.append(",".join(fields))
    info = dict(calib=calib, acc_scale=scale.round(4).tolist(), acc_bias=bias.round(3).tolist(),
                poses=n_poses, fit_rms=round(fit_rms, 4), offset_s=offset, refine_s=extra,
                axis_deg=float(np.degrees(c_rot.magnitude())),
                rows=len(grid), no_truth=int(no_truth.sum()), bad_frames=int((~good).sum()),
                rate_rms=float(np.sqrt(best[0])))
    return "\n".join(lines) + "\n", info


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repo", required=True)
    ap.add_argument("--commit", default="HEAD")
    ap.add_argument("--out", default=str(Path(__file__).parent))
    args = ap.parse_args()
    for name, calib in TRIALS.items():
        text, info = convert(args.repo, args.commit, name, calib)
        path = Path(args.out) / f"{name}.csv.gz"
        with gzip.GzipFile(path, "wb", mtime=0) as f:  # mtime=0: reproducible bytes
            f.write(text.encode())
        print(name, {k: round(v, 4) if isinstance(v, float) else v for k, v in info.items()},
              path.stat().st_size)


if __name__ == "__main__":
    main()
