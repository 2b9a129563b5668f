"""
The import rules of the whole package, as tests: a layer order, and no cycle anywhere.

The layers, lowest first, and what each may import of the package (besides itself and the
package's root ``diffdrive_ros``):

=============  ==============================================  ===========================
layer          may import                                      what it is
=============  ==============================================  ===========================
``core``       nothing (numpy and the standard library only)   the math, ROS-free
``bag``        ``core``                                        MCAP / rosbag2 I/O, CDR
``params``     ``core``                                        parameter specs -> config
``world``      ``core``                                        map files -> grids
``learn``      ``core``, ``params``, ``world``                 learning environments, no ROS
``messages``   ``core``, ``bag``                               labels and CDR encoding
``nodes``      ``core``, ``bag``, ``params``, ``world``,       the ROS nodes
               ``messages``, ``learn``
``replay``     ``core``, ``bag``, ``params``, ``messages``     bag replay
``view``       ``core``, ``bag``, ``messages``                 the live view's bridge
``tools``      ``core``, ``bag``, ``params``, ``world``,       command-line tools
               ``messages``, ``replay``, ``view``, ``learn``
=============  ==============================================  ===========================

So nodes and tools never import each other (a tool starts nodes as processes), and replay runs
the same core as the nodes without importing them. Every import counts, at module level or
inside a function. :mod:`test.core.test_imports` holds the core to numpy and the standard
library.
"""

import ast
from pathlib import Path
from typing import Dict, List, Set

import diffdrive_ros
import pytest

PACKAGE = Path(diffdrive_ros.__file__).resolve().parent

ALLOWED: Dict[str, Set[str]] = {
    'core': set(),
    'bag': {'core'},
    'params': {'core'},
    'world': {'core'},
    'learn': {'core', 'params', 'world'},
    'messages': {'core', 'bag'},
    'nodes': {'core', 'bag', 'params', 'world', 'messages', 'learn'},
    'replay': {'core', 'bag', 'params', 'messages'},
    'view': {'core', 'bag', 'messages'},
    'tools': {'core', 'bag', 'params', 'world', 'messages', 'replay', 'view', 'learn'},
}


def _modules(root: Path) -> Dict[str, Path]:
    """Return every module of the package under ``root``: dotted name -> file."""
    found = {}
    for path in sorted(root.rglob('*.py')):
        parts = (root.name,) + path.relative_to(root).with_suffix('').parts
        name = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
        found[name] = path
    return found


def import_graph(root: Path) -> Dict[str, Set[str]]:
    """
    Return module -> the package's modules it imports, anywhere in its file.

    ``from a.b import c`` counts as importing ``a.b.c`` where that is a module, else ``a.b``.

    :param root: the package folder.
    """
    modules = _modules(root)
    graph: Dict[str, Set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == '__init__.py' else name.rsplit('.', 1)[0]
        targets: Set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names if a.name in modules)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split('.')[:len(package.split('.')) - node.level + 1]
                    target = '.'.join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ''
                if target not in modules:
                    continue
                subs = {f'{target}.{a.name}' for a in node.names} & set(modules)
                targets.update(subs or {target})
        targets.discard(name)
        graph[name] = targets
    return graph


def layer_of(module: str) -> str:
    """Return the layer of a dotted module name (``''`` for the package root)."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def cycles(graph: Dict[str, Set[str]]) -> List[List[str]]:
    """Return one cycle per strongly connected group of more than one node (Tarjan)."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    found: List[List[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


GRAPH = import_graph(PACKAGE)


def test_every_layer_is_in_the_table() -> None:
    """A new sub-package must be given its place in the order."""
    layers = {layer_of(m) for m in GRAPH} - {''}
    assert layers <= set(ALLOWED), f'layers not in ALLOWED: {sorted(layers - set(ALLOWED))}'


@pytest.mark.parametrize('layer', sorted(ALLOWED))
def test_layer_imports_only_the_layers_below(layer: str) -> None:
    """Each layer imports only what the table allows."""
    bad = sorted(f'{m} -> {t}' for m, targets in GRAPH.items() if layer_of(m) == layer
                 for t in targets
                 if layer_of(t) not in ALLOWED[layer] | {layer, ''})
    assert not bad, f'{layer} imports beyond its layer: {bad}'


def test_no_import_cycle_between_modules() -> None:
    """No two modules import each other, directly or through others."""
    assert cycles(GRAPH) == []


def test_no_import_cycle_between_layers() -> None:
    """The layers themselves form no cycle."""
    layers: Dict[str, Set[str]] = {}
    for m, targets in GRAPH.items():
        layers.setdefault(layer_of(m), set()).update(
            layer_of(t) for t in targets if layer_of(t) != layer_of(m))
    assert cycles(layers) == []


def test_the_rules_see_what_they_forbid(tmp_path: Path) -> None:
    """The checks find a cycle, a relative import and an import inside a function."""
    pkg = tmp_path / 'diffdrive_ros'
    (pkg / 'tools').mkdir(parents=True)
    (pkg / 'nodes').mkdir()
    for init in (pkg, pkg / 'tools', pkg / 'nodes'):
        (init / '__init__.py').write_text('')
    (pkg / 'tools' / 'a.py').write_text('from . import b\n')
    (pkg / 'tools' / 'b.py').write_text('def f():\n    from diffdrive_ros.tools.a import x\n')
    (pkg / 'tools' / 'c.py').write_text('from diffdrive_ros.nodes import base_node\n')
    (pkg / 'nodes' / 'base_node.py').write_text('')
    graph = import_graph(pkg)
    assert cycles(graph) == [['diffdrive_ros.tools.a', 'diffdrive_ros.tools.b']]
    assert graph['diffdrive_ros.tools.c'] == {'diffdrive_ros.nodes.base_node'}
    assert layer_of('diffdrive_ros.nodes.base_node') not in ALLOWED['tools']
