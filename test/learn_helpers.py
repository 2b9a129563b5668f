"""Paths the learning environments' tests share: the room map and base.yaml."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOM = str(REPO / 'maps' / 'room.yaml')
WAREHOUSE = str(REPO / 'maps' / 'warehouse.yaml')
BASE = str(REPO / 'config' / 'base.yaml')
