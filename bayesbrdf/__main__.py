"""``python -m bayesbrdf``: the command line, as the ``bayesbrdf`` script."""

from bayesbrdf.cli import main

raise SystemExit(main())
