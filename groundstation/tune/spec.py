"""The tune file: a sweep file (:mod:`groundstation.sweep.spec`) with a ``[tune]`` table.

::

    name = "landing"
    scenarios = ["land_sine", "land_sum_of_sines"]
    seeds = {start = 0, count = 4}          # every trial flies these missions
    max_time_s = 60.0
    [perturb.vehicle]                       # ... any sweep perturbations
    mass_scale = [0.97, 1.03]

    [tune]
    trials = 50
    sampler_seed = 0
    held_out_seeds = {start = 1000, count = 50}   # the judgement, per scenario: never tuned on
    failure_speed_m_s = 1.0     # a mission that does not land counts as this touchdown speed
    drift_weight = 1.0          # objective = p95 touchdown speed + drift_weight * median drift

    [tune.params]               # the gains searched: [low, high] (uniform) or
    kp_xy_n_s = [0.5, 3.0]      #   {low = , high = , log = true}
    landing_k_1_s = {low = 8.0, high = 64.0, log = true}

A searched name is a :class:`~groundstation.control.flow_control.FlowGains`
scalar field, or one of :data:`AXIS_PARAMS` for the per-axis vectors (x and y
share one value: the vehicle is symmetric).  The gains not searched keep the
sweep file's ``[gains]`` values, else the defaults.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import tomlkit

from flightmath.params import ConfigError, from_dict, read_text, spec
from groundstation.control.flow_control import FlowGains
from groundstation.sweep import spec as sweep_spec

# name -> (FlowGains vector field, indices it sets)
AXIS_PARAMS = {"kp_xy_n_s": ("kp_n_s", (0, 1)), "kp_z_n_s": ("kp_n_s", (2,)),
               "ki_xy_n": ("ki_n", (0, 1)), "ki_z_n": ("ki_n", (2,)),
               "integral_limit_xy_n": ("integral_limit_n", (0, 1)),
               "integral_limit_z_n": ("integral_limit_n", (2,))}
SCALAR_PARAMS = tuple(f.name for f in dataclasses.fields(FlowGains)
                      if not isinstance(f.default, tuple))


@dataclass(frozen=True)
class TuneFields:
    trials: int = spec(50, ge=1, le=100_000, doc="trials in the study")
    sampler_seed: int = spec(0, ge=0, le=2**31 - 1, doc="Optuna TPE sampler seed")
    failure_speed_m_s: float = spec(1.0, ge=0.0, le=100.0, unit="m/s",
                                    doc="the touchdown speed a failed mission counts as")
    drift_weight: float = spec(1.0, ge=0.0, le=1000.0, unit="1/s",
                               doc="weight of the median hover drift (m) in the objective")


@dataclass(frozen=True)
class Param:
    name: str
    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class TuneSpec:
    source: str
    name: str
    text: str                        # the tune file as read
    base: Path                       # folder the sweep's relative paths start from
    fields: TuneFields
    params: tuple[Param, ...]
    held_out_seeds: tuple[int, ...]
    base_gains: dict                 # the sweep file's [gains] (defaults for the rest)
    trial_sweep: sweep_spec.SweepSpec    # the missions every trial flies (with base gains)

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def gains_of(self, values: dict) -> dict:
        """A trial's values (name -> number) as the FlowGains fields they set, over the base."""
        out = {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in self.base_gains.items()}
        defaults = FlowGains()
        for name, v in values.items():
            if name in AXIS_PARAMS:
                field_name, idx = AXIS_PARAMS[name]
                vec = list(out.get(field_name, getattr(defaults, field_name)))
                for i in idx:
                    vec[i] = float(v)
                out[field_name] = vec
            else:
                out[name] = float(v)
        return out

    def sweep_text(self, gains: dict | None, seeds: tuple[int, ...] | None = None) -> str:
        """The sweep file of a trial (``gains``) or of the held-out judgement (``seeds``)."""
        doc = tomlkit.parse(self.text)
        doc.pop("tune", None)
        doc.pop("gains", None)
        if seeds is not None:
            doc["seeds"] = list(seeds)
        if gains:
            doc["gains"] = gains
        return tomlkit.dumps(doc)

    def sweep(self, gains: dict | None, seeds: tuple[int, ...] | None = None) -> sweep_spec.SweepSpec:
        return sweep_spec.loads(self.sweep_text(gains, seeds), source=self.source, base=self.base)


