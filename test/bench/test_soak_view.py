"""
``bench/soak_view.py`` in short: a client that never reads costs the view its queue, not more.

Twenty seconds of 50 robots with a silent client beside one that reads (the ten minutes are in
``docs/view.md``). Before the gate the view took no ``--client-queue-mib`` (and one silent client
grew its RSS by 1.5 GB): the run failed.
"""

import json
from pathlib import Path
import subprocess
import sys

from helpers import ros_env
import pytest

REPO = Path(__file__).resolve().parents[2]
QUEUE_MIB = 16
#: What else may grow in the view while the silent client is there: the robots' tracks filling
#: (100 of at most 1200 poses), the SDK's and Python's own allocations; far below the 1.5 GB of
#: before, and above what a 20 s run on a loaded machine was seen to need (30 MB).
MARGIN_MB = 64

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_silent_client_costs_at_most_its_queue(tmp_path: Path) -> None:
    """The view's RSS with a silent client stays within its queue and a margin; no error lines."""
    out = tmp_path / 'soak.json'
    done = subprocess.run([sys.executable, str(REPO / 'bench' / 'soak_view.py'), '--duration',
                           '20', '--settle', '10', '--warmup', '5', '--queue-mib',
                           str(QUEUE_MIB), '--json', str(out)], capture_output=True, text=True,
                          env=ros_env(), cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    reading, silent, gone = result['rows']
    assert result['alive'] and result['exit'] == 0 and result['tracebacks'] == 0
    assert result['channels'] >= 300  # 6 per robot and /tf, /robot_description...
    assert result['dropped']['silent'] > 0  # it fell behind, and lost its oldest messages
    assert silent['rss_max'] <= reading['rss_end'] + QUEUE_MIB * 1.05 + MARGIN_MB
    assert gone['rss_end'] <= silent['rss_max']
    assert result['errors'] == 0
    assert reading['reader'] > 0 and gone['reader'] > 0  # the reader is served throughout
