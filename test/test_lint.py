"""ament_flake8 and ament_pep257 over the package, tests and benchmarks."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The same paths in parts of similar size, one test each, so that pytest-xdist's workers share
#: the work: the core and bag layers, the rest of the package, the tests, the rest.
PARTS = {
    'core+bag': ['diffdrive_ros/core', 'diffdrive_ros/bag'],
    'package': sorted(f'diffdrive_ros/{p.name}' for p in (REPO / 'diffdrive_ros').iterdir()
                      if p.name not in ('core', 'bag', '__pycache__', 'py.typed')),
    'test': ['test'],
    'bench+launch': ['bench', 'launch', 'setup.py'],
}


@pytest.mark.linter
@pytest.mark.parametrize('part', sorted(PARTS))
@pytest.mark.slow
def test_flake8(part: str) -> None:
    """The code passes ament_flake8 (99 columns, single quotes, Google import order)."""
    from ament_flake8.main import main_with_errors

    rc, errors = main_with_errors(argv=[str(REPO / p) for p in PARTS[part]])
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)


@pytest.mark.linter
@pytest.mark.parametrize('part', sorted(PARTS))
@pytest.mark.slow
def test_pep257(part: str) -> None:
    """Docstrings pass ament_pep257."""
    from ament_pep257.main import main

    rc = main(argv=[str(REPO / p) for p in PARTS[part]])
    assert rc == 0, 'Found docstring style errors'
