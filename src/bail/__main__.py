"""``python -m bail``: the ``bail`` command."""

import sys

from bail.cli import main

sys.exit(main())
