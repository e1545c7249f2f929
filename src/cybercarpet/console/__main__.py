"""``python -m cybercarpet.console``: the live console process (:func:`server.main`)."""

from cybercarpet.console.server import main

raise SystemExit(main())
