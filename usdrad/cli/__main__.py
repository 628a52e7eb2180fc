"""``python -m usdrad.cli``: the ``usdrad`` command."""

import sys

from . import main

sys.exit(main())
