"""``groundstation tune``: Optuna (TPE) searches the flow-law gains; each trial is a sweep.

The output folder::

    DIR/tune.toml               the tune file as read (a rerun must name the same one)
    DIR/study.journal           the Optuna study (JournalFileBackend): a rerun resumes it
    DIR/trials/NNNN/            each trial's sweep (groundstation.sweep layout: rows, missions)
    DIR/held_out/tuned-*/       the best gains on the held-out seeds
    DIR/held_out/default/       the default gains on the same missions
    DIR/tuned_gains.toml        the best trial's gains: groundstation sitl --gains DIR/tuned_gains.toml
    DIR/result.json, report.html, *.png

A trial asks the sampler for values (:mod:`.spec`), flies the tune file's missions
with them as a sweep on the Dask cluster (one ``LocalCluster`` for the whole
study, or ``--scheduler``), scores the rows (:mod:`.objective`) and tells the
study.  A trial interrupted mid-sweep is finished on the next run (its sweep
skips the missions already flown), so resuming loses at most the missions in
flight.  The sampler is seeded with ``sampler_seed`` plus the trials already
told, so the same tune file and machine-independent lockstep missions give the
same study.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from flightmath import atomic_file

from . import spec as spec_mod
from .objective import metrics
from .trials import trial_folder, trial_metrics, write_metrics  # noqa: F401  (trial_metrics re-exported)


def _claim_folder(out: Path, tune: spec_mod.TuneSpec) -> None:
    out.mkdir(parents=True, exist_ok=True)
    kept = out / "tune.toml"
    if kept.is_file() and kept.read_text() != tune.text:
        raise ValueError(f"{out} holds another study ({kept} differs from {tune.source}): "
                         "resume with the same file (--trials N to extend it), or use another --out")
    if not kept.is_file():
        atomic_file.write_text(kept, tune.text)


def _study(out: Path, tune: spec_mod.TuneSpec):
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    study = optuna.create_study(study_name=tune.name, storage=storage, load_if_exists=True,
                                direction="minimize")
    told = sum(t.state.is_finished() for t in study.trials)
    study.sampler = optuna.samplers.TPESampler(seed=tune.fields.sampler_seed + told)
    return study


def distributions(tune: spec_mod.TuneSpec) -> dict:
    from optuna.distributions import FloatDistribution
    return {p.name: FloatDistribution(p.low, p.high, log=p.log) for p in tune.params}


def score(tune: spec_mod.TuneSpec, rows: list[dict]) -> dict:
    return metrics(rows, tune.fields.failure_speed_m_s, tune.fields.drift_weight)


def _fly(sweep, folder: Path, scheduler: str) -> dict:
    from groundstation.sweep.run import read_rows, run_sweep
    run_sweep(sweep, folder, scheduler=scheduler, progress=False, report=False)
    rows = read_rows(folder)
    if len(rows) != len(sweep.missions()):
        raise RuntimeError(f"{folder}: {len(rows)} rows for {len(sweep.missions())} missions")
    return rows


def _evaluate(tune, study, trial_number: int, values: dict, out: Path, scheduler: str) -> dict:
    gains = tune.gains_of(values)
    rows = _fly(tune.sweep(gains), trial_folder(out, trial_number), scheduler)
    m = {**score(tune, rows), "trial": trial_number, "values": values, "gains": gains}
    write_metrics(out, m)
    study.tell(trial_number, m["objective"])
    return m


def _cluster(scheduler: str | None, workers: int | None):
    if scheduler:
        return scheduler, None
    from dask.distributed import LocalCluster
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                           processes=True, dashboard_address=None, silence_logs=40)
    return cluster.scheduler_address, cluster


def run_tune(tune_file, out: str | Path, scheduler: str | None = None, workers: int | None = None,
             trials: int | None = None, held_out: bool = True, progress: bool = True) -> dict:
    """Run (or resume) the study to ``trials`` finished trials, then judge the best gains."""
    from optuna.trial import TrialState
    from tqdm import tqdm
    tune = tune_file if isinstance(tune_file, spec_mod.TuneSpec) else spec_mod.load(tune_file)
    out = Path(out).resolve()
    _claim_folder(out, tune)
    target = trials if trials is not None else tune.fields.trials
    if target < 1:
        raise ValueError(f"--trials: expected at least 1, got {target}")
    start = time.monotonic()
    address, cluster = _cluster(scheduler, workers)
    try:
        study = _study(out, tune)
        done = [t for t in study.trials if t.state == TrialState.COMPLETE]
        bar = tqdm(total=target, initial=min(len(done), target), unit="trial", desc="tune",
                   disable=not progress, dynamic_ncols=True)
        # A trial a previous run left mid-sweep: finish it with the values it was given.
        for t in study.trials:
            if t.state == TrialState.RUNNING:
                _evaluate(tune, study, t.number, t.params, out, address)
                bar.update(1)
        while sum(t.state == TrialState.COMPLETE for t in study.trials) < target:
            study = _study(out, tune)                    # reseeded by the count told
            trial = study.ask(distributions(tune))
            m = _evaluate(tune, study, trial.number, trial.params, out, address)
            bar.update(1)
            bar.set_postfix_str(f"last {m['objective']:.3f}, best {study.best_value:.3f}")
        bar.close()
        study = _study(out, tune)
        best = study.best_trial
        tuned = tune.gains_of(best.params)
        _write_gains(out / "tuned_gains.toml", tuned, tune, best)
        result = {"study": tune.name, "out": str(out), "trials": len(study.trials),
                  "best_trial": best.number, "best_objective": best.value,
                  "best_values": best.params, "tuned_gains": str(out / "tuned_gains.toml"),
                  "best_trial_metrics": next((
                      {k: m[k] for k in ("missions", "failures", "p95_touchdown_m_s",
                                         "median_hover_drift_m")}
                      for m in trial_metrics(out) if m["trial"] == best.number), None)}
        if held_out:
            result["held_out"] = judge(tune, tuned, out, address)
    finally:
        if cluster is not None:
            cluster.close()
    result["wall_s"] = round(time.monotonic() - start, 1)
    atomic_file.write_text(out / "result.json", json.dumps(result, indent=1, default=str) + "\n")
    from .report import build_report
    result["report"] = str(build_report(out, result, tune.fields.failure_speed_m_s))
    return result


def judge(tune: spec_mod.TuneSpec, tuned: dict, out: Path, scheduler: str) -> dict:
    """The tuned gains and the defaults (the tune file's [gains], else FlowGains()) on the
    held-out seeds: the same missions, perturbations and all, for both."""
    import hashlib
    digest = hashlib.sha256(json.dumps(tuned, sort_keys=True).encode()).hexdigest()[:10]
    seeds = tune.held_out_seeds
    res = {}
    for name, gains, folder in (("tuned", tuned, out / "held_out" / f"tuned-{digest}"),
                                ("default", tune.base_gains, out / "held_out" / "default")):
        rows = _fly(tune.sweep(gains, seeds), folder, scheduler)
        res[name] = {**score(tune, rows), "folder": str(folder)}
    return res


def _write_gains(path: Path, gains: dict, tune, best) -> None:
    import tomlkit
    from flightmath.params import from_dict, to_dict
    from groundstation.control.flow_control import FlowGains
    full = to_dict(from_dict(gains, FlowGains, source=str(path)))
    doc = tomlkit.document()
    doc.add(tomlkit.comment(f"groundstation tune: study {tune.name!r}, trial {best.number}, "
                            f"objective {best.value:.4f} ({tune.source})"))
    doc.add(tomlkit.comment("fly them: groundstation sitl --gains " + str(path)))
    for k, v in full.items():
        doc[k] = v
    atomic_file.write_text(path, tomlkit.dumps(doc))


def main(args) -> int:
    """Exit 0 when the study finished (and was judged), 2 on a bad file or folder."""
    import sys
    try:
        result = run_tune(args.tune, args.out, scheduler=args.scheduler, workers=args.workers,
                          trials=args.trials, held_out=not args.no_held_out,
                          progress=not args.no_progress)
    except ValueError as exc:
        print(f"groundstation tune: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"groundstation tune: interrupted; the same command resumes the study in {args.out}",
              file=sys.stderr)
        return 130
    print(json.dumps(result, default=str))
    return 0
