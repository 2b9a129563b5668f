"""Without gymnasium or pettingzoo: one line saying how to install them, no traceback."""

import subprocess
import sys

from learn_helpers import REPO
import pytest

#: Runs ``code`` with gymnasium and pettingzoo hidden (``sys.modules[name] = None``).
HIDE = ("import sys\nsys.modules['gymnasium'] = None\nsys.modules['pettingzoo'] = None\n")


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', HIDE + code], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


def test_the_package_and_the_numpy_parts_import_without_them() -> None:
    """diffdrive_ros.learn imports (nothing registered); the observation and engine work."""
    done = _run('import diffdrive_ros.learn as L\n'
                'from diffdrive_ros.learn import batch, observation\n'
                'print(L.register())\n')
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == 'False'


@pytest.mark.parametrize('module', ['nav', 'vector', 'fleet'])
def test_an_environment_says_how_to_install_them(module: str) -> None:
    """Importing an environment raises MissingDependency: the pip line, one line."""
    done = _run(f'try:\n    import diffdrive_ros.learn.{module}\n'
                'except ImportError as err:\n    print(type(err).__name__, err)\n')
    assert done.returncode == 0, done.stderr
    line = done.stdout.strip()
    assert line.startswith('MissingDependency the learning environments need ')
    assert line.endswith('pip install gymnasium pettingzoo') and '\n' not in line


def test_the_bench_says_it_in_one_line_and_exits_2() -> None:
    """bench/learn.py, a command line: the one line on stderr, exit 2, no traceback."""
    done = _run("sys.argv = ['learn.py', '--no-ros']\nsys.path.insert(0, 'bench')\n"
                "import runpy\nrunpy.run_path('bench/learn.py', run_name='__main__')\n")
    assert done.returncode == 2
    assert done.stderr.strip() == ('learn bench: the learning environments need gymnasium: '
                                   'pip install gymnasium pettingzoo')
