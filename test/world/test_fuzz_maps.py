"""
The map fuzzer (``bench/fuzz_maps.py``): 63 cases of the same engine, through the real loader.

Each case is one seeded mutation of a valid map (PGM P5 8 and 16 bit, P2, grey / RGB-keyed /
RGBA / LA / palette PNGs, the project's room), so a failure repeats with its case number:
``bench/fuzz_maps.py --cases 1 --start N``. 63 cases are each of the 9 seeds under each of the 7
mutation kinds once. The alarm is only a hang guard (no test asserts timing on the shared
machine). About 3 s: marked ``slow`` (``make test`` runs it, ``make test-fast`` does not).
"""

from pathlib import Path

from helpers import script_module
import pytest

REPO = Path(__file__).resolve().parents[2]


fuzz = script_module(REPO / 'bench' / 'fuzz_maps.py')


@pytest.mark.slow
def test_mutated_maps_load_or_raise_one_map_error(tmp_path: Path) -> None:
    """No exception but MapError, no warning, no hang, one-line messages naming the YAML."""
    cases = fuzz.run_cases(63, tmp_path, master_seed=20261225, timeout=60.0)
    failed = [f'case {c.number} ({c.seed}, {c.kind}: {c.note}): {c.problem}'
              for c in cases if c.outcome == 'FAIL']
    assert not failed, '\n'.join(failed)
    assert {c.kind for c in cases} == set(fuzz.KINDS)
    assert sum(c.outcome == 'MapError' for c in cases) > 20
    assert any(c.outcome == 'grid' for c in cases)
