import pytest

from sim.room import Room


@pytest.fixture
def room65() -> Room:
    return Room.rectangle(6.0, 5.0)
