"""The sweep file: which missions to fly and which world perturbations to draw.

A sweep TOML (``configs/sweeps/example.toml``) is loaded strictly, with the
:mod:`flightmath.params` conventions: an unknown key, a wrong type, a value out
of range or a range whose low end is above its high end is a
:class:`~flightmath.params.ConfigError` naming the file and the dotted key::

    name = "robustness"
    scenarios = ["land_sine", "land_static"]     # built-in names or folders (relative to this file)
    seeds = {start = 0, count = 100}             # or a list: seeds = [3, 7, 11]
    max_time_s = 120.0                           # simulated-time limit of one mission (lockstep)
    timeout_s = 900.0                            # wall-clock limit; past it the mission is killed

    [mission]                                    # optional: the same overrides of every scenario's
    hover_s = 5.0                                #   mission.toml (the ground station's mission)

    [gains]                                      # optional: the flow-law gains the ground station
    landing_k_1_s = 20.0                         #   flies (FlowGains fields; the rest default)

    [perturb.vehicle]                            # every perturbation is a range [low, high],
    mass_scale = [0.9, 1.1]                      #   drawn uniformly per mission from its seed
    ...

Every perturbation is optional: one left out stays at the nominal value.  The
emulator flies the perturbed files; the ground station keeps its nominal
vehicle model (the point of a sweep is robustness to model error).

Two tables take keys of the emulator's own schemas instead of fixed ones:
``[perturb.camera.effects]`` (:class:`firmware_sim.world.camera.EffectsParams`:
any number field, e.g. ``noise_sigma_grey = [0, 6]``) and ``[perturb.wind]``
(the ``wind`` table of :class:`firmware_sim.world.world.WorldParams`, i.e.
:class:`firmware_sim.world.wind.WindParams`: e.g. ``wind_speed_6m_m_s = [0, 3]`` for the
gusts; see :func:`wind_schema`), which also takes ``steady_speed_m_s`` and
``steady_from_deg``: the steady wind as a horizontal speed and the bearing it blows from.
"""
from __future__ import annotations

import dataclasses
import hashlib
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import flowland_configs
from flightmath.params import ConfigError, from_dict, read_text, spec


def span(*, ge=None, gt=None, le=None, lt=None, unit: str = "", doc: str = ""):
    """A perturbation range ``[low, high]`` (default: not perturbed)."""
    return spec((), length=2, ge=ge, gt=gt, le=le, lt=lt, unit=unit, doc=doc)


def _check_spans(obj) -> None:
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.metadata.get("length") == 2 and len(v) == 2 and v[0] > v[1]:
            raise ConfigError("", f.name, f"range [{v[0]}, {v[1]}]: low end above high end")


@dataclass(frozen=True)
class VehiclePerturb:
    """The emulated airframe and rotors (``vehicle.toml``); the ground station keeps the nominal."""
    mass_scale: tuple[float, ...] = span(gt=0.1, le=10.0, doc="x airframe.mass_kg")
    inertia_scale: tuple[float, ...] = span(gt=0.1, le=10.0, doc="x airframe.inertia_kg_m2 (all axes)")
    thrust_coeff_scale: tuple[float, ...] = span(gt=0.1, le=10.0, doc="x rotors.thrust_coeff (b)")
    torque_coeff_scale: tuple[float, ...] = span(gt=0.1, le=10.0, doc="x rotors.torque_coeff (kappa)")
    motor_time_constant_s: tuple[float, ...] = span(gt=0.0, le=1.0, unit="s",
                                                    doc="rotors.time_constant_s")
    __post_init__ = _check_spans


