"""``firmware-sim`` without a subcommand: the emulator as a program.

One assembly (:func:`build`) and one loop (:func:`run`), paced in real time
or in lockstep by a policy from :mod:`firmware_sim.pacing`.  Per 10 ms tick:
the bytes the UART received, world + firmware step, the bytes the firmware
wrote, ground truth on its side channel every ``loop_rate / 25`` ticks, and
on camera ticks one exposure.

The emulator talks to whoever started it on stdout, one ``name: value`` line
each, in this order: ``link:`` (the ground station's pty), ``link-stable:``,
``tcp:`` and ``video:`` if served, then ``ready: <s>`` once every kernel it
flies with is compiled (:mod:`firmware_sim.warmup`) -- a ground station that
connects then gets a heartbeat within a tick.  At exit (``--duration``,
SIGINT, SIGTERM or a lockstep peer gone) it writes ``summary: {json}``, one
JSON object: ``ticks``, ``sim_time_s``, ``frames``, ``overruns`` (real time:
ticks that started late; lockstep: ticks whose own work took longer than a
tick), ``max_tick_ms``, ``jit_compiles_after_ready``, ``warmup_s``, the loop
``latency`` and the link counters.  stderr is for people.

Ground truth (SITL only, never used by a controller) goes out on UDP
(``--truth-udp PORT``) as SIM_STATE plus DEBUG_VECT "TRUTH_POS", "TRUTH_VEL",
"TRUTH_DECK" (deck height, its climb rate, gear height above the surface) and
"TRUTH_DCEN" (deck centre) from component 25, so it costs the radio no
bandwidth and cannot be mistaken for telemetry.
"""
from __future__ import annotations

import dataclasses
import json
import signal
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from flightmath._jit import compiled_signatures
from flightmath.clock import StallInjector
from flightmath.mavlink_codec import make_codec, mavlink, read_key_file, signing_timestamp
from flightmath.quaternion import to_euler

from .firmware.endpoint import Endpoint
from .firmware.param_table import ParamStore
from .latency import LatencyLog
from .links.lockstep import LinkTimeout
from .pacing import make_pacing
from .sitl import PilotInput, Sitl

TRUTH_COMPONENT = mavlink.MAV_COMP_ID_USER1
TRUTH_HZ = 25
# The safety pilot's transmitter on the bench: on, sticks centred, throttle
# low, mode switch in position 1 (the ground station changes modes over MAVLink).
BENCH_TRANSMITTER = PilotInput(roll=0.0, pitch=0.0, throttle=0.0, yaw=0.0, mode_switch=-1.0)


class TruthPublisher:
    def __init__(self, port: int, system_id: int):
        import socket
        self.codec = make_codec(system_id, TRUTH_COMPONENT)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self.sent = 0

    def publish(self, sitl: Sitl) -> None:
        truth, world = sitl.world.truth, sitl.world
        t_us = int(round(world.t_s * 1e6))
        q, p, v = truth.q[-1], truth.position_ned_m[-1], truth.velocity_ned_m_s[-1]
        r, pi, y = to_euler(q)
        w, f = truth.omega_body_rad_s[-1], truth.specific_force_body_m_s2[-1]
        msgs = [
            mavlink.MAVLink_sim_state_message(q[0], q[1], q[2], q[3], r, pi, y, f[0], f[1], f[2],
                                              w[0], w[1], w[2], 0, 0, -p[2], 0, 0, v[0], v[1], v[2]),
            mavlink.MAVLink_debug_vect_message(b"TRUTH_POS", t_us, p[0], p[1], p[2]),
            mavlink.MAVLink_debug_vect_message(b"TRUTH_VEL", t_us, v[0], v[1], v[2]),
            mavlink.MAVLink_debug_vect_message(b"TRUTH_DECK", t_us, world.platform_height_m(),
                                               float(world.platform.climb_rate_m_s(world.t_s)),
                                               sitl.height_above_surface_m()),
            mavlink.MAVLink_debug_vect_message(b"TRUTH_DCEN", t_us, *(float(c) for c in
                                                                    world.platform.centre_ned_m(world.t_s)),
                                               0.0),
        ]
        data = b"".join(self.codec.encode(m) for m in msgs)
        try:
            self.sock.sendto(data, self.addr)
            self.sent += 1
        except OSError:
            pass  # nobody listening is fine

    def close(self) -> None:
        self.sock.close()


TIMING_PARTS = ("world_and_firmware", "camera", "links_and_truth", "waiting_for_peer",
                "sleeping_to_deadline")


