"""The study's page: the search (objective per trial and the best so far), the best
trials' values, and the held-out judgement (tuned against default gains, the same
missions): ``DIR/report.html`` with ``history.png`` and ``held_out.png``."""
from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from flightmath import atomic_file

from .trials import trial_metrics

TOP_SHOWN = 10


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.4g}"
    return html.escape(str(v))


def _axes():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt.subplots(figsize=(7, 3.5))


def _save(fig, ax, path: Path, xlabel: str, ylabel: str) -> Path:
    import matplotlib.pyplot as plt
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _history(metrics: list[dict], path: Path) -> Path:
    n = [m["trial"] for m in metrics]
    v = np.array([m["objective"] for m in metrics])
    fig, ax = _axes()
    ax.plot(n, v, "o", ms=4, label="trial")
    ax.step(n, np.minimum.accumulate(v), where="post", label="best so far")
    return _save(fig, ax, path, "trial", "objective (p95 touchdown m/s + drift)")


def _held_out_cdf(held: dict, path: Path, failure_speed: float) -> Path:
    from groundstation.sweep.rows import read_rows
    from .objective import speeds
    fig, ax = _axes()
    for name, res in held.items():
        s = np.sort(speeds(read_rows(Path(res["folder"])), failure_speed)[0])
        ax.step(s, np.arange(1, len(s) + 1) / len(s), where="post",
                label=f"{name}: p95 {res['p95_touchdown_m_s']:.3f} m/s, {res['failures']} failed")
    return _save(fig, ax, path, f"touchdown speed relative to the deck (m/s; a failure counts "
                 f"{failure_speed:g})", "fraction of held-out missions")


def build_report(out: Path, result: dict, failure_speed_m_s: float) -> Path:
    out = Path(out)
    metrics = trial_metrics(out)
    figures = [_history(metrics, out / "history.png")] if metrics else []
    held = result.get("held_out")
    if held:
        figures.append(_held_out_cdf(held, out / "held_out.png", failure_speed_m_s))
    top = sorted(metrics, key=lambda m: m["objective"])[:TOP_SHOWN]
    names = sorted({k for m in top for k in m["values"]})
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>tuning report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:1em auto}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;"
        "font-size:13px;text-align:left}</style></head><body>",
        f"<h1>Tuning study {html.escape(result['study'])}</h1>",
        f"<p>{result['trials']} trials; best: trial {result['best_trial']}, objective "
        f"{_fmt(result['best_objective'])}. Its gains: <code>{html.escape(result['tuned_gains'])}</code> "
        "(<code>groundstation sitl --gains</code>).</p>",
    ]
    if held:
        parts += ["<h2>Held-out missions (seeds the study never flew)</h2><table><tr><th>gains</th>"
                  "<th>missions</th><th>failures</th><th>p95 touchdown m/s</th>"
                  "<th>median touchdown m/s</th><th>median hover drift m</th></tr>",
                  *(f"<tr><th>{html.escape(k)}</th><td>{v['missions']}</td><td>{v['failures']}</td>"
                    f"<td>{_fmt(v['p95_touchdown_m_s'])}</td><td>{_fmt(v['median_touchdown_m_s'])}</td>"
                    f"<td>{_fmt(v['median_hover_drift_m'])}</td></tr>" for k, v in held.items()),
                  "</table>"]
    parts += [*(f"<p><img src='{html.escape(p.name)}' alt='{html.escape(p.stem)}'></p>" for p in figures),
              f"<h2>Best {len(top)} trials</h2><table><tr><th>trial</th><th>objective</th>"
              "<th>failures</th><th>p95 m/s</th>" + "".join(f"<th>{html.escape(n)}</th>" for n in names)
              + "</tr>",
              *(f"<tr><td>{m['trial']}</td><td>{_fmt(m['objective'])}</td><td>{m['failures']}</td>"
                f"<td>{_fmt(m['p95_touchdown_m_s'])}</td>"
                + "".join(f"<td>{_fmt(m['values'].get(n))}</td>" for n in names) + "</tr>" for m in top),
              "</table><p>Every trial's missions: <code>trials/NNNN/</code> (a sweep folder each).</p>"
              "</body></html>"]
    page = out / "report.html"
    atomic_file.write_text(page, "\n".join(parts) + "\n")
    return page
