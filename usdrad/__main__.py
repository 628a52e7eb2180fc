"""``python -m usdrad``: the ``usdrad`` command."""

import sys

from .cli import entry

sys.exit(entry())
