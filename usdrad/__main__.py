"""``python -m usdrad``: the ``usdrad`` command."""

import sys

from .cli import main

sys.exit(main())
