"""``groundstation``: the ground station's command line.

The ground station's parts arrive with their issues: the MAVLink link layer
(issue 3), the camera and optical-flow pipeline (issue 4), the hover and
landing controllers and the mission (issue 5), and the calibration tools
(issue 6).  Until then this command only says so; it flies nothing.
"""
from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="groundstation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version="groundstation 0.1.0")
    parser.parse_args(argv)
    print("groundstation: no subcommands yet (link, flow and mission come with issues 3-5); "
          "use `firmware-sim demo` for a flight", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
