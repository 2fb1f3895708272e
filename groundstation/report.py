"""``groundstation report DIR``: a flight review page (HTML + PNG plots) from a recording.

For a person who would rather look than read logs; PX4's Flight Review is the model.
Every plot has one unit per axis; the time axis is the vehicle's clock (s since boot;
rows without a vehicle time are mapped from the host clock by a line fitted to the rows
that have both), with the mission phases shaded.  The plots:

  flow           w_x, w_y, w_z (1/s) against w* in LAND
  height         sonar, flow odometry (h0 h/h0), true (SITL) and the ideal
                 h0 e^(-w* t) from the start of LAND (m)
  attitude       roll and pitch: estimate (the vehicle's ATTITUDE_QUATERNION), setpoint
                 sent, true (SITL); yaw separately (deg)
  thrust         T_d and u_x, u_y, u_z (N); thrust as a fraction of the maximum
  gains          hover gain factor min(1, h/h_ref) (1) and the landing gain k(h) (1/s)
  integral       kI * int(w) per axis (N) with the tilt and thrust clamps marked
  flow quality   tracked and inlier points (count); residual (px); the reasons frames were
                 invalid (bar chart)
  latency        capture to setpoint, per frame (ms)
  motors         PWM (us)
  link           rx/tx (B/s); loss (fraction)
  firmware       mode and armed state over time; the status texts and the mission's own
                 log as tables

``--out FOLDER`` (default ``DIR/report``) gets ``index.html`` and the PNGs.
"""
from __future__ import annotations

import csv
import html
import json
import sys
from pathlib import Path

import numpy as np

from .mission import Phase
from .record import RecordingError, TRUTH, open_recording

PHASE_COLOURS = {"TAKEOFF": "#fde2b5", "CLIMB": "#d7ecfb", "HOVER": "#dff3d8", "LAND": "#f9d6d5",
                 "HOLD": "#eeeeee", "ABORT": "#f5b7b1", "TOUCHDOWN": "#e8daef"}


def _vehicle_time(rows) -> np.ndarray:
    """Vehicle time for every row: the frame's where it has one, else mapped from host time."""
    th = np.array([r["t_host_s"] for r in rows], float)
    tv = np.array([np.nan if (r["t_frame_s"] if r["t_frame_s"] is not None
                              else r["frame_t_vehicle_s"]) is None
                   else (r["t_frame_s"] if r["t_frame_s"] is not None else r["frame_t_vehicle_s"])
                   for r in rows], float)
    ok = np.isfinite(tv) & np.isfinite(th)
    if ok.sum() >= 2 and np.ptp(th[ok]) > 0:
        a, b = np.polyfit(th[ok], tv[ok], 1)
        tv = np.where(np.isfinite(tv), tv, a * th + b)
    elif ok.sum() == 1:
        tv = np.where(np.isfinite(tv), tv, th + (tv[ok][0] - th[ok][0]))
    else:
        tv = th - th[0]
    return tv


def _phases(t, rows):
    """[(t_start, t_end, name)] spans of the mission phases."""
    spans, start, name = [], None, None
    for ti, r in zip(t, rows):
        if r["phase"] != name:
            if name is not None:
                spans.append((start, ti, name))
            start, name = ti, r["phase"]
    if name is not None and len(t):
        spans.append((start, t[-1], name))
    return spans


def _euler_deg(q):
    from flightmath.quaternion import to_euler
    return np.degrees(to_euler(np.asarray(q, float)))


def _read_truth(folder: Path):
    path = folder / TRUTH
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        return None
    head = rows[0]
    try:
        data = np.array([[float(x) if x else np.nan for x in r] for r in rows[1:]
                         if len(r) == len(head)])
    except ValueError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    return {name: data[:, i] for i, name in enumerate(head)}


