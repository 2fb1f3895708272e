"""One mission's folder: the drawn perturbations written into copies of the TOML files.

:func:`plan` is pure (no file is touched): the mission's id, its ``mission.json`` and
the text of every file, as ``{relative path: text}``.  The folder it describes::

    mission.json            seed, limits, radio and video latency, the draws
    config/                 the emulator's --config-dir: vehicle, sensors (perturbed),
                            firmware, camera (nominal copies), world (= scenario/world.toml)
    scenario/               what `groundstation sitl --scenario` reads: world.toml (deck
                            motion, start pose, wind perturbed), mission.toml (the sweep's
                            [mission] overrides), scene.toml (drawn scene / surfaces / effects)

Files are edited with tomlkit, so comments and layout of the originals stay.  The
ground station's own vehicle model is never among them: it flies the nominal one.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import tomlkit

import flowland_configs

from .draw import draw
from .spec import SweepSpec, wind_schema

CONFIGS = flowland_configs.DIR
NOMINAL_VIDEO_LATENCY_MS = 40.0     # groundstation.sitl.run's default


def mission_id(scenario: str, seed: int) -> str:
    return f"{Path(scenario).name}-seed{seed}"


def _table(doc, dotted: str):
    node = doc
    for part in dotted.split("."):
        if part not in node:
            node[part] = tomlkit.table()
        node = node[part]
    return node


def _num(v: float):
    """A float as TOML writes it well (no 0.30000000000000004)."""
    return float(f"{v:.10g}")


def _scale(node, key: str, factor: float, default) -> None:
    value = node.get(key, default)
    if isinstance(value, list):
        node[key] = [_num(float(x) * factor) for x in value]
    else:
        node[key] = _num(float(value) * factor)


def vehicle_toml(draws: dict, text: str | None = None) -> str:
    doc = tomlkit.parse(text if text is not None else (CONFIGS / "vehicle.toml").read_text())
    air, rot = _table(doc, "airframe"), _table(doc, "rotors")
    if "vehicle.mass_scale" in draws:
        _scale(air, "mass_kg", draws["vehicle.mass_scale"], None)
    if "vehicle.inertia_scale" in draws:
        _scale(air, "inertia_kg_m2", draws["vehicle.inertia_scale"], None)
    if "vehicle.thrust_coeff_scale" in draws:
        _scale(rot, "thrust_coeff", draws["vehicle.thrust_coeff_scale"], None)
    if "vehicle.torque_coeff_scale" in draws:
        _scale(rot, "torque_coeff", draws["vehicle.torque_coeff_scale"], None)
    if "vehicle.motor_time_constant_s" in draws:
        rot["time_constant_s"] = _num(draws["vehicle.motor_time_constant_s"])
    return tomlkit.dumps(doc)


def sensors_toml(draws: dict, text: str | None = None) -> str:
    from firmware_sim.world.sensors.config import SensorsConfig
    from flightmath.params import from_dict
    text = text if text is not None else (CONFIGS / "sensors.toml").read_text()
    nominal = from_dict(tomllib.loads(text), SensorsConfig)      # defaults of keys left out
    doc = tomlkit.parse(text)
    imu, mag, sonar = _table(doc, "imu"), _table(doc, "mag"), _table(doc, "sonar")
    if "sensors.noise_scale" in draws:
        s = draws["sensors.noise_scale"]
        _scale(imu, "gyro_noise_density_rad_s_rthz", s, nominal.imu.gyro_noise_density_rad_s_rthz)
        _scale(imu, "accel_noise_density_m_s2_rthz", s, nominal.imu.accel_noise_density_m_s2_rthz)
        _scale(mag, "noise_std_gauss", s, nominal.mag.noise_std_gauss)
        _scale(sonar, "noise_std_m", s, nominal.sonar.noise_std_m)
    if "sensors.gyro_bias_std_scale" in draws:
        _scale(imu, "gyro_bias_init_std_rad_s", draws["sensors.gyro_bias_std_scale"],
               nominal.imu.gyro_bias_init_std_rad_s)
    if "sensors.accel_bias_std_scale" in draws:
        _scale(imu, "accel_bias_init_std_m_s2", draws["sensors.accel_bias_std_scale"],
               nominal.imu.accel_bias_init_std_m_s2)
    if any(k.startswith("sensors.mag_offset_error_gauss.") for k in draws):
        xi = list(nominal.mag.offset_xi_gauss)
        for i, axis in enumerate("xyz"):
            xi[i] += draws.get(f"sensors.mag_offset_error_gauss.{axis}", 0.0)
        mag["offset_xi_gauss"] = [_num(v) for v in xi]
    return tomlkit.dumps(doc)


def world_toml(draws: dict, text: str) -> str:
    """The scenario's world with the deck motion, start pose and wind drawn."""
    from firmware_sim.world.world import WorldParams
    from flightmath.params import from_dict
    nominal = from_dict(tomllib.loads(text), WorldParams)
    doc = tomlkit.parse(text)
    plat, p = _table(doc, "platform"), nominal.platform
    if "deck.base_height_m" in draws:
        plat["base_height_m"] = _num(draws["deck.base_height_m"])
    base = float(plat.get("base_height_m", p.base_height_m))
    if "deck.amplitude_scale" in draws:
        s = draws["deck.amplitude_scale"]
        if p.motion == "sine":
            plat["amplitude_m"] = _num(p.amplitude_m * s)
        elif p.motion == "sum_of_sines":
            plat["max_amplitude_m"] = _num(p.max_amplitude_m * s)
    # The deck stays above the floor: amplitudes capped at the (drawn) base height.
    if p.motion == "sine" and float(plat.get("amplitude_m", p.amplitude_m)) > base:
        plat["amplitude_m"] = _num(base)
    if p.motion == "sum_of_sines" and p.n_sines * float(plat.get("max_amplitude_m", p.max_amplitude_m)) > base:
        plat["max_amplitude_m"] = _num(base / p.n_sines)
    if "deck.frequency_scale" in draws:
        s = draws["deck.frequency_scale"]
        if p.motion == "sine":
            plat["frequency_hz"] = _num(p.frequency_hz * s)
        elif p.motion == "sum_of_sines":
            plat["max_frequency_hz"] = _num(max(p.max_frequency_hz * s, 1e-3))   # schema: > 0
    if "deck.speed_scale" in draws and p.motion == "horizontal":
        _scale(plat, "velocity_ned_m_s", draws["deck.speed_scale"], list(p.velocity_ned_m_s))
    init, i0 = _table(doc, "initial"), nominal.initial
    if "initial.position_offset_m.north" in draws or "initial.position_offset_m.east" in draws:
        pos = list(i0.position_ned_m)
        pos[0] += draws.get("initial.position_offset_m.north", 0.0)
        pos[1] += draws.get("initial.position_offset_m.east", 0.0)
        init["position_ned_m"] = [_num(v) for v in pos]
    if "initial.yaw_deg" in draws:
        e = list(i0.euler_deg)
        e[2] = (e[2] + draws["initial.yaw_deg"] + 180.0) % 360.0 - 180.0
        init["euler_deg"] = [_num(v) for v in e]
    wind = {k[len("wind."):]: v for k, v in draws.items() if k.startswith("wind.")}
    if wind:
        apply_wind(doc, wind, nominal)
    return tomlkit.dumps(doc)


