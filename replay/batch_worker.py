"""What a worker process of ``ballcal batch --engine local`` starts with.

The local pool's forkserver imports this module once (last of
:data:`replay.batch.PRELOAD`), so that every pool worker forked from it — and every worker
that replaces a dead one — inherits, instead of paying for them in its first task:

* the modules a log's task imports on first use, beyond those of ``PRELOAD``
  (the thread-pool control, the message classes, the centres and calibration readers);
* the detector's per-process tables (:func:`detect.shards.warm_up`).

Without it each new worker built the tables (about half a second of CPU) during its first
log. Importing it anywhere else only costs that time; results are the same either way.
"""

from __future__ import annotations

import mcap.writer  # noqa: F401 - the centres log's writer
import mcap_protobuf.schema  # noqa: F401 - its schema registration
import threadpoolctl  # noqa: F401 - replay.batch: one BLAS thread per log

import ballcal.calibrate.hemisphere  # the calibration stage (2D LiDARs)
import ballcal.replay.centres  # noqa: F401 - the calibration stage's centres reader
from ballcal.detect.shards import warm_up

warm_up()
