"""``python -m gimbalctl``: the same entry point as the ``gimbalctl`` console script."""

from gimbalctl.cli import main

raise SystemExit(main())