def _param(name: str, raw, source: str) -> Param:
    key = f"tune.params.{name}"
    if name not in AXIS_PARAMS and name not in SCALAR_PARAMS:
        known = ", ".join(sorted((*AXIS_PARAMS, *SCALAR_PARAMS)))
        raise ConfigError(source, key, f"not a gain that can be tuned (one of: {known})")
    log = False
    if isinstance(raw, dict):
        extra = set(raw) - {"low", "high", "log"}
        if extra or not {"low", "high"} <= set(raw):
            raise ConfigError(source, key, "expected {low = , high = } and optionally log = true")
        low, high, log = raw["low"], raw["high"], raw.get("log", False)
        if not isinstance(log, bool):
            raise ConfigError(source, key + ".log", f"expected true or false, got {log!r}")
    elif isinstance(raw, list) and len(raw) == 2:
        low, high = raw
    else:
        raise ConfigError(source, key, f"expected [low, high] or a table, got {raw!r}")
    for end, v in (("low", low), ("high", high)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(source, f"{key}.{end}", f"expected a finite number, got {v!r}")
    if not low < high:
        raise ConfigError(source, key, f"low {low} must be below high {high}")
    if log and low <= 0:
        raise ConfigError(source, key, f"a log range must be positive, got low {low}")
    return Param(name, float(low), float(high), log)


def loads(text: str, source: str = "<tune>", base: Path | None = None) -> TuneSpec:
    base = Path(base) if base is not None else Path.cwd()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<syntax>", str(exc)) from None
    raw = data.get("tune")
    if not isinstance(raw, dict):
        raise ConfigError(source, "tune", "missing: a tune file is a sweep file with a [tune] table")
    raw = dict(raw)
    params_raw = raw.pop("params", None)
    if not isinstance(params_raw, dict) or not params_raw:
        raise ConfigError(source, "tune.params", "expected a table of at least one gain to search")
    if "held_out_seeds" not in raw:
        raise ConfigError(source, "tune.held_out_seeds",
                          "missing: the seeds the tuned gains are judged on ({start = N, count = M})")
    held_out = sweep_spec.parse_seeds(raw.pop("held_out_seeds"), source, "tune.held_out_seeds")
    fields = from_dict(raw, TuneFields, source=source, prefix="tune.")
    params = tuple(_param(k, v, source) for k, v in params_raw.items())
    doc = tomlkit.parse(text)
    doc.pop("tune")
    trial = sweep_spec.loads(tomlkit.dumps(doc), source=source, base=base)
    overlap = sorted(set(held_out) & set(trial.seeds))
    if overlap:
        raise ConfigError(source, "tune.held_out_seeds",
                          f"seeds {overlap[:5]} are also trial seeds: held-out means never tuned on")
    out = TuneSpec(source=source, name=trial.name, text=text, base=base, fields=fields,
                   params=params, held_out_seeds=held_out, base_gains=dict(trial.gains),
                   trial_sweep=trial)
    for p in params:       # both ends must be gains the ground station accepts
        for v in (p.low, p.high):
            try:
                from_dict(out.gains_of({p.name: v}), FlowGains, source=source, prefix="tune.params.")
            except ConfigError as exc:
                raise ConfigError(source, f"tune.params.{p.name}",
                                  f"{v:g} is not an acceptable gain ({exc.problem})") from None
    return out


def load(path: str | Path) -> TuneSpec:
    path = Path(path)
    return loads(read_text(path), source=str(path), base=path.resolve().parent)
