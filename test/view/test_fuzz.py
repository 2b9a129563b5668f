"""
The view's fuzzer (``bench/fuzz_view.py``), a few cases of each half: content, client frames.

Every kind of mutation runs at least twice, seeded, so a failure repeats with its case number.
``bench/fuzz_view.py --cases 1000`` is the long run; its table is in ``docs/hostile-input.md``.
The time limits of the engine only guard against hangs: no test asserts timing.
"""

from pathlib import Path

from helpers import script_module
import pytest

REPO = Path(__file__).resolve().parents[2]
SEED = 20261225


fuzz_view = script_module(REPO / 'bench' / 'fuzz_view.py')


def test_message_content_never_escapes_the_views_conversions() -> None:
    """
    Absurd stamps, NaN, 1 MB names, 10^5 joints, wrong counts, cut and flipped CDR.

    Eight of each kind, so that a struct.error on the latest stamp (case 8) and a frame id
    kept past 256 bytes (case 26), each only dropped by ``feed``, fail here: with three of
    each and no look at why a message was dropped, this test passed with both bugs back.
    """
    cases, memory = fuzz_view.run_content(8 * len(fuzz_view.CONTENT_KINDS), SEED, 200.0,
                                          lambda line: None)
    assert {c.kind for c in cases} == set(fuzz_view.CONTENT_KINDS)
    assert [(c.number, c.kind, c.note, c.problems) for c in cases if c.problems] == []
    assert {c.outcome for c in cases} == {'converted', 'dropped'}


@pytest.mark.slow
def test_client_frames_leave_the_view_serving(tmp_path: Path) -> None:
    """Garbage, unknown ops and ids, oversized and cut frames: a new client is still served."""
    cases, memory = fuzz_view.run_frames(2 * len(fuzz_view.FRAME_KINDS), SEED, 200.0, 30.0, 5,
                                         tmp_path, lambda line: None)
    assert {c.kind for c in cases} == set(fuzz_view.FRAME_KINDS)
    assert [(c.number, c.kind, c.note, c.problems) for c in cases if c.problems] == []
    assert memory['checks'] == 4
