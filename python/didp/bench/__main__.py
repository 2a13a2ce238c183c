"""``python -m didp.bench``: see :mod:`didp.bench`."""

import sys

from didp.bench.cli import main

sys.exit(main())
