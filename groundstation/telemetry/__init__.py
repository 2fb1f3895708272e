"""Live telemetry for the operator: a Rerun recording of one flight (``--rerun``)."""
from .rerun_log import PHASE_INDEX, RerunTelemetry, parse_target

__all__ = ["PHASE_INDEX", "RerunTelemetry", "parse_target"]
