"""Lockstep firmware + world step rate, without a camera, against real time.

Prints one JSON line: simulated seconds per wall second (the real-time
factor; the issue asks for >= 100 on one core), and the cost of one 10 ms
tick split into world and firmware.  Real time is the reference: a factor of
1.0 means the emulator only just keeps up with the vehicle.
"""
import json
import time

from firmware_sim import configs
from firmware_sim.sitl import PilotInput, Sitl, demo_script


def main(seconds: float = 30.0) -> None:
    vehicle, fw, world, sensors = (configs.load_vehicle(), configs.load_firmware(),
                                   configs.load_world(), configs.load_sensors())
    Sitl(vehicle, fw, world, sensors, seed=1).run(demo_script(hover_s=1.0))  # compile + warm up
    sitl = Sitl(vehicle, fw, world, sensors, seed=2)
    sitl.run(demo_script(hover_s=1.0)[:5])   # arm and climb: measure in hover, armed, busy
    pilot = PilotInput(throttle=0.5, mode_switch=0.0)
    n = int(seconds / sitl.tick_s)
    t_world = t_fw = 0.0
    pwm = sitl.pwm
    start = time.perf_counter()
    for _ in range(n):
        a = time.perf_counter()
        frame = sitl.world.step(pwm, pilot.sticks())
        b = time.perf_counter()
        pwm = sitl.firmware.tick(frame)
        t_fw += time.perf_counter() - b
        t_world += b - a
    wall = time.perf_counter() - start
    print(json.dumps({
        "benchmark": "sitl_lockstep_step",
        "sim_seconds": seconds,
        "wall_seconds": round(wall, 3),
        "realtime_factor": round(seconds / wall, 1),
        "tick_us": round(wall / n * 1e6, 1),
        "world_us_per_tick": round(t_world / n * 1e6, 1),
        "firmware_us_per_tick": round(t_fw / n * 1e6, 1),
        "armed_at_end": sitl.firmware.armed,
    }))


if __name__ == "__main__":
    main()
