"""The ground station's MAVLink link, in layers (DESIGN section 6, STYLE "the link in layers").

* :mod:`.transport` bytes in and out, from a MAVProxy-style connection string;
* :mod:`.tlog` MAVProxy ``.tlog`` recording of every packet both ways;
* :mod:`.stats` loss, throughput against the baud budget, round trip;
* :mod:`.timesync` vehicle boot time <-> host time from TIMESYNC;
* :mod:`.telemetry` attitude/rate buffer interpolated at any host instant;
* :mod:`.client` :class:`VehicleClient`, the session with the vehicle.

Nothing here imports ``firmware_sim``: the same code runs against real hardware.
"""
from .client import DEFAULT_STREAM_RATES_HZ, VehicleClient, VehicleState
from .stats import LinkReport, LinkStats
from .telemetry import AttitudeBuffer, slerp
from .timesync import NotSyncedError, TimeSync
from .tlog import TlogWriter, read_tlog
from .transport import Endpoint, open_transport, parse_connection_string

__all__ = ["AttitudeBuffer", "DEFAULT_STREAM_RATES_HZ", "Endpoint", "LinkReport", "LinkStats",
           "NotSyncedError", "TimeSync", "TlogWriter", "VehicleClient", "VehicleState",
           "open_transport", "parse_connection_string", "read_tlog", "slerp"]