def apply_wind(doc, wind: dict, nominal) -> None:
    """THE WIND HOOK: the drawn ``[perturb.wind]`` keys into the world's ``[wind]`` table
    (vector elements as ``name[i]``).  Only reached when WorldParams has a ``wind`` field
    (:func:`groundstation.sweep.spec.wind_schema`; the sweep file is refused before)."""
    if wind_schema() is None:
        raise ValueError("perturb.wind: WorldParams has no wind table")
    table, w0 = _table(doc, "wind"), nominal.wind
    wind = dict(wind)
    if "steady_speed_m_s" in wind or "steady_from_deg" in wind:
        v0 = list(w0.steady_ned_m_s)
        speed = wind.pop("steady_speed_m_s", math.hypot(v0[0], v0[1]))
        from_rad = math.radians(wind.pop("steady_from_deg",
                                         math.degrees(math.atan2(-v0[1], -v0[0])) if speed else 0.0))
        table["steady_ned_m_s"] = [_num(-speed * math.cos(from_rad)), _num(-speed * math.sin(from_rad)),
                                   _num(v0[2])]
    for key, value in wind.items():
        name, _, index = key.partition("[")
        if index:
            vec = list(table.get(name, getattr(w0, name)))
            vec[int(index.rstrip("]"))] = value
            table[name] = [_num(v) for v in vec]
        else:
            table[name] = value if isinstance(value, int) else _num(value)


