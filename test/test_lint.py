"""ament_flake8 and ament_pep257 over the package, tests and benchmarks."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = [str(REPO / p) for p in ('diffdrive_ros', 'test', 'bench', 'launch', 'setup.py')]


@pytest.mark.linter
def test_flake8() -> None:
    """The code passes ament_flake8 (99 columns, single quotes, Google import order)."""
    from ament_flake8.main import main_with_errors

    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)


@pytest.mark.linter
def test_pep257() -> None:
    """Docstrings pass ament_pep257."""
    from ament_pep257.main import main

    rc = main(argv=[*PATHS])
    assert rc == 0, 'Found docstring style errors'
