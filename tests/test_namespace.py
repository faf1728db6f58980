"""The five folders are imported only as ``ballcal.*``: no module of the tree imports a bare
``schemas``/``capture``/``detect``/``calibrate``/``replay``, which would load a second copy of
the package from the checkout (and fail in an installed wheel)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("schemas", "capture", "detect", "calibrate", "replay")


def test_running_the_pipeline_loads_no_bare_package() -> None:
    code = (
        "import sys\n"
        "from ballcal.replay.cli import main\n"
        "rc = main(['demo', '--frames', '12', '--no-rrd'])\n"
        f"bare = sorted(m for m in sys.modules if m.split('.')[0] in {PACKAGES!r})\n"
        "print('BARE', bare)\n"
        "sys.exit(rc)\n"
    )
    # cwd is the checkout, where a bare `import detect` would succeed silently.
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "BARE []" in res.stdout, res.stdout[-2000:]
