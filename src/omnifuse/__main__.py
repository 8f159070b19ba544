"""``python -m omnifuse``: the same entry point as the ``omnifuse`` console script."""

from omnifuse.cli import main

raise SystemExit(main())
