"""``python -m quadmj``: the ``quadmj`` command."""

from quadmj.cli import main

raise SystemExit(main())
