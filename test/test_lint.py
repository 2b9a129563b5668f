"""
ament_flake8 over the package, tests and benchmarks, with ament_pep257's docstring rules.

ament_flake8 runs flake8-docstrings, which is pydocstyle: the same parse and checks as
ament_pep257, then reports the pep257 convention's codes only. With ``docstring-convention =
all`` it reports every pydocstyle code but the ``extend-ignore`` list of ament_flake8's
configuration, which is ament_pep257's ignore list: exactly the codes ament_pep257 checks (held
by :func:`test_the_docstring_rules_are_ament_pep257s`). So one pydocstyle pass per file checks
both tools' rules, instead of pydocstyle once inside flake8 and once more for ament_pep257.
"""

import configparser
import contextlib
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


def _ament_config() -> configparser.ConfigParser:
    import ament_flake8

    parser = configparser.ConfigParser()
    parser.read(Path(ament_flake8.__file__).parent / 'configuration' / 'ament_flake8.ini')
    return parser


@pytest.fixture(scope='module')
def config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return ament_flake8's configuration with ``docstring-convention = all``."""
    parser = _ament_config()
    parser['flake8']['docstring-convention'] = 'all'
    path = tmp_path_factory.mktemp('lint') / 'flake8.ini'
    with open(path, 'w', encoding='utf-8') as handle:
        parser.write(handle)
    return path


def _flake8(config: Path, paths: list) -> list:
    """
    Run ament_flake8 on ``paths`` from the configuration's directory; return its errors.

    ament_flake8 walks its working directory for ``AMENT_IGNORE`` and names every directory
    there that starts with ``.`` or ``_`` an exclude; from the repository that is the whole
    ``.venv`` and hundreds of names matched against every file checked (about 3 s of CPU for
    the tests' part). The paths are absolute and the same files are checked; none of ours
    is excluded that way (``__pycache__`` holds no ``.py``).
    """
    from ament_flake8.main import main_with_errors

    with contextlib.chdir(config.parent):
        rc, errors = main_with_errors(argv=['--config', str(config)] + [str(p) for p in paths])
    assert rc == 0 or errors, rc
    return errors


@pytest.mark.linter
@pytest.mark.parametrize('part', sorted(PARTS))
@pytest.mark.slow
def test_flake8(part: str, config: Path) -> None:
    """
    The code passes ament_flake8 (99 columns, single quotes, Google import order).

    And ament_pep257: reST docstrings, their summary line in the imperative, and the rest.
    """
    errors = _flake8(config, [REPO / p for p in PARTS[part]])
    assert not errors, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(
        errors)


@pytest.mark.linter
def test_the_docstring_rules_are_ament_pep257s(config: Path, tmp_path: Path) -> None:
    """flake8 here reports exactly the docstring codes ament_pep257 checks; both catch D413."""
    from ament_pep257.main import _ament_ignore, main as pep257_main
    from pydocstyle.violations import ErrorRegistry

    every = set(ErrorRegistry.get_error_codes())
    ignored = {c.strip() for c in _ament_config()['flake8']['extend-ignore'].split(',')}
    assert {c for c in ignored if c.startswith('D')} == set(_ament_ignore)
    assert every - ignored == every - set(_ament_ignore)
    # D413 (no blank line after the last section) is not a pep257-convention code: only the
    # 'all' convention makes flake8 report it, as ament_pep257 does.
    sample = tmp_path / 'sample.py'
    sample.write_text('"""Module."""\n\n\ndef f() -> None:\n    """\n    Do it.\n\n'
                      '    Returns\n    -------\n    nothing\n    """\n', encoding='utf-8')
    errors = _flake8(config, [sample])
    assert [e.split(': ', 1)[1][:4] for e in errors if ': D' in e] == ['D413'], errors
    assert pep257_main(argv=[str(sample)]) != 0
