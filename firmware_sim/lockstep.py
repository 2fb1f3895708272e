"""``firmware-sim --lockstep``: the emulator paced by the ground station, not the wall clock.

The same world, firmware, MAVLink endpoint, UART (pyserial on a pty) and
radio model as in real time, but the simulation clock only moves when the
ground station has finished with the last frame (see
:mod:`firmware_sim.links.lockstep` for how the byte counts keep the two
processes in step).  Per 10 ms tick at sim time ``t``:

1. the radio delivers what is due by ``t``; the firmware's UART reads
   exactly the bytes delivered to it;
2. world + firmware step to ``t + dt``; what the firmware wrote goes on the
   air at ``t + dt``;
3. on camera ticks the frame is exposed; a frame whose video latency has
   passed is sent with the radio's delivered-byte count and the loop waits
   for its ack; the ground station's bytes (its answer to the frame) go on
   the air ``compute_s`` later -- the ground station's processing time, a
   parameter here because in lockstep it takes no simulated time.

The simulation starts when the ground station connects to the video port
(after opening its radio port), so two runs with the same seed are the
same run.
"""
from __future__ import annotations

import os
import sys
import time
from collections import deque

import numpy as np

from .links.lockstep import LinkTimeout, LockstepRadio, LockstepVideo
from .latency import LatencyLog
from .links.radio import RadioParams
from .process import (BENCH_TRANSMITTER, TruthPublisher, load_camera, make_hand, make_sitl,
                      open_uart)


def _read_exact(uart, n: int, timeout_s: float) -> bytes:
    """``n`` bytes from the UART (the radio has written them to the pty already)."""
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    while len(out) < n:
        chunk = uart.read(n - len(out))
        if chunk:
            out += chunk
        elif time.monotonic() > deadline:
            raise LinkTimeout(f"vehicle UART: {n - len(out)} of {n} delivered bytes never arrived")
    return bytes(out)


def serve(args, vehicle, fw_params, world, sensors) -> int:
    if args.serial or args.tcp is not None:
        raise SystemExit("firmware-sim: --lockstep runs on the emulated radio only "
                         "(not with --serial or --tcp)")
    if args.video is None:
        raise SystemExit("firmware-sim: --lockstep needs --video PORT (frames carry the lockstep)")
    sitl, endpoint = make_sitl(args, vehicle, fw_params, world, sensors, realtime=False)
    radio = LockstepRadio(RadioParams(baud=args.baud, latency_s=args.latency_ms / 1000.0,
                                      loss_prob=args.byte_loss, flip_prob=args.bit_flip),
                          seed=args.seed)
    uart = open_uart(radio.vehicle_port, args.baud)
    uart.timeout = 0.05
    truth = TruthPublisher(args.truth_udp, endpoint.system_id) if args.truth_udp else None
    camera_params, scene = load_camera(args)
    from .world.camera import Camera
    camera = Camera(camera_params, scene, np.random.default_rng(args.seed + 7919))
    video = LockstepVideo(args.video)
    print(f"link: {os.path.realpath(radio.ground_port)}", flush=True)
    print(f"link-stable: {radio.ground_port}", flush=True)
    print(f"video: 127.0.0.1:{video.port}", flush=True)
    print("lockstep: waiting for the ground station on the video port", flush=True)
    hand = make_hand(args, world)
    frames = 0
    latency = LatencyLog(endpoint)
    try:
        video.wait_client(timeout_s=60.0)
        radio.attach()
        every = max(1, round(sitl.firmware.params.loop_rate_hz / camera_params.frame_rate_hz))
        frames = run(sitl, uart, radio, video, camera, every, truth, args.duration,
                     args.video_latency_ms / 1000.0, args.compute_ms / 1000.0, hand=hand,
                     latency=latency)
    except LinkTimeout as exc:
        print(f"firmware-sim: lockstep stopped: {exc}", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        print(f"ticks: {sitl.firmware.tick_count} overruns: 0 frames: {frames}",
              file=sys.stderr, flush=True)
        print(f"radio: {radio.stats()}", file=sys.stderr, flush=True)
        print(latency.summary(), file=sys.stderr, flush=True)
        uart.close()
        radio.close()
        video.close()
        if truth:
            truth.close()
    return 0


def run(sitl, uart, radio: LockstepRadio, video: LockstepVideo, camera, every_frame: int, truth,
        duration_s: float | None, video_latency_s: float, compute_s: float, hand=None,
        latency=None) -> int:
    """The lockstep loop (module docstring); returns the number of frames exchanged."""
    truth_every = 4
    pending: deque = deque()           # (due sim time, frame)
    fed = written = exchanged = 0
    while duration_s is None or sitl.world.t_s < duration_s:
        t = sitl.world.t_s
        radio.deliver(t)
        due = radio.delivered("to_vehicle")
        rx = _read_exact(uart, due - fed, radio.timeout_s)
        fed = due
        if hand is not None:
            hand.apply(sitl.world)
        tx = sitl.step(BENCH_TRANSMITTER, rx)
        now = sitl.world.t_s
        if latency is not None:
            latency.after_tick()
        if tx:
            uart.write(tx)
            uart.flush()
            written += len(tx)
            radio.take("vehicle", written, now)
        tick = sitl.firmware.tick_count
        if truth is not None and tick % truth_every == 0:
            truth.publish(sitl)
        if tick % every_frame == 0:
            frame = camera.capture(sitl.world)
            if frame is not None:
                pending.append((frame.t_capture_s + video_latency_s, frame))
                if latency is not None:
                    latency.captured(frame.t_capture_s)
        while pending and pending[0][0] <= now + 1e-9:
            _, frame = pending.popleft()
            radio.deliver(now)
            ground_total = video.exchange(frame, now, radio.delivered("to_ground"))
            radio.take("ground", ground_total, now + compute_s)
            exchanged += 1
    return exchanged