@dataclass(frozen=True)
class SensorsPerturb:
    """The emulated sensor chips (``sensors.toml``)."""
    noise_scale: tuple[float, ...] = span(ge=0.0, le=100.0,
                                          doc="x every white-noise level: gyro, accel, mag, sonar")
    gyro_bias_std_scale: tuple[float, ...] = span(ge=0.0, le=50.0,
                                                  doc="x imu.gyro_bias_init_std_rad_s (turn-on bias)")
    accel_bias_std_scale: tuple[float, ...] = span(ge=0.0, le=50.0,
                                                   doc="x imu.accel_bias_init_std_m_s2")
    mag_offset_error_gauss: tuple[float, ...] = span(ge=-0.5, le=0.5, unit="G",
                                                     doc="added to mag.offset_xi_gauss, each axis: "
                                                         "a hard-iron offset the calibration missed")
    __post_init__ = _check_spans


@dataclass(frozen=True)
class RadioPerturb:
    """The emulated XBee pair (``firmware-sim --latency-ms/--byte-loss/--bit-flip``)."""
    latency_ms: tuple[float, ...] = span(ge=0.0, le=2000.0, unit="ms")
    byte_loss: tuple[float, ...] = span(ge=0.0, le=0.5, doc="probability per byte")
    bit_flip: tuple[float, ...] = span(ge=0.0, le=0.5, doc="probability per byte")
    __post_init__ = _check_spans


@dataclass(frozen=True)
class VideoPerturb:
    latency_ms: tuple[float, ...] = span(ge=0.0, le=1000.0, unit="ms",
                                         doc="analog link + capture (nominal 40 ms)")
    __post_init__ = _check_spans


@dataclass(frozen=True)
class DeckPerturb:
    """The scenario's deck motion (``[platform]`` of its world.toml)."""
    amplitude_scale: tuple[float, ...] = span(ge=0.0, le=10.0,
                                              doc="x amplitude_m (sine), max_amplitude_m (sum_of_sines)")
    frequency_scale: tuple[float, ...] = span(ge=0.0, le=10.0,
                                              doc="x frequency_hz (sine), max_frequency_hz (sum_of_sines)")
    speed_scale: tuple[float, ...] = span(ge=0.0, le=10.0, doc="x velocity_ned_m_s (horizontal)")
    base_height_m: tuple[float, ...] = span(ge=0.0, le=20.0, unit="m",
                                            doc="deck top above the floor (amplitudes are capped "
                                                "so the deck stays above the floor)")
    __post_init__ = _check_spans


@dataclass(frozen=True)
class InitialPerturb:
    """Where the vehicle starts (``[initial]`` of the scenario's world.toml)."""
    position_offset_m: tuple[float, ...] = span(ge=-100.0, le=100.0, unit="m",
                                                doc="added to north and to east, each drawn")
    yaw_deg: tuple[float, ...] = span(ge=-180.0, le=180.0, unit="deg", doc="added to the yaw")
    __post_init__ = _check_spans


@dataclass(frozen=True)
class CameraPerturb:
    """What the camera sees: a scene file, library surfaces, effect levels."""
    scenes: tuple[str, ...] = spec((), doc='scene files: "scenario" (its own scene.toml, or none), '
                                          'a name in configs/scenes/, or a path (relative to the sweep file)')
    floor_surfaces: tuple[str, ...] = spec((), doc="library surfaces for the floor (configs/surfaces), "
                                                  'or "procedural"')
    deck_surfaces: tuple[str, ...] = spec((), doc="library surfaces for the deck")


@dataclass(frozen=True)
class Perturb:
    vehicle: VehiclePerturb = VehiclePerturb()
    sensors: SensorsPerturb = SensorsPerturb()
    radio: RadioPerturb = RadioPerturb()
    video: VideoPerturb = VideoPerturb()
    deck: DeckPerturb = DeckPerturb()
    initial: InitialPerturb = InitialPerturb()
    camera: CameraPerturb = CameraPerturb()


@dataclass(frozen=True)
class Seeds:
    count: int = spec(ge=1, le=1_000_000)
    start: int = spec(0, ge=0, le=2**31 - 1)


