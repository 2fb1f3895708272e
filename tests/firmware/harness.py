"""Shared by the endpoint and safety tests: the firmware in SITL, driven over
its UART by a real pymavlink codec, one tick at a time."""
from firmware_sim import configs
from firmware_sim.firmware.endpoint import Endpoint
from firmware_sim.firmware.param_table import ParamStore
from firmware_sim.sitl import PilotInput, Sitl
from flightmath.mavlink_codec import make_codec, mavlink as M


class Harness:
    """The firmware in SITL with a ground-station codec on the other end of its UART."""

    def __init__(self, eeprom=None, key=None, gcs_key=None, seed=0):
        self.vehicle, fw, world, sensors = (configs.load_vehicle(), configs.load_firmware(),
                                            configs.load_world(), configs.load_sensors())
        self.sitl = Sitl(self.vehicle, fw, world, sensors, seed=seed)
        self.store = ParamStore.open(fw, eeprom)
        self.sitl.firmware.update_params(self.store.params)
        self.ep = Endpoint(self.sitl.firmware, self.store, key=key)
        self.sitl.attach_endpoint(self.ep)
        self.gcs = make_codec(255, 190, gcs_key, initial_timestamp=10**12)
        self.pending = b""
        self.received = []
        self.pilot = PilotInput(mode_switch=-1.0)
        self.heartbeats = True

    def send(self, msg):
        self.pending += bytes(msg.pack(self.gcs))

    def tick(self, n=1):
        for _ in range(n):
            if self.heartbeats and self.sitl.firmware.tick_count % 100 == 0:
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            data, self.pending = self.pending, b""
            out = self.sitl.step(self.pilot, data)
            for m in self.gcs.parse_buffer(out) or []:
                m.tick = self.sitl.firmware.tick_count
                self.received.append(m)

    def of_type(self, kind):
        return [m for m in self.received if m.get_type() == kind]

    def command(self, cmd, *params, ticks=3):
        p = list(params) + [0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        self.tick(ticks)
        return [a for a in self.of_type("COMMAND_ACK") if a.command == cmd][-1]

    def set_mode(self, mode):
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def setpoint(self, q, thrust):
        self.send(M.MAVLink_set_attitude_target_message(self.sitl.firmware.tick_count * 10, 1, 1, 0b111,
                                                        [float(v) for v in q], 0, 0, 0, thrust))


def arm_in_guided(h):
    """Past gyro calibration, armed over MAVLink, in GUIDED_NOGPS."""
    h.tick(150)
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert h.set_mode(20).result == M.MAV_RESULT_ACCEPTED