@dataclass
class Emulator:
    sitl: Sitl
    endpoint: Endpoint
    pacing: object                      # RealTimePacing | LockstepPacing
    truth: TruthPublisher | None
    camera: object | None               # firmware_sim.world.camera.Camera
    frame_every: int
    truth_every: int
    hand: object | None
    latency: LatencyLog | None
    duration_s: float | None
    warmup_s: float = 0.0
    signatures_at_ready: int = 0
    frame_worker: object | None = None  # real time: firmware_sim.frame_worker.FrameWorker
    overruns: int = 0
    max_tick_s: float = 0.0
    # Wall seconds by part of the loop (summary "timing_s"): where a run's time goes.
    timing_s: dict = field(default_factory=lambda: dict.fromkeys(TIMING_PARTS, 0.0))


def make_sitl(args, vehicle, fw_params, world, sensors, realtime: bool) -> tuple[Sitl, Endpoint]:
    """World + firmware with its MAVLink endpoint and parameter store, as ``args`` say."""
    key = read_key_file(args.key) if args.key else None
    # One --seed draws a whole run: the sum-of-sines deck motion too.
    world = dataclasses.replace(world, platform=dataclasses.replace(
        world.platform, seed=world.platform.seed + args.seed))
    store = ParamStore.open(fw_params, args.eeprom)
    sitl = Sitl(vehicle, store.params, world, sensors, seed=args.seed, realtime=realtime)
    endpoint = Endpoint(sitl.firmware, store, key=key,
                        signing_timestamp=signing_timestamp(time.time()))
    sitl.attach_endpoint(endpoint)
    return sitl, endpoint


def make_hand(args, world):
    """``--tumble``: the scripted hand that turns the disarmed vehicle, or None."""
    if not getattr(args, "tumble", False):
        return None
    from .tumble import HandTumble
    print(f"tumble: from {args.tumble_start:g} s", file=sys.stderr, flush=True)
    return HandTumble(world.mag_field_ned_gauss, start_s=args.tumble_start)


def load_camera(args):
    """The camera calibration from the config folder; the scene from ``--scene``, else the
    config folder's ``scene.toml``, else the built-in default (procedural, effects off)."""
    from flightmath.camera import CameraParams
    from flightmath.params import load
    from .configs import DEFAULT_DIR
    from .world.camera import SceneParams, load_scene
    cfg = args.config_dir or DEFAULT_DIR
    scene_file = getattr(args, "scene", None)
    if scene_file is None and (cfg / "scene.toml").exists():
        scene_file = cfg / "scene.toml"
    scene = load_scene(scene_file) if scene_file is not None else SceneParams()
    return load(cfg / "camera.toml", CameraParams), scene


def build(args, vehicle, fw_params, world, sensors) -> Emulator:
    """The emulator as ``args`` say, warmed up, its ports open but not announced."""
    pacing = make_pacing(args, args.video)     # refuses bad combinations before the slow part
    sitl, endpoint = make_sitl(args, vehicle, fw_params, world, sensors,
                               realtime=not args.lockstep)
    camera = None
    frame_every = 0
    if args.video is not None:
        from .world.camera import Camera
        camera_params, scene = load_camera(args)
        camera = Camera(camera_params, scene, np.random.default_rng(args.seed + 7919))
        frame_every = max(1, round(fw_params.loop_rate_hz / camera_params.frame_rate_hz))
    from .warmup import warm_up
    print("firmware-sim: preparing kernels (a first run compiles them: ~30 s)",
          file=sys.stderr, flush=True)
    warmup_s = warm_up(vehicle, sitl.firmware.params, world, sensors, camera)
    truth = TruthPublisher(args.truth_udp, endpoint.system_id) if args.truth_udp else None
    return Emulator(sitl=sitl, endpoint=endpoint, pacing=pacing, truth=truth, camera=camera,
                    frame_every=frame_every,
                    truth_every=max(1, round(fw_params.loop_rate_hz / TRUTH_HZ)) if truth else 0,
                    hand=make_hand(args, world),
                    latency=LatencyLog(endpoint) if camera is not None else None,
                    duration_s=args.duration, warmup_s=warmup_s,
                    signatures_at_ready=compiled_signatures())


