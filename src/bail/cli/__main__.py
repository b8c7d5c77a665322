"""``python -m bail.cli``: the ``bail`` command."""

import sys

from bail.cli import main

sys.exit(main())
