"""``python -m visuoteach``: the same as the ``visuoteach`` command."""

import sys

from visuoteach.cli import main

sys.exit(main())
