"""``python -m clfusion``: the ``clfusion`` command (where no console script is on PATH)."""

import sys

from clfusion.cli.main import main

sys.exit(main())
