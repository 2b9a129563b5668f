"""Shared set-up of the learning environments' tests: a NavConfig of base.yaml in the room."""

from learn_helpers import BASE, ROOM
import pytest


@pytest.fixture
def room_nav():
    """Return a factory of NavConfigs of base.yaml in the room (keywords passed on)."""
    from diffdrive_ros.learn.config import nav_config

    def make(**kwargs):
        return nav_config(BASE, maps=[ROOM], **kwargs)
    return make