@dataclass(frozen=True)
class SweepFields:
    """The fixed keys of a sweep file (``seeds``, ``mission`` and the generic tables apart)."""
    scenarios: tuple[str, ...] = spec(doc="built-in scenario names or folders")
    name: str = spec("sweep")
    max_time_s: float = spec(120.0, gt=0.0, le=3600.0, unit="s", doc="simulated-time limit")
    timeout_s: float = spec(900.0, gt=0.0, le=86400.0, unit="s", doc="wall-clock limit per mission")
    perturb: Perturb = Perturb()


@dataclass(frozen=True)
class GenericRange:
    """One range of a schema-keyed table (``[perturb.camera.effects]``, ``[perturb.wind]``)."""
    low: float
    high: float
    integer: bool = False


@dataclass(frozen=True)
class SweepSpec:
    source: str
    name: str
    scenarios: tuple[str, ...]          # as written
    scenario_dirs: tuple[Path, ...]     # resolved
    seeds: tuple[int, ...]
    max_time_s: float
    timeout_s: float
    mission: dict                       # overrides of mission.toml
    perturb: Perturb
    scene_files: tuple[str, ...]        # resolved: "scenario" or an absolute path
    effects: dict                       # key -> GenericRange or [GenericRange] (vector field)
    wind: dict
    text: str                           # the file as read (its hash names the sweep)
    gains: dict = field(default_factory=dict)   # [gains]: FlowGains fields the ground station flies

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def missions(self) -> list[tuple[str, int]]:
        """(scenario as written, seed) of every mission, scenario-major."""
        return [(s, seed) for s in self.scenarios for seed in self.seeds]


# [perturb.wind] keys of the sweep's own besides the schema's: the steady wind as a speed and
# the bearing it blows from (0 = from the north, 90 = from the east), horizontal.
STEADY_POLAR = {"steady_speed_m_s": dict(ge=0.0, le=30.0), "steady_from_deg": dict(ge=-360.0, le=360.0)}


def wind_schema():
    """The wind table's schema, once :class:`WorldParams` has a ``wind`` field (being added
    alongside this sweep); None before.  THE WIND HOOK: ``[perturb.wind]`` is refused while
    this is None, and :func:`groundstation.sweep.draw.apply_world` writes the drawn keys
    into the world's ``[wind]`` table once it is not."""
    from firmware_sim.world.world import WorldParams
    hints = typing.get_type_hints(WorldParams)
    tp = hints.get("wind")
    return tp if tp is not None and dataclasses.is_dataclass(tp) else None


def _generic_ranges(raw, schema, source: str, key: str) -> dict:
    """``[perturb.camera.effects]`` / ``[perturb.wind]``: keys of ``schema``'s number (and number
    vector) fields, each a range, or for a vector field a list of ranges (one per element)."""
    if not isinstance(raw, dict):
        raise ConfigError(source, key, f"expected a table, got {type(raw).__name__}")
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    out = {}
    for name, value in raw.items():
        k = f"{key}.{name}"
        if name not in fields:
            raise ConfigError(source, k, f"unknown key (known keys: {', '.join(sorted(fields))})")
        tp, meta = hints[name], dict(fields[name].metadata)
        if tp in (int, float):
            out[name] = _one_range(value, tp is int, meta, source, k)
        elif typing.get_origin(tp) is tuple and typing.get_args(tp)[0] in (int, float):
            n = meta.get("length")
            if not (isinstance(value, list) and all(isinstance(v, list) for v in value)):
                raise ConfigError(source, k, f"a vector field: expected a list of {n or 'some'} "
                                             f"ranges [[low, high], ...], got {value!r}")
            if n is not None and len(value) != n:
                raise ConfigError(source, k, f"expected {n} ranges, got {len(value)}")
            integer = typing.get_args(tp)[0] is int
            out[name] = [_one_range(v, integer, meta, source, f"{k}[{i}]") for i, v in enumerate(value)]
        else:
            raise ConfigError(source, k, "not a number field: only numbers can be drawn from a range")
    return out


