"""
The import rule of the core: the standard library, numpy and the core itself, nothing else.

The exceptions, by name: the numba engines (``raycast_jit.py``, ``contact_jit.py``) and
``jit.py``, which compiles their kernels, import numba, an optional dependency; ``raycast.py``
and ``contact.py`` load their engine lazily (``jit.engine``) and fall back to numpy without it.
"""

import ast
from pathlib import Path
import sys
from typing import List

import diffdrive_ros.core
import pytest

CORE = Path(diffdrive_ros.core.__file__).resolve().parent
ALLOWED = frozenset(sys.stdlib_module_names) | {'numpy'}
#: Modules that may import more, and what.
EXTRA = {name: {'numba'} for name in ('jit.py', 'raycast_jit.py', 'contact_jit.py')}
MODULES = sorted(CORE.rglob('*.py'))


def _imports(path: Path) -> List[str]:
    """Return every module an import statement of ``path`` names, anywhere in the file."""
    names = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.append('.' * node.level + (node.module or ''))
    return names


def _allowed(name: str, extra: frozenset = frozenset()) -> bool:
    if name.startswith('.'):  # relative: inside the core package
        return True
    return name.split('.')[0] in ALLOWED | extra or name.startswith('diffdrive_ros.core.') \
        or name == 'diffdrive_ros.core'


@pytest.mark.parametrize('path', MODULES, ids=lambda p: p.name)
def test_core_module_imports_only_stdlib_numpy_and_core(path: Path) -> None:
    """No ROS, no parameters, no bag layer: only ``sys.stdlib_module_names``, numpy, the core."""
    extra = frozenset(EXTRA.get(path.name, ()))
    bad = [name for name in _imports(path) if not _allowed(name, extra)]
    assert not bad, f'{path.name} imports {bad}'


def test_the_rule_sees_the_imports_it_forbids(tmp_path: Path) -> None:
    """The check itself fails on a ROS, a yaml and a package-level import, wherever they are."""
    probe = tmp_path / 'probe.py'
    probe.write_text('import math\nimport numpy as np\nfrom .kinematics import Geometry\n'
                     'from diffdrive_ros.core.limits import Limits\n'
                     'def f():\n    import rclpy\n'
                     'import yaml\nfrom diffdrive_ros.params.base import BASE_PARAMS\n')
    assert sorted(n for n in _imports(probe) if not _allowed(n)) == [
        'diffdrive_ros.params.base', 'rclpy', 'yaml']
    assert len(MODULES) >= 10
