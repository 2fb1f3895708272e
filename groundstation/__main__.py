"""``python -m groundstation ...``: the same command line as the ``groundstation`` script."""
import sys

from .cli import main

sys.exit(main())
