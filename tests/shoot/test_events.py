"""The shot's progress events: a phase outside PHASES is a programming error, caught at once."""

from __future__ import annotations

import pytest

from app.errors import InvalidParameterError
from app.shoot.events import PHASES, ShotProgress


def progress(phase: str) -> ShotProgress:
    return ShotProgress(phase=phase, layer_number=1, layer_count=3, photo_number=2, photo_count=12,
                        elapsed_s=1.0, remaining_s=3.0)


@pytest.mark.parametrize("phase", PHASES)
def test_every_listed_phase_is_accepted(phase):
    assert progress(phase).fraction == pytest.approx(0.25)


@pytest.mark.parametrize("phase", ["saving", "done", ""])
def test_a_phase_the_session_never_enters_is_refused(phase):
    with pytest.raises(InvalidParameterError, match="unknown shot phase"):
        progress(phase)
