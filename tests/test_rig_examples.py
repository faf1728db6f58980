"""The shipped example rigs load and round-trip."""

from __future__ import annotations

import pytest

from ballcal.schemas import parse_rig
from ballcal.schemas.rig import dump_rig
from tests.conftest import RIGS


@pytest.mark.parametrize("path", sorted(RIGS.glob("*.yaml")), ids=lambda p: p.stem)
def test_example_rig_round_trips(path: object) -> None:
    from ballcal.schemas import load_rig

    rig = load_rig(str(path))
    again = parse_rig(dump_rig(rig))
    assert again == rig
    assert rig.sensor(rig.reference).ref_from_sensor is not None
