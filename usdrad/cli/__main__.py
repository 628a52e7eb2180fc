"""``python -m usdrad.cli``: the ``usdrad`` command."""

import sys

from . import entry

sys.exit(entry())
