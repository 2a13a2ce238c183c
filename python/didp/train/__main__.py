"""``python -m didp.train`` (and ``torchrun … -m didp.train``): see `didp.train`."""

from didp.train.cli import main

raise SystemExit(main())
