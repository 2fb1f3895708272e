"""`groundstation tune`: the tune file, the objective, and a real (tiny) study on Dask.

The slow test runs a 1-trial study of one short hover mission per trial on a
2-worker LocalCluster, then resumes it to 2 trials (one new trial flown, the
first untouched) and judges the best gains against the defaults on a held-out
seed.
"""
import json
from pathlib import Path

import numpy as np
import pytest

from flightmath.params import ConfigError, load
from groundstation.control.flow_control import FlowGains
from groundstation.sweep import spec as sweep_spec
from groundstation.sweep.run import read_rows
from groundstation.tune import objective, spec

TINY = """
name = "tiny"
scenarios = ["hover_static"]
seeds = [0]
max_time_s = 12.0
timeout_s = 150.0
[mission]
hover_s = 2.0
[perturb.vehicle]
mass_scale = [0.99, 1.01]
[tune]
trials = 1
sampler_seed = 3
held_out_seeds = [7]
[tune.params]
kp_xy_n_s = [1.0, 2.5]
landing_k_1_s = {low = 10.0, high = 40.0, log = true}
"""


def tiny(tmp_path, text=TINY) -> Path:
    p = tmp_path / "tune.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit,key", [
    (("kp_xy_n_s = [1.0, 2.5]", "kp_xy = [1.0, 2.5]"), "tune.params.kp_xy"),
    (("kp_xy_n_s = [1.0, 2.5]", "kp_xy_n_s = [2.5, 1.0]"), "tune.params.kp_xy_n_s"),
    (("kp_xy_n_s = [1.0, 2.5]", "kp_xy_n_s = [-1.0, 2.5]"), "tune.params.kp_xy_n_s"),
    (("kp_xy_n_s = [1.0, 2.5]", "kp_xy_n_s = [1.0, nan]"), "tune.params.kp_xy_n_s.high"),
    (("log = true", "log = 1"), "tune.params.landing_k_1_s.log"),
    (("held_out_seeds = [7]", "held_out_seeds = [0, 7]"), "tune.held_out_seeds"),
    (("held_out_seeds = [7]", ""), "tune.held_out_seeds"),
    (("trials = 1", "trials = 0"), "tune.trials"),
    (("[tune", "[tuning"), "tune"),
])
def test_a_bad_tune_file_names_the_key(tmp_path, edit, key):
    with pytest.raises(ConfigError) as e:
        spec.load(tiny(tmp_path, TINY.replace(*edit)))
    assert e.value.key == key, str(e.value)
    assert str(tmp_path / "tune.toml") in str(e.value)


def test_axis_parameters_set_their_axes_and_the_rest_stay_default(tmp_path):
    t = spec.load(tiny(tmp_path, TINY.replace("[tune]", "[gains]\nki_n = [0.1, 0.2, 0.3]\n[tune]")))
    g = t.gains_of({"kp_xy_n_s": 2.0, "landing_k_1_s": 12.0})
    d = FlowGains()
    assert g["kp_n_s"] == [2.0, 2.0, d.kp_n_s[2]]          # x and y searched together, z kept
    assert g["ki_n"] == [0.1, 0.2, 0.3]                      # the sweep file's [gains]
    assert g["landing_k_1_s"] == 12.0
    flown = sweep_spec.loads(t.sweep_text(g), base=tmp_path).gains
    assert flown == g                                        # what a trial's sweep flies


def test_the_objective_counts_a_failure_at_its_speed():
    rows = [{"status": "ok", "touched_down": True, "touchdown_rel_speed_m_s": 0.1, "hover_drift_m": 0.02},
            {"status": "ok", "touched_down": True, "touchdown_rel_speed_m_s": 0.2, "hover_drift_m": 0.04},
            {"status": "ok", "touched_down": False, "touchdown_rel_speed_m_s": None, "hover_drift_m": 0.06},
            {"status": "failed", "touched_down": None, "touchdown_rel_speed_m_s": None}]
    m = objective.metrics(rows, failure_speed_m_s=1.0, drift_weight=2.0)
    # Sorted speeds 0.1, 0.2, 1, 1: the 95th percentile sits at rank 0.95 * 3 = 2.85, between
    # the two failures, so it is 1.0; median drift of 0.02, 0.04, 0.06 is 0.04.
    assert m["failures"] == 2 and m["missions"] == 4
    assert m["p95_touchdown_m_s"] == pytest.approx(1.0)
    assert m["median_touchdown_m_s"] == pytest.approx(0.6)
    assert m["objective"] == pytest.approx(1.0 + 2.0 * 0.04)
    soft = objective.metrics(rows[:2], failure_speed_m_s=1.0, drift_weight=0.0)
    assert soft["p95_touchdown_m_s"] == pytest.approx(0.1 + 0.95 * 0.1)   # rank 0.95 of two
    with pytest.raises(ValueError):
        objective.metrics([], 1.0, 1.0)


@pytest.mark.slow
def test_a_tiny_study_resumes_and_is_judged_on_held_out_seeds(tmp_path):
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from groundstation.tune.run import run_tune, trial_metrics
    f, out = tiny(tmp_path), tmp_path / "study"
    first = run_tune(f, out, workers=2, held_out=False, progress=False)
    assert first["trials"] == 1 and "held_out" not in first
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("trials/*/rows/*.parquet")}
    assert len(stamps) == 1
    for m in trial_metrics(out):                 # each trial flew the values it was given
        mission = json.loads(next((out / "trials" / f"{m['trial']:04d}").glob(
            "missions/*/mission.json")).read_text())
        assert mission["gains"]["kp_n_s"][:2] == [m["values"]["kp_xy_n_s"]] * 2
        assert mission["gains"]["landing_k_1_s"] == m["values"]["landing_k_1_s"]
        row = read_rows(out / "trials" / f"{m['trial']:04d}")[0]
        assert row["status"] == "ok" and m["median_hover_drift_m"] == row["hover_drift_m"]

    again = run_tune(f, out, workers=2, trials=2, progress=False)     # resume: one more trial
    assert again["trials"] == 2
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps        # the first not flown again
    assert len(list(out.glob("trials/*/rows/*.parquet"))) == 2
    study = optuna.load_study(study_name="tiny",
                              storage=JournalStorage(JournalFileBackend(str(out / "study.journal"))))
    assert [t.state.name for t in study.trials] == ["COMPLETE"] * 2
    scores = {m["trial"]: m["objective"] for m in trial_metrics(out)}
    assert again["best_trial"] == min(scores, key=scores.get)
    tuned = load(out / "tuned_gains.toml", FlowGains)                 # a --gains file
    best = study.best_trial.params
    assert tuned.kp_n_s[:2] == pytest.approx((best["kp_xy_n_s"],) * 2)
    assert tuned.landing_k_1_s == pytest.approx(best["landing_k_1_s"])
    held = again["held_out"]
    assert held["tuned"]["missions"] == held["default"]["missions"] == 1
    judged = {k: json.loads(next(Path(v["folder"]).glob("missions/*/mission.json")).read_text())
              for k, v in held.items()}
    assert judged["default"]["gains"] == {} and judged["tuned"]["gains"]["kp_n_s"][:2] == [best["kp_xy_n_s"]] * 2
    assert judged["default"]["seed"] == judged["tuned"]["seed"] == 7
    assert judged["default"]["draws"] == judged["tuned"]["draws"]     # the same world for both
    page = (out / "report.html").read_text()
    assert "history.png" in page and "held_out.png" in page
    assert np.isfinite(again["best_objective"])