def _one_range(value, integer: bool, meta: dict, source: str, key: str) -> GenericRange:
    kind = "integers" if integer else "numbers"
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            and (not integer or all(isinstance(v, int) for v in value))):
        raise ConfigError(source, key, f"expected a range [low, high] of two {kind}, got {value!r}")
    lo, hi = value
    if lo > hi:
        raise ConfigError(source, key, f"range [{lo}, {hi}]: low end above high end")
    checks = (("gt", lambda v, b: v > b), ("ge", lambda v, b: v >= b),
              ("lt", lambda v, b: v < b), ("le", lambda v, b: v <= b))
    for end in (lo, hi):
        for name, ok in checks:
            bound = meta.get(name)
            if bound is not None and not ok(end, bound):
                raise ConfigError(source, key, f"{end!r} is out of the field's range "
                                               f"(expected {name} {bound})")
    return GenericRange(float(lo), float(hi), integer)


def parse_seeds(raw, source: str, key: str = "seeds") -> tuple[int, ...]:
    """``{start = N, count = M}`` or a list of distinct integers; errors name ``key``."""
    if isinstance(raw, dict):
        s = from_dict(raw, Seeds, source=source, prefix=key + ".")
        return tuple(range(s.start, s.start + s.count))
    if isinstance(raw, list) and raw:
        for i, v in enumerate(raw):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 2**31 - 1:
                raise ConfigError(source, f"{key}[{i}]", f"expected an integer >= 0, got {v!r}")
        if len(set(raw)) != len(raw):
            raise ConfigError(source, key, "a seed is listed twice")
        return tuple(raw)
    raise ConfigError(source, key, "expected {start = N, count = M} or a non-empty list of "
                                   f"integers, got {raw!r}")


def _scenario_dir(name: str, base: Path, source: str, key: str) -> Path:
    candidate = base / name
    try:
        return flowland_configs.scenario(candidate if candidate.is_dir() else name).resolve()
    except ValueError as exc:
        raise ConfigError(source, key, str(exc)) from None


def _mission_overrides(raw, scenario_dirs, source: str) -> dict:
    from groundstation.mission import MissionParams
    if not isinstance(raw, dict):
        raise ConfigError(source, "mission", f"expected a table, got {type(raw).__name__}")
    for d in scenario_dirs:     # every scenario's mission with the overrides must load
        base = tomllib.loads((d / "mission.toml").read_text())
        try:
            from_dict({**base, **raw}, MissionParams, source=source, prefix="mission.")
        except ConfigError as exc:
            raise ConfigError(source, exc.key, f"{exc.problem} (scenario {d.name})") from None
    return dict(raw)


def _gains(raw, source: str) -> dict:
    """The sweep's [gains] table: any FlowGains fields (the rest stay the defaults), checked."""
    from groundstation.control.flow_control import FlowGains
    if not isinstance(raw, dict):
        raise ConfigError(source, "gains", f"expected a table, got {type(raw).__name__}")
    from_dict(raw, FlowGains, source=source, prefix="gains.")
    return {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in raw.items()}


def _scene_file(name: str, base: Path, source: str, key: str) -> str:
    if name == "scenario":
        return name
    for p in (base / name, flowland_configs.DIR / "scenes" / name,
              flowland_configs.DIR / "scenes" / f"{name}.toml"):
        if p.is_file():
            from firmware_sim.world.camera import load_scene
            try:
                load_scene(p)
            except ConfigError as exc:
                raise ConfigError(source, key, f"scene {p}: {exc}") from None
            return str(p.resolve())
    raise ConfigError(source, key, f"no scene file {name!r} (beside the sweep file, or in "
                                   f"{flowland_configs.DIR / 'scenes'})")


