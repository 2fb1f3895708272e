"""The ground station's flight loop, in four parts: perceive, decide (the
mission), control, act.  See :mod:`.loop`."""
from .control import FLOW_PHASES
from .log import FLIGHT_LOG_ROWS, FlightLog
from .loop import FlightLoop

__all__ = ["FLIGHT_LOG_ROWS", "FLOW_PHASES", "FlightLog", "FlightLoop"]
