"""Landing on every surface of the library, camera effects on: the issue-12 table.

Each library surface (``configs/surfaces/surfaces.toml``) is put on the deck (tiled at its
own scale) and on the floor (a deck photo, ``use = "deck"``, flies over gravel), with the
webcam effects of ``configs/scenes/webcam_effects.toml``, and flown by the real two-process
lockstep mission (:func:`groundstation.sitl.run`) over the built-in scenarios land_static,
land_sine and land_sum_of_sines, seeds ``0 .. N-1``.  Per surface and scenario: landings (the
mission touched down and the gear ended on the deck, not on the floor beside it),
touchdown relative speed (median, worst), flow validity above 0.3 m (frames received with
the vehicle more than 0.3 m above the deck, from the truth), the RMS flow error against the
truth ``w = (v - v_deck)/d`` on the valid frames, and hover drift.

Run from the repository root: ``.venv/bin/python benchmarks/bench_land_surfaces.py
[--seeds N] [--jobs J] [--surface NAME ...] [--scenario NAME ...] [--markdown FILE]``; the
last line is one JSON object.  ``--jobs``: missions at once (each is two processes).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SCENARIOS = ("land_static", "land_sine", "land_sum_of_sines")


def scene_text(surface: str, use: str) -> str:
    import flowland_configs
    effects = (flowland_configs.DIR / "scenes" / "webcam_effects.toml").read_text()
    floor = "gravel" if use == "deck" else surface
    return (f'[floor]\ntexture = "library:{floor}"\n\n[platform]\ntexture = "library:{surface}"\n'
            f"\n{effects}")


def flow_quality(summary: dict) -> dict:
    """Validity above 0.3 m and RMS error of w against the truth, from the flight's rows."""
    tr = {k: np.asarray(v, dtype=float) for k, v in summary["truth"].items()}
    t = tr["t"]
    if len(t) < 2:
        return {"valid_above_0_3": None, "rms_err_1_s": None}
    height = -tr["pos"][:, 2] - tr["deck"][:, 0]
    # The deck's second truth column is its rise rate (up positive): in NED its velocity is
    # (0, 0, -rise), so the relative velocity's z is v_z + rise (the summary's closing speed).
    rel_v = tr["vel"] + np.column_stack([np.zeros((len(t), 2)), tr["deck"][:, 1]])
    frames = valid = 0
    errs = []
    for row in summary["flow_rows"]:
        tf = row.get("t_frame")
        if tf is None or row.get("phase") not in ("CLIMB", "HOVER", "LAND", "HOLD"):
            continue
        h = float(np.interp(tf, t, height))
        if h <= 0.3:
            continue
        frames += 1
        if not row.get("flow_valid"):
            continue
        valid += 1
        if row.get("w") is not None and not row.get("bridged"):
            v = np.array([np.interp(tf, t, rel_v[:, i]) for i in range(3)])
            errs.append(np.asarray(row["w"]) - v / h)
    rms = np.sqrt(np.mean(np.square(errs), axis=0)).round(4).tolist() if errs else None
    return {"valid_above_0_3": round(valid / frames, 3) if frames else None, "rms_err_1_s": rms}


def one(job) -> dict:
    surface, use, scenario, seed = job
    import flowland_configs
    from groundstation.sitl import run
    with tempfile.TemporaryDirectory() as d:
        scene = Path(d) / "scene.toml"
        scene.write_text(scene_text(surface, use))
        try:
            s = run(flowland_configs.scenario(scenario), seed=seed, lockstep=True,
                    extra_emulator_args=("--scene", str(scene)))
        except Exception as exc:          # a mission that cannot start is a row, not a crash
            return {"surface": surface, "scenario": scenario, "seed": seed, "error": repr(exc)}
    return {"surface": surface, "scenario": scenario, "seed": seed,
            "touched_down": s["touched_down"], "on_deck": s["on_deck"],
            "end_offset_m": s["end_offset_m"],
            "touchdown_rel_speed_m_s": s["touchdown_rel_speed_m_s"],
            "hover_drift_m": s["hover_drift_m"], "sim_time_s": s["sim_time_s"],
            "wall_time_s": s["wall_time_s"], **flow_quality(s)}


def table(rows: list[dict]) -> tuple[list[dict], str]:
    out, lines = [], ["| surface | scenario | landed | touchdown m/s median / worst | flow valid "
                      "> 0.3 m (worst) | flow RMS err x, y, z 1/s (worst) | hover drift m (worst) |",
                      "|---|---|---|---|---|---|---|"]
    keys = sorted({(r["surface"], r["scenario"]) for r in rows},
                  key=lambda k: (k[0], SCENARIOS.index(k[1]) if k[1] in SCENARIOS else 9))
    for surf, scen in keys:
        rs = [r for r in rows if r["surface"] == surf and r["scenario"] == scen]
        ok = [r for r in rs if r.get("touched_down") and r.get("on_deck")]   # not beside it
        speeds = [r["touchdown_rel_speed_m_s"] for r in ok if r["touchdown_rel_speed_m_s"] is not None]
        valid = [r["valid_above_0_3"] for r in rs if r.get("valid_above_0_3") is not None]
        errs = [r["rms_err_1_s"] for r in rs if r.get("rms_err_1_s")]
        drift = [r["hover_drift_m"] for r in rs if r.get("hover_drift_m") is not None]
        worst_err = max(errs, key=lambda e: max(e)) if errs else None
        rec = {"surface": surf, "scenario": scen, "missions": len(rs), "landed": len(ok),
               "touchdown_median": round(statistics.median(speeds), 3) if speeds else None,
               "touchdown_worst": round(max(speeds), 3) if speeds else None,
               "valid_above_0_3_worst": min(valid) if valid else None,
               "flow_rms_err_worst": worst_err, "hover_drift_worst": max(drift) if drift else None}
        out.append(rec)
        lines.append(f"| {surf} | {scen} | {len(ok)}/{len(rs)} | {rec['touchdown_median']} / "
                     f"{rec['touchdown_worst']} | {rec['valid_above_0_3_worst']} | "
                     f"{', '.join(f'{x:.3f}' for x in worst_err) if worst_err else '-'} | "
                     f"{rec['hover_drift_worst']} |")
    return out, "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--surface", action="append", default=None)
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--markdown", default=None, help="also write the table here")
    args = ap.parse_args(argv)
    from firmware_sim.world.camera.scene import surface_library
    lib = surface_library()
    jobs = [(name, entry.get("use", "floor"), scen, seed)
            for name, entry in lib.items() if not args.surface or name in args.surface
            for scen in (args.scenario or SCENARIOS) for seed in range(args.seeds)]
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for r in pool.map(one, jobs):
            rows.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
    summary, md = table(rows)
    print(md)
    if args.markdown:
        Path(args.markdown).write_text(md + "\n")
    print(json.dumps({"benchmark": "land_surfaces", "seeds": args.seeds, "rows": summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
