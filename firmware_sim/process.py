"""The emulator as a running program: SITL on a serial port, paced by a clock.

One loop, 100 Hz: read what the UART received, step world and firmware,
write what the firmware sent.  The UART is a pyserial port: one end of the
emulated XBee pair (:class:`firmware_sim.links.radio.RadioLink`) by default,
or a real serial device (``--serial /dev/ttyUSB0,57600``: an XBee on the
bench).  ``--tcp PORT`` also serves stock tools as ArduPilot's SITL does on
5760: bytes from any TCP client go to the endpoint, and everything the
endpoint sends goes to every client too.

Ground truth (SITL only, never used by a controller) goes out on its own
UDP side channel (``--truth-udp PORT``) as SIM_STATE plus DEBUG_VECT
"TRUTH_POS", "TRUTH_VEL", "TRUTH_DECK" (deck height, its climb rate, gear
height above the surface) and "TRUTH_DCEN" (deck centre) from component 25, so it costs the
radio no bandwidth and cannot be mistaken for telemetry.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass

import numpy as np
import serial

from flightmath.mavlink_codec import make_codec, mavlink
from flightmath.quaternion import to_euler

from .configs import DEFAULT_DIR as DEFAULT_CONFIG_DIR
from .firmware.endpoint import Endpoint
from .firmware.param_table import ParamStore
from .sitl import PilotInput, Sitl

TRUTH_COMPONENT = mavlink.MAV_COMP_ID_USER1
# The safety pilot's transmitter on the bench: on, sticks centred, throttle
# low, mode switch in position 1 (the ground station changes modes over MAVLink).
BENCH_TRANSMITTER = PilotInput(roll=0.0, pitch=0.0, throttle=0.0, yaw=0.0, mode_switch=-1.0)


@dataclass
class ProcessOptions:
    duration_s: float | None = None
    truth_hz: int = 25


class TcpServer:
    """ArduPilot-SITL-style TCP port: any number of clients share the stream."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(4)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.clients: list[socket.socket] = []

    def poll(self) -> bytes:
        try:
            conn, _ = self.sock.accept()
            conn.setblocking(False)
            self.clients.append(conn)
        except BlockingIOError:
            pass
        data = b""
        for c in list(self.clients):
            try:
                chunk = c.recv(65536)
                if not chunk:
                    raise ConnectionResetError
                data += chunk
            except BlockingIOError:
                continue
            except OSError:
                self.clients.remove(c)
                c.close()
        return data

    def send(self, data: bytes) -> None:
        for c in list(self.clients):
            try:
                c.sendall(data)
            except OSError:
                self.clients.remove(c)
                c.close()

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.sock.close()


class TruthPublisher:
    def __init__(self, port: int, system_id: int):
        self.codec = make_codec(system_id, TRUTH_COMPONENT)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)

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
        except OSError:
            pass  # nobody listening is fine

    def close(self) -> None:
        self.sock.close()


def open_uart(path: str, baud: int, retries: int = 50) -> serial.Serial:
    for attempt in range(retries):
        try:
            return serial.Serial(path, baudrate=baud, timeout=0, write_timeout=0)
        except serial.SerialException:
            if attempt == retries - 1:
                raise
            time.sleep(0.1)
    raise AssertionError("unreachable")


class VideoFeed:
    """The downward camera on the SITL video link: one exposure every
    ``loop_rate / frame_rate`` ticks, sent without blocking the loop."""

    def __init__(self, sitl: Sitl, camera_params, scene, port: int, latency_s: float, seed: int):
        from .links.video import VideoServer
        from .world.camera import Camera
        self.camera = Camera(camera_params, scene, np.random.default_rng(seed + 7919))
        self.server = VideoServer(port=port, latency_s=latency_s)
        self.every = max(1, round(sitl.firmware.params.loop_rate_hz / camera_params.frame_rate_hz))

    def tick(self, sitl: Sitl, latency=None) -> None:
        if sitl.firmware.tick_count % self.every == 0:
            frame = self.camera.capture(sitl.world)
            if frame is not None:
                self.server.send(frame)
                if latency is not None:
                    latency.captured(frame.t_capture_s)

    def close(self) -> None:
        self.server.close()


def run(sitl: Sitl, endpoint: Endpoint, uart: serial.Serial, opts: ProcessOptions,
        tcp: TcpServer | None = None, truth: TruthPublisher | None = None,
        pilot: PilotInput = BENCH_TRANSMITTER, video: VideoFeed | None = None,
        hand=None, latency=None) -> int:
    """The 100 Hz loop; returns when ``duration_s`` of simulated time passed or on SIGINT.

    ``hand`` (e.g. :class:`firmware_sim.tumble.HandTumble`) may move the
    vehicle before each tick, as a person holding it would."""
    truth_every = max(1, round(100 / opts.truth_hz)) if truth else 0
    uart_ok = True
    sitl.clock.restart()
    try:
        while opts.duration_s is None or sitl.world.t_s < opts.duration_s:
            rx = b""
            if uart_ok:
                try:
                    rx = uart.read(uart.in_waiting or 0) if uart.in_waiting else b""
                except (serial.SerialException, OSError):
                    uart_ok = False   # the radio went away; keep flying, retry below
            if tcp is not None:
                rx += tcp.poll()
            if hand is not None:
                hand.apply(sitl.world)
            tx = sitl.step(pilot, rx)
            if latency is not None:
                latency.after_tick()
            if tx:
                if uart_ok:
                    try:
                        uart.write(tx)
                    except (serial.SerialException, OSError):
                        uart_ok = False
                if tcp is not None:
                    tcp.send(tx)
            if truth_every and sitl.firmware.tick_count % truth_every == 0:
                truth.publish(sitl)
            if video is not None:
                video.tick(sitl, latency)
            if not uart_ok and sitl.firmware.tick_count % 50 == 0:
                try:
                    uart.close()
                    uart.open()
                    uart_ok = True
                except (serial.SerialException, OSError):
                    pass
    except KeyboardInterrupt:
        pass
    return 0


