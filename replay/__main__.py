"""``python -m ballcal.replay`` runs the ``ballcal`` CLI."""

import sys

from ballcal.replay.cli import main

sys.exit(main())