def scene_toml(draws: dict, scenario_dir: Path, scene_files: dict | None = None) -> str | None:
    """The scene the camera sees: the drawn file (``scene_files``: name as the sweep file
    gives it -> its path) or the scenario's own, with the drawn surfaces and effects; None
    when there is no scene at all (the emulator's default)."""
    name = draws.get("camera.scene", "scenario")
    name = (scene_files or {}).get(name, name)
    src = scenario_dir / "scene.toml" if name == "scenario" else Path(name)
    drawn = [k for k in draws if k.startswith(("camera.floor_surface", "camera.deck_surface",
                                               "camera.effects."))]
    if not src.is_file() and not drawn:
        return None
    doc = tomlkit.parse(src.read_text()) if src.is_file() else tomlkit.document()
    # The copy lives elsewhere: an image path relative to the original file made absolute.
    for table in ("floor", "platform"):
        t = doc.get(table)
        tex = t.get("texture") if t is not None else None
        if isinstance(tex, str) and tex != "procedural" and not tex.startswith("library:") \
                and not Path(tex).is_absolute():
            t["texture"] = str((src.parent / tex).resolve())
    for key, table in (("camera.floor_surface", "floor"), ("camera.deck_surface", "platform")):
        if key in draws:
            t = _table(doc, table)
            if draws[key] == "procedural":
                t["texture"] = "procedural"
            else:
                t["texture"] = f"library:{draws[key]}"
                if "texel_m" in t:      # the library's own scale, not the procedural one
                    del t["texel_m"]
    effects = {k[len("camera.effects."):]: v for k, v in draws.items() if k.startswith("camera.effects.")}
    if effects:
        from firmware_sim.world.camera import EffectsParams
        e0, t = EffectsParams(), _table(doc, "effects")
        for key, value in effects.items():
            name, _, index = key.partition("[")
            if index:
                vec = list(t.get(name, getattr(e0, name)))
                vec[int(index.rstrip("]"))] = value
                t[name] = [_num(v) for v in vec]
            else:
                t[name] = value if isinstance(value, int) else _num(value)
    return tomlkit.dumps(doc)


def mission_toml(overrides: dict, text: str) -> str:
    doc = tomlkit.parse(text)
    for k, v in overrides.items():
        doc[k] = v
    return tomlkit.dumps(doc)


def plan(spec: SweepSpec, scenario: str, seed: int) -> dict:
    """The mission (scenario as the sweep file names it, seed): ``{"id", "mission", "files"}``,
    ``mission`` being what mission.json holds.  Pure: reads the nominal files, writes nothing."""
    sdir = spec.scenario_dirs[spec.scenarios.index(scenario)]
    draws = draw(spec, seed)
    world = world_toml(draws, (sdir / "world.toml").read_text())
    files = {
        "config/vehicle.toml": vehicle_toml(draws),
        "config/sensors.toml": sensors_toml(draws),
        "config/firmware.toml": (CONFIGS / "firmware.toml").read_text(),
        "config/camera.toml": (CONFIGS / "camera.toml").read_text(),
        "config/world.toml": world,
        "scenario/world.toml": world,
        "scenario/mission.toml": mission_toml(spec.mission, (sdir / "mission.toml").read_text()),
    }
    kind = tomllib.loads(files["scenario/mission.toml"]).get("mission", "land")
    scene = scene_toml(draws, sdir, dict(zip(spec.perturb.camera.scenes, spec.scene_files)))
    if scene is not None:
        files["scenario/scene.toml"] = scene
    mid = mission_id(scenario, seed)
    mission = {
        "id": mid, "sweep": spec.name, "sweep_digest": spec.digest, "scenario": scenario,
        "scenario_dir": str(sdir), "seed": int(seed), "kind": kind, "max_time_s": spec.max_time_s,
        "timeout_s": spec.timeout_s,
        "video_latency_ms": draws.get("video.latency_ms", NOMINAL_VIDEO_LATENCY_MS),
        "radio": {k: draws[f"radio.{k}"] for k in ("latency_ms", "byte_loss", "bit_flip")
                  if f"radio.{k}" in draws},
        "draws": draws,
        "gains": dict(spec.gains),
    }
    if spec.gains:                # a --gains file, for the sitl command that flies it again
        files["gains.toml"] = tomlkit.dumps(spec.gains)
    files["mission.json"] = json.dumps(mission, indent=1) + "\n"
    return {"id": mid, "mission": mission, "files": files}


def emulator_args(folder: Path, mission: dict) -> tuple[str, ...]:
    """The extra ``firmware-sim`` flags of the mission in ``folder``."""
    args = ["--config-dir", str(Path(folder) / "config")]
    for key, flag in (("latency_ms", "--latency-ms"), ("byte_loss", "--byte-loss"),
                      ("bit_flip", "--bit-flip")):
        if key in mission["radio"]:
            v = mission["radio"][key]
            if not math.isfinite(v):
                raise ValueError(f"radio.{key}: {v!r}")
            args += [flag, repr(float(v))]
    return tuple(args)


def check(folder: Path) -> None:
    """Load every written file with its schema (ConfigError names the file and key)."""
    from firmware_sim import configs
    from firmware_sim.world.camera import load_scene
    from groundstation.mission import MissionParams
    from flightmath.params import load
    folder = Path(folder)
    configs.load_vehicle(folder / "config/vehicle.toml")
    configs.load_sensors(folder / "config/sensors.toml")
    configs.load_firmware(folder / "config/firmware.toml")
    configs.load_world(folder / "scenario/world.toml")
    load(folder / "scenario/mission.toml", MissionParams)
    if (folder / "scenario/scene.toml").is_file():
        load_scene(folder / "scenario/scene.toml")
    if (folder / "gains.toml").is_file():
        from groundstation.control.flow_control import FlowGains
        load(folder / "gains.toml", FlowGains)