def make_sitl(args, vehicle, fw_params, world, sensors, realtime: bool) -> tuple[Sitl, Endpoint]:
    """World + firmware with its MAVLink endpoint and parameter store, as ``args`` say."""
    key = _read_key(args.key) if args.key else None
    # One --seed draws a whole run: the sum-of-sines deck motion too.
    world = dataclasses.replace(world, platform=dataclasses.replace(
        world.platform, seed=world.platform.seed + args.seed))
    store = ParamStore.open(fw_params, args.eeprom)
    sitl = Sitl(vehicle, store.params, world, sensors, seed=args.seed, realtime=realtime)
    endpoint = Endpoint(sitl.firmware, store, key=key,
                        signing_timestamp=int((time.time() - 1420070400) * 1e5))
    sitl.attach_endpoint(endpoint)
    return sitl, endpoint


def make_hand(args, world):
    """``--tumble``: the scripted hand that turns the disarmed vehicle, or None."""
    if not getattr(args, "tumble", False):
        return None
    from .tumble import HandTumble
    print(f"tumble: from {args.tumble_start:g} s", flush=True)
    return HandTumble(world.mag_field_ned_gauss, start_s=args.tumble_start)


def load_camera(args):
    """The camera calibration and the scene from the config folder."""
    from flightmath.camera import CameraParams
    from flightmath.params import load
    from .world.camera import SceneParams, load_scene
    cfg = args.config_dir or DEFAULT_CONFIG_DIR
    scene = load_scene(cfg / "scene.toml") if (cfg / "scene.toml").exists() else SceneParams()
    return load(cfg / "camera.toml", CameraParams), scene


def serve(args, vehicle, fw_params, world, sensors) -> int:
    """``firmware-sim`` without a subcommand: the emulator on a radio link."""
    from .links.radio import RadioLink, RadioParams
    # SIGTERM (how tests and supervisors stop us) unwinds like Ctrl-C, so the
    # radio's ptys and temporary folder are cleaned up.
    signal.signal(signal.SIGTERM, _terminate)
    if args.lockstep:
        from .lockstep import serve as serve_lockstep
        return serve_lockstep(args, vehicle, fw_params, world, sensors)
    sitl, endpoint = make_sitl(args, vehicle, fw_params, world, sensors, realtime=True)
    link = None
    if args.serial:
        dev, _, baud = args.serial.partition(",")
        uart = open_uart(dev, int(baud or 57600))
        print(f"link: {dev}", flush=True)
    else:
        radio = RadioParams(baud=args.baud, latency_s=args.latency_ms / 1000.0,
                            loss_prob=args.byte_loss, flip_prob=args.bit_flip)
        link = RadioLink(radio, seed=args.seed)
        uart = open_uart(link.vehicle_port, args.baud)
        print(f"link: {os.path.realpath(link.ground_port)}", flush=True)
        print(f"link-stable: {link.ground_port}", flush=True)
    tcp = TcpServer(args.tcp) if args.tcp is not None else None
    if tcp:
        print(f"tcp: 127.0.0.1:{tcp.port}", flush=True)
    truth = TruthPublisher(args.truth_udp, endpoint.system_id) if args.truth_udp else None
    video = None
    if args.video is not None:
        camera_params, scene = load_camera(args)
        video = VideoFeed(sitl, camera_params, scene, args.video, args.video_latency_ms / 1000.0,
                          args.seed)
        print(f"video: 127.0.0.1:{video.server.port}", flush=True)
    hand = make_hand(args, world)
    opts = ProcessOptions(duration_s=args.duration)
    from .latency import LatencyLog
    latency = LatencyLog(endpoint) if video is not None else None
    try:
        return run(sitl, endpoint, uart, opts, tcp, truth, video=video, hand=hand, latency=latency)
    finally:
        st = sitl.clock
        print(f"ticks: {sitl.firmware.tick_count} overruns: {st.overruns}", file=sys.stderr, flush=True)
        if latency is not None:
            print(latency.summary(), file=sys.stderr, flush=True)
        if link is not None:
            print(f"radio: {link.stats()}", file=sys.stderr, flush=True)
            link.close()
        uart.close()
        if tcp:
            tcp.close()
        if truth:
            truth.close()
        if video:
            video.close()


def _terminate(_signum, _frame):
    raise KeyboardInterrupt


def _read_key(path: str) -> bytes:
    from flightmath.mavlink_codec import key_from_file_contents
    with open(path, "rb") as f:
        return key_from_file_contents(f.read(), path)
