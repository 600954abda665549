"""``python -m server``: the same as the ``interact-server`` console script."""

from server.main import main

raise SystemExit(main())
