"""``python -m replay`` runs the ``ballcal`` CLI."""

import sys

from replay.cli import main

sys.exit(main())