def _surfaces(names, source: str, key: str) -> None:
    from firmware_sim.world.camera.scene import surface_library
    lib = surface_library()
    for i, n in enumerate(names):
        n = n.removeprefix("library:")
        if n not in lib and n != "procedural":
            raise ConfigError(source, f"{key}[{i}]", f"no surface {n!r} in the library "
                                                     f"(have: {', '.join(sorted(lib))})")


def loads(text: str, source: str = "<sweep>", base: Path | None = None) -> SweepSpec:
    """Parse a sweep file's text; ``base``: the folder relative paths start from."""
    base = Path(base) if base is not None else Path.cwd()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<syntax>", str(exc)) from None
    data = dict(data)
    if "seeds" not in data:
        raise ConfigError(source, "seeds", "missing; expected {start = N, count = M} or a list")
    seeds = parse_seeds(data.pop("seeds"), source)
    mission_raw = data.pop("mission", {})
    gains = _gains(data.pop("gains", {}), source)
    perturb_raw = dict(data.get("perturb", {})) if isinstance(data.get("perturb"), dict) else None
    effects_raw = wind_raw = None
    if perturb_raw is not None:
        wind_raw = perturb_raw.pop("wind", None)
        cam = perturb_raw.get("camera")
        if isinstance(cam, dict) and "effects" in cam:
            cam = dict(cam)
            effects_raw = cam.pop("effects")
            perturb_raw["camera"] = cam
        data["perturb"] = perturb_raw
    fields = from_dict(data, SweepFields, source=source)
    if not fields.scenarios:
        raise ConfigError(source, "scenarios", "expected at least one scenario")
    dirs = tuple(_scenario_dir(s, base, source, f"scenarios[{i}]") for i, s in enumerate(fields.scenarios))
    if len(set(fields.scenarios)) != len(fields.scenarios):
        raise ConfigError(source, "scenarios", "a scenario is listed twice")
    mission = _mission_overrides(mission_raw, dirs, source)
    cam = fields.perturb.camera
    scenes = tuple(_scene_file(s, base, source, f"perturb.camera.scenes[{i}]")
                   for i, s in enumerate(cam.scenes))
    _surfaces(cam.floor_surfaces, source, "perturb.camera.floor_surfaces")
    _surfaces(cam.deck_surfaces, source, "perturb.camera.deck_surfaces")
    from firmware_sim.world.camera import EffectsParams
    effects = ({} if effects_raw is None
               else _generic_ranges(effects_raw, EffectsParams, source, "perturb.camera.effects"))
    wind = {}
    if wind_raw is not None:
        schema = wind_schema()
        if schema is None:
            raise ConfigError(source, "perturb.wind", "this emulator's world schema "
                              "(firmware_sim.world.world.WorldParams) has no wind table yet")
        wind_raw = dict(wind_raw) if isinstance(wind_raw, dict) else wind_raw
        polar = {}
        if isinstance(wind_raw, dict):
            for name, meta in STEADY_POLAR.items():
                if name in wind_raw:
                    polar[name] = _one_range(wind_raw.pop(name), False, meta, source, f"perturb.wind.{name}")
            if polar and "steady_ned_m_s" in wind_raw:
                raise ConfigError(source, "perturb.wind.steady_ned_m_s", "give the steady wind either "
                                  "as steady_ned_m_s or as steady_speed_m_s / steady_from_deg, not both")
        wind = {**polar, **_generic_ranges(wind_raw, schema, source, "perturb.wind")}
    return SweepSpec(source=source, name=fields.name, scenarios=fields.scenarios, scenario_dirs=dirs,
                     seeds=seeds, max_time_s=fields.max_time_s, timeout_s=fields.timeout_s,
                     mission=mission, perturb=fields.perturb, scene_files=scenes,
                     effects=effects, wind=wind, text=text, gains=gains)


def load(path: str | Path) -> SweepSpec:
    """Read a sweep file; ConfigError names the file and the key."""
    path = Path(path)
    return loads(read_text(path), source=str(path), base=path.resolve().parent)