class _Plots:
    def __init__(self, out: Path, t, rows, spans):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        self.plt, self.out, self.t, self.rows, self.spans = plt, out, t, rows, spans
        self.made: list[tuple[str, str]] = []

    def col(self, name):
        return np.array([np.nan if r[name] is None else float(r[name]) for r in self.rows])

    def figure(self, n, title):
        fig, axes = self.plt.subplots(n, 1, figsize=(11, 2.6 * n + 0.6), sharex=True,
                                      squeeze=False)
        fig.suptitle(title)
        axes = axes[:, 0]
        for ax in axes:
            for a, b, name in self.spans:
                if name in PHASE_COLOURS:
                    ax.axvspan(a, b, color=PHASE_COLOURS[name], lw=0, zorder=0)
            ax.grid(True, alpha=0.3)
        axes[-1].set_xlabel("vehicle time (s)")
        return fig, axes

    def save(self, fig, name, caption):
        handles = [self.plt.Rectangle((0, 0), 1, 1, color=c) for c in PHASE_COLOURS.values()]
        fig.legend(handles, list(PHASE_COLOURS), loc="lower center", ncol=len(PHASE_COLOURS),
                   fontsize=7, frameon=False)
        fig.tight_layout(rect=(0, 0.04, 1, 0.97))
        fig.savefig(self.out / name, dpi=90)
        self.plt.close(fig)
        self.made.append((name, caption))