def run(emu: Emulator) -> None:
    """The loop (module docstring), until ``duration_s`` of simulated time."""
    sitl, pacing = emu.sitl, emu.pacing
    lockstep = pacing.lockstep
    tick_s = sitl.tick_s
    stall = StallInjector.from_env(salt=1)      # a test hook; does nothing unless set
    worker = None
    if emu.frame_every and not lockstep:
        from .frame_worker import FrameWorker
        worker = emu.frame_worker = FrameWorker(emu.camera, pacing, emu.latency)
    pacing.start(sitl)
    spent = emu.timing_s
    clock = time.perf_counter
    while emu.duration_s is None or sitl.world.t_s < emu.duration_s:
        t0 = clock()
        waited0 = pacing.waited_s
        rx = pacing.receive(sitl.world.t_s)
        if emu.hand is not None:
            emu.hand.apply(sitl.world)
        t1 = clock()
        tx = sitl.step(BENCH_TRANSMITTER, rx)
        now = sitl.world.t_s
        if emu.latency is not None:
            emu.latency.after_tick()
        t2 = clock()
        if tx:
            pacing.transmit(tx, now)
        tick = sitl.firmware.tick_count
        if emu.truth_every and tick % emu.truth_every == 0:
            emu.truth.publish(sitl)
        # Frames due go out before this tick's frame is rendered: in lockstep the
        # render then overlaps the ground station's work on the frame just sent.
        pacing.end_of_tick(tick, now)
        t3 = clock()
        if emu.frame_every and tick % emu.frame_every == 0:
            if worker is not None:
                worker.capture(sitl.world)          # rendered beside the loop
            else:
                frame = emu.camera.capture(sitl.world)
                if frame is not None:
                    pacing.frame(frame, now)
                    if emu.latency is not None:
                        emu.latency.captured(frame.t_capture_s)
        t4 = clock()
        # The tick's own work: in lockstep, less the waits for the ground
        # station; in real time, less the sleep to the deadline (inside step).
        waited, slept = pacing.waited_s - waited0, sitl.clock.slept_s   # (this tick's sleep)
        work = t4 - t0 - waited - slept
        emu.max_tick_s = max(emu.max_tick_s, work)
        if lockstep and work > tick_s:
            emu.overruns += 1
        spent["world_and_firmware"] += t2 - t1 - slept
        spent["camera"] += t4 - t3
        spent["links_and_truth"] += (t1 - t0) + (t3 - t2) - waited
        spent["waiting_for_peer"] += waited
        spent["sleeping_to_deadline"] += slept
        stall.maybe_stall()
    # (real time: the clock counts late ticks itself)


def summary(emu: Emulator, stopped_by: str) -> dict:
    sitl = emu.sitl
    out = {
        "timing_s": {k: round(v, 3) for k, v in emu.timing_s.items()},
        "ticks": sitl.firmware.tick_count,
        "sim_time_s": round(sitl.world.t_s, 3),
        "frames": emu.pacing.frames,
        "overruns": emu.overruns if emu.pacing.lockstep else sitl.clock.overruns,
        "max_tick_ms": round(emu.max_tick_s * 1e3, 3),
        "jit_compiles_after_ready": compiled_signatures() - emu.signatures_at_ready,
        "frames_dropped_behind": (emu.frame_worker.dropped_behind
                                  if emu.frame_worker is not None else 0),
        "frame_errors": emu.frame_worker.errors if emu.frame_worker is not None else 0,
        "warmup_s": round(emu.warmup_s, 3),
        "truth_rows": emu.truth.sent if emu.truth is not None else 0,
        "stopped_by": stopped_by,
        "lockstep": emu.pacing.lockstep,
    }
    if emu.latency is not None:
        out["latency"] = emu.latency.stats()
    out["endpoint"] = dict(emu.endpoint.counters)      # MAVLink in: parsed, bad, handled, setpoints
    out.update(emu.pacing.stats())
    return out


def _terminate(_signum, _frame):
    raise KeyboardInterrupt


def serve(args, vehicle, fw_params, world, sensors) -> int:
    # SIGTERM (how tests and supervisors stop us) unwinds like Ctrl-C, so the
    # radio's ptys and temporary folder are cleaned up and the summary written.
    signal.signal(signal.SIGTERM, _terminate)
    try:
        emu = build(args, vehicle, fw_params, world, sensors)
    except KeyboardInterrupt:
        return 0
    stopped_by = "duration"
    try:
        for name, value in emu.pacing.port_lines:
            print(f"{name}: {value}", flush=True)
        print(f"ready: {emu.warmup_s:.2f}", flush=True)
        if emu.pacing.lockstep:
            print("lockstep: waiting for the ground station on the video port",
                  file=sys.stderr, flush=True)
        run(emu)
    except LinkTimeout as exc:
        stopped_by = "link"
        print(f"firmware-sim: lockstep stopped: {exc}", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        stopped_by = "signal"
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)   # one summary, even if told twice
        if emu.frame_worker is not None:
            emu.frame_worker.close()
        result = summary(emu, stopped_by)
        try:
            print("summary: " + json.dumps(result), flush=True)
        except (BrokenPipeError, OSError):
            pass
        print(f"firmware-sim: {result['ticks']} ticks, {result['overruns']} overruns, "
              f"max tick {result['max_tick_ms']} ms", file=sys.stderr, flush=True)
        emu.pacing.close()
        if emu.truth:
            emu.truth.close()
    return 0