def make_report(folder, out=None) -> Path:
    """Write the page; returns the path of ``index.html``."""
    rec = open_recording(folder)
    if not rec.rows:
        raise RecordingError(f"{rec.folder / 'flight.csv'}: no rows (nothing was flown)")
    out = Path(out) if out else rec.folder / "report"
    out.mkdir(parents=True, exist_ok=True)
    rows = rec.rows
    t = _vehicle_time(rows)
    spans = _phases(t, rows)
    p = _Plots(out, t, rows, spans)
    meta = rec.meta
    ki = np.array(meta["gains"]["ki_n"], float)
    truth = _read_truth(rec.folder)

    # flow: w against w*
    fig, (ax, zoom) = p.figure(2, "inertial average optical flow w = (v - v_t)/d (NED)")
    ws = p.col("w_star_1_s")
    for a in (ax, zoom):
        for axis, colour in zip("xyz", ("C0", "C1", "C2")):
            a.plot(t, p.col(f"w_{axis}"), ".", ms=2, color=colour, label=f"w_{axis}")
        a.plot(t, ws, "k--", lw=1.2, label="w* (LAND)")
        a.set_ylabel("1/s")
    ax.legend(loc="upper right", fontsize=8)
    steady = np.array([r["phase"] in ("HOVER", "LAND") for r in rows])
    w_all = np.concatenate([p.col(f"w_{a}")[steady] for a in "xyz"] + [ws[steady]])
    w_all = w_all[np.isfinite(w_all)]
    if len(w_all) > 10:
        lo, hi = np.percentile(w_all, [1, 99])
        pad = 0.2 * max(hi - lo, 0.02)
        zoom.set_ylim(lo - pad, hi + pad)
    zoom.set_title("zoomed on HOVER and LAND", fontsize=9)
    p.save(fig, "flow.png", "w against w*: in LAND, w_z should sit on w*; w_x, w_y near 0 "
                            "hold the vehicle over the deck.  Below: the same, zoomed on "
                            "hover and landing.")

    # heights
    fig, (ax,) = p.figure(1, "height above the deck")
    ax.plot(t, p.col("sonar_m"), lw=1, label="sonar")
    ax.plot(t, p.col("flow_h_m"), lw=1, label="flow odometry h0 h/h0")
    if truth is not None:
        ax.plot(truth["t"], -truth["pos_z"] - truth["deck_h"], lw=1, color="k", alpha=0.7,
                label="true (SITL)")
    land = [(a, b) for a, b, n in spans if n == Phase.LAND.value]
    if land:
        a, b = land[0]
        w_star = float(meta["gains"]["landing_w_star_1_s"])
        sonar = p.col("sonar_m")
        i0 = int(np.searchsorted(t, a))
        h0 = sonar[i0] if i0 < len(sonar) else np.nan
        tt = np.linspace(a, b, 200)
        ax.plot(tt, h0 * np.exp(-w_star * (tt - a)), "k--", lw=1.2,
                label=f"ideal h0 e^(-w* t), h0 {h0:.2f} m, w* {w_star:g}/s")
    ax.set_ylabel("m")
    ax.legend(loc="upper right", fontsize=8)
    p.save(fig, "height.png", "Heights: sonar, flow odometry, truth (SITL) and the ideal "
                              "constant-divergence descent from the start of LAND.")

    # attitude: estimate vs setpoint (vs truth)
    est = np.full((len(rows), 3), np.nan)
    spd = np.full((len(rows), 3), np.nan)
    for i, r in enumerate(rows):
        if r["att_qw"] is not None:
            est[i] = _euler_deg([r["att_qw"], r["att_qx"], r["att_qy"], r["att_qz"]])
        if r["sp_qw"] is not None:
            spd[i] = _euler_deg([r["sp_qw"], r["sp_qx"], r["sp_qy"], r["sp_qz"]])
    fig, axes = p.figure(3, "attitude: estimate against setpoint")
    for k, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"))):
        ax.plot(t, est[:, k], lw=1, label=f"{name} estimate")
        ax.plot(t, spd[:, k], ".", ms=2, label=f"{name} setpoint")
        if truth is not None:
            ax.plot(truth["t"], np.degrees(truth[f"att_{name}"]), lw=0.8, color="k", alpha=0.5,
                    label=f"{name} true (SITL)")
        ax.set_ylabel("deg")
        ax.legend(loc="upper right", fontsize=8)
    p.save(fig, "attitude.png", "Attitude estimate (the vehicle's ATTITUDE_QUATERNION) against "
                                "the setpoint sent, and the truth in SITL.")

    # thrust
    fig, (a1, a2) = p.figure(2, "thrust vector u = T R e3 and the thrust setpoint")
    a1.plot(t, p.col("thrust_n"), ".", ms=2, label="T_d")
    for axis in "xyz":
        a1.plot(t, p.col(f"u_{axis}"), ".", ms=2, label=f"u_{axis}")
    a1.set_ylabel("N")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(t, p.col("thrust_frac"), ".", ms=2, color="C3", label="thrust / max")
    a2.set_ylabel("fraction")
    a2.legend(loc="upper right", fontsize=8)
    p.save(fig, "thrust.png", "Thrust vector from the flow law and the collective thrust sent.")

    # gains
    fig, (a1, a2) = p.figure(2, "scheduled gains")
    a1.plot(t, p.col("height_scale"), ".", ms=2, label="hover gain factor min(1, h/h_ref)")
    a1.set_ylabel("factor")
    a1.legend(loc="lower right", fontsize=8)
    a2.plot(t, p.col("k_h_1_s"), ".", ms=2, color="C1", label="landing gain k(h)")
    a2.set_ylabel("1/s")
    a2.legend(loc="upper right", fontsize=8)
    p.save(fig, "gains.png", "Gain schedule on the sonar height.")

    # integral and saturation
    fig, (a1, a2) = p.figure(2, "integral terms and saturation")
    for k, axis in enumerate("xyz"):
        a1.plot(t, ki[k] * p.col(f"int_{axis}"), lw=1, label=f"kI int w_{axis}")
    a1.set_ylabel("N")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(t, p.col("tilt_clamped"), drawstyle="steps-post", label="tilt clamped")
    a2.plot(t, 1.1 * p.col("thrust_clamped"), drawstyle="steps-post", label="thrust clamped")
    a2.set_ylabel("on (1) / off (0)")
    a2.set_ylim(-0.1, 1.3)
    a2.legend(loc="upper right", fontsize=8)
    p.save(fig, "integral.png", "Integral contributions kI int(w) and when the clamps acted "
                                "(the integral stops on a saturated axis).")

    # flow quality
    reasons: dict[str, int] = {}
    for r in rows:
        if r["pipeline"] and r["est_t_s"] is not None and not r["flow_valid"]:
            key = (r["reason"] or "?").split(" (")[0]
            key = "".join(c for c in key if not c.isdigit()).replace("  ", " ").strip()
            reasons[key] = reasons.get(key, 0) + 1
    fig, (a1, a2) = p.figure(2, "flow quality")
    a1.plot(t, p.col("n_tracked"), ".", ms=2, label="tracked")
    a1.plot(t, p.col("n_inliers"), ".", ms=2, label="inliers")
    a1.set_ylabel("points")
    a1.legend(loc="lower right", fontsize=8)
    a2.plot(t, p.col("residual_px"), ".", ms=2, color="C2", label="residual rms")
    a2.set_ylabel("px")
    a2.legend(loc="upper right", fontsize=8)
    p.save(fig, "flow_quality.png", "Points tracked and kept by the estimator, and its residual.")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(11, 2.2 + 0.3 * len(reasons)))
    if reasons:
        names = sorted(reasons, key=reasons.get)
        ax.barh(names, [reasons[n] for n in names], color="C3")
    else:
        ax.text(0.5, 0.5, "no invalid frames", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("frames")
    ax.set_title("why frames were invalid")
    fig.tight_layout()
    fig.savefig(out / "invalid_reasons.png", dpi=90)
    plt.close(fig)
    p.made.append(("invalid_reasons.png", "Reasons the pipeline gave for invalid frames."))

    # latency
    fig, (ax,) = p.figure(1, "latency per frame (capture to the loop's answer)")
    ax.plot(t, 1e3 * p.col("latency_s"), ".", ms=2)
    ax.set_ylabel("ms")
    p.save(fig, "latency.png", "Capture time to the time the loop handled the frame.")

    # motors and link
    fig, (ax,) = p.figure(1, "motors")
    for k in range(1, 5):
        ax.plot(t, p.col(f"pwm{k}"), lw=1, label=f"rotor {k}")
    ax.set_ylabel("PWM (us)")
    ax.legend(loc="upper right", fontsize=8)
    p.save(fig, "motors.png", "Motor outputs (SERVO_OUTPUT_RAW).")
    fig, (a1, a2) = p.figure(2, "link")
    sel = np.isfinite(p.col("link_rx_Bps"))
    a1.plot(t[sel], p.col("link_rx_Bps")[sel], ".-", ms=3, label="rx")
    a1.plot(t[sel], p.col("link_tx_Bps")[sel], ".-", ms=3, label="tx")
    a1.set_ylabel("B/s")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(t[sel], p.col("link_loss")[sel], ".-", ms=3, color="C3", label="loss")
    a2.set_ylabel("fraction")
    a2.legend(loc="upper right", fontsize=8)
    p.save(fig, "link.png", "Link throughput and packet loss.")

    # firmware state
    modes = [r["mode"] or "" for r in rows]
    names = sorted(set(modes))
    fig, (a1, a2) = p.figure(2, "firmware state")
    a1.plot(t, [names.index(m) for m in modes], drawstyle="steps-post")
    a1.set_yticks(range(len(names)), [n or "(none)" for n in names])
    a1.set_ylabel("mode")
    a2.plot(t, p.col("armed"), drawstyle="steps-post", color="C3")
    a2.set_yticks([0, 1], ["disarmed", "armed"])
    p.save(fig, "firmware.png", "The vehicle's mode and armed state from its heartbeats.")

    texts = []
    try:
        from .replay import RecordedTelemetry
        texts = RecordedTelemetry(rec).statustexts()
    except RecordingError as exc:
        rec.problems.append(str(exc))
    events = [r["event"] for r in rows if r["event"]]
    _write_html(out, rec, p.made, texts, events, reasons, t, rows, findings(t, rows, texts))
    return out / "index.html"


def findings(t, rows, texts) -> list[str]:
    """What a reviewer should look at first: the vehicle out of GUIDED_NOGPS while the
    mission flew on flow (its setpoints then went nowhere), failsafe texts, late frames."""
    out = []
    start = None
    for ti, r in zip(list(t) + [None], rows + [None]):
        off = r is not None and r["on_flow"] and r["mode"] not in (None, "GUIDED_NOGPS")
        if off and start is None:
            start = (ti, r["mode"], r["phase"])
        elif not off and start is not None:
            end = ti if ti is not None else t[-1]
            if end - start[0] > 1.5:       # heartbeats are 1 Hz: a mode change shows late
                out.append(f"from {start[0]:.2f} s for {end - start[0]:.1f} s the vehicle was in "
                           f"{start[1]} while the mission flew {start[2]} on flow: its "
                           f"attitude setpoints were not being flown")
            start = None
    for tt, _, text in texts:
        if "failsafe" in text.lower():
            out.append(f"{'' if tt != tt else f'{tt:.2f} s: '}firmware: {text}")
    lat = np.array([np.nan if r["latency_s"] is None else r["latency_s"] for r in rows])
    late = np.isfinite(lat) & (lat > 0.2)
    if late.any():
        out.append(f"{int(late.sum())} frames reached the loop more than 0.2 s after capture "
                   f"(worst {np.nanmax(lat):.2f} s): the loop fell behind its camera")
    return out


def _write_html(out, rec, plots, texts, events, reasons, t, rows, found=()) -> None:
    e = html.escape
    meta = rec.meta
    frames = sum(r["frame_seq"] is not None for r in rows)
    valid = sum(bool(r["flow_valid"]) for r in rows)
    sp = sum(r["u_x"] is not None for r in rows)
    facts = [("recording", str(rec.folder)), ("complete", "yes" if rec.complete else
                                              "no: cut short, shown up to the cut"),
             ("source", meta.get("source", "?")), ("scenario", meta.get("scenario", "-")),
             ("lockstep", str(meta.get("lockstep"))), ("span (vehicle time)",
                                                        f"{t[0]:.2f} - {t[-1]:.2f} s"),
             ("steps / frames", f"{len(rows)} / {frames}"),
             ("flow valid", f"{valid} ({100 * valid / max(frames, 1):.1f} % of frames)"),
             ("setpoints from the flow laws", str(sp)),
             ("gains", json.dumps(meta.get("gains"))),
             ("phases", " → ".join(dict.fromkeys(r["phase"] for r in rows)))]
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>flight report</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
             "td,th{padding:2px 8px;text-align:left;vertical-align:top}"
             "table{border-collapse:collapse}tr:nth-child(even){background:#f4f4f4}"
             "img{max-width:100%}</style></head><body>",
             f"<h1>Flight report: {e(rec.folder.name)}</h1><table>"]
    parts += [f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in facts]
    parts.append("</table>")
    if found:
        parts.append("<h2>Look at first</h2><ul>")
        parts += [f"<li><b>{e(x)}</b></li>" for x in found]
        parts.append("</ul>")
    if rec.problems:
        parts.append("<h2>Notes on the recording</h2><ul>")
        parts += [f"<li>{e(x)}</li>" for x in rec.problems]
        parts.append("</ul>")
    for name, caption in plots:
        parts.append(f"<h2>{e(name[:-4].replace('_', ' '))}</h2><p>{e(caption)}</p>"
                     f"<img src='{e(name)}' alt='{e(name)}'>")
    parts.append("<h2>Mission log</h2><table>")
    parts += [f"<tr><td><code>{e(x)}</code></td></tr>" for ev in events for x in ev.split(" | ")]
    parts.append("</table><h2>Firmware status texts</h2><table><tr><th>vehicle time (s)</th>"
                 "<th>severity</th><th>text</th></tr>")
    parts += [f"<tr><td>{'' if tt != tt else f'{tt:.2f}'}</td><td>{sev}</td><td>{e(x)}</td></tr>"
              for tt, sev, x in texts]
    parts.append("</table><h2>Invalid frames</h2><table>")
    parts += [f"<tr><td>{e(k)}</td><td>{v}</td></tr>" for k, v in
              sorted(reasons.items(), key=lambda kv: -kv[1])]
    parts.append("</table></body></html>")
    (out / "index.html").write_text("\n".join(parts), encoding="utf-8")


def main(args) -> int:
    try:
        page = make_report(args.folder, args.out)
    except (RecordingError, OSError, KeyError, ValueError) as exc:
        msg = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        print(f"groundstation report: {msg}", file=sys.stderr)
        return 2
    print(page)
    return 0


def add_arguments(p) -> None:
    p.add_argument("folder", metavar="DIR", help="a recording (groundstation sitl/run --record)")
    p.add_argument("--out", default=None, metavar="FOLDER",
                   help="where index.html and the PNGs go (default DIR/report)")
