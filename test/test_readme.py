"""
The README is the front door, and the pages of ``docs/`` say what the code really does.

The README stays short (the picture, the two commands, the quick starts, the executables, where
to read next) and names every console script. The parameter tables of ``docs/parameters.md``
are exactly what :func:`diffdrive_ros.params.tables.markdown_table` renders from the specs, and
every parameter a node declares (read back from a live node, not from the specs) has a row
there with the same default. Every relative link, anchor and repository path the README, the
pages and the config comments name exists.
"""

from pathlib import Path
import re
from typing import Dict, List

from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.fleet import FLEET_OWN_PARAMS
from diffdrive_ros.params.imu import IMU_PARAMS
from diffdrive_ros.params.policy import POLICY_PARAMS
from diffdrive_ros.params.spec import format_value
from diffdrive_ros.params.tables import markdown_table
from diffdrive_ros.params.trajectory import TRAJECTORY_PARAMS
from diffdrive_ros.params.world import WORLD_PARAMS
import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / 'README.md').read_text()
DOCS = REPO / 'docs'
PAGES = sorted(DOCS.glob('*.md'))
PARAMETERS = (DOCS / 'parameters.md').read_text()
#: The README's limit, about 200 lines: a front door, not the manual.
README_LINES = 200
#: Declared by rclpy itself for every node; the parameters page names them in prose.
RCLPY_BUILTINS = ('use_sim_time', 'start_type_description_service')
ROW = re.compile(r'^\| `([\w.]+)` \| `([^`]*)` \|', re.MULTILINE)
LINK = re.compile(r'\]\(([^)\s]+)\)')
#: A repository path: a top-level folder (or a package layer, named as the docs name them)
#: then a file name with an extension.
PATH = re.compile(r'(?<![\w/.~$-])((?:diffdrive_ros|bench|test|tools|launch|config|urdf|rviz|'
                  r'docs|core|params|messages|nodes|bag)/[\w/.-]*\w\.(?:py|yaml|xacro|rviz|md|'
                  r'png|sh|txt|cfg))\b')


def _table_defaults(table: str) -> Dict[str, str]:
    """Return name -> default from the page's tables after ``<!-- table:NAME -->`` (``a+b``)."""
    rows: Dict[str, str] = {}
    for name in table.split('+'):
        start = PARAMETERS.index(f'<!-- table:{name} -->')
        end = PARAMETERS.find('\n\n', start)
        rows.update(ROW.findall(PARAMETERS[start:end]))
    return rows


def _declared(node: object) -> Dict[str, str]:
    params = node.get_parameters_by_prefix('')
    return {name: format_value(p.value) for name, p in params.items()
            if name not in RCLPY_BUILTINS}


def _console_scripts() -> List[str]:
    scripts = re.findall(r"'(\w+) = diffdrive_ros", (REPO / 'setup.py').read_text())
    assert scripts
    return scripts


def _slug(heading: str) -> str:
    """Return GitHub's anchor for a Markdown heading's text."""
    text = re.sub(r'[^\w\- ]', '', heading.strip().lower())
    return text.replace(' ', '-')


def _anchors(text: str) -> set:
    """Return every heading anchor of a page (a repeated heading gets ``-1``, ``-2``...)."""
    seen: Dict[str, int] = {}
    anchors = set()
    in_code = False
    for line in text.splitlines():
        if line.startswith('```'):
            in_code = not in_code
        match = None if in_code else re.match(r'^#{1,6} (.+)$', line)
        if match:
            slug = _slug(match.group(1))
            count = seen.get(slug, 0)
            seen[slug] = count + 1
            anchors.add(slug if count == 0 else f'{slug}-{count}')
    return anchors


@pytest.mark.ros
@pytest.mark.parametrize('module, cls, table', [('base_node', 'BaseNode', 'base+world+imu'),
                                                ('trajectory_node', 'TrajectoryNode',
                                                 'trajectory')])
def test_every_declared_parameter_is_in_the_parameters_page_with_its_default(
        context: object, module: str, cls: str, table: str) -> None:
    """Start the node, read back every parameter it declares, find each in the page's table."""
    import importlib

    node_class = getattr(importlib.import_module(f'diffdrive_ros.nodes.{module}'), cls)
    node = node_class(context=context)
    try:
        declared = _declared(node)
    finally:
        node.destroy_node()
    documented = _table_defaults(table)
    assert declared, 'the node declared no parameters'
    for builtin in RCLPY_BUILTINS:
        assert f'`{builtin}`' in PARAMETERS
    missing = sorted(set(declared) - set(documented))
    assert not missing, f'{module} parameters missing from docs/parameters.md: {missing}'
    wrong = {n: (declared[n], documented[n]) for n in declared if declared[n] != documented[n]}
    assert not wrong, f'docs/parameters.md defaults differ from the declared ones: {wrong}'


@pytest.mark.ros
def test_fleet_node_parameters_are_its_table_plus_the_base_table(context: object) -> None:
    """fleet_node declares its own table's parameters and every base one but initial_pose."""
    from diffdrive_ros.nodes.fleet_node import FleetNode

    node = FleetNode(context=context)
    try:
        declared = _declared(node)
    finally:
        node.destroy_node()
    documented = {**_table_defaults('base'), **_table_defaults('fleet'),
                  **_table_defaults('world'), **_table_defaults('imu')}
    del documented['initial_pose']
    assert set(declared) == set(documented)
    wrong = {n: (declared[n], documented[n]) for n in declared if declared[n] != documented[n]}
    assert not wrong, f'docs/parameters.md defaults differ from the declared ones: {wrong}'


@pytest.mark.parametrize('specs, table', [(BASE_PARAMS, 'base'),
                                          (TRAJECTORY_PARAMS, 'trajectory'),
                                          (FLEET_OWN_PARAMS, 'fleet'),
                                          (WORLD_PARAMS, 'world'),
                                          (IMU_PARAMS, 'imu'),
                                          (POLICY_PARAMS, 'policy')])
def test_parameter_tables_are_the_generated_ones(specs: tuple, table: str) -> None:
    """Each table of the parameters page is exactly what ``markdown_table`` renders."""
    marker = f'<!-- table:{table} -->'
    rendered = markdown_table(specs)
    assert f'{marker}\n{rendered}\n\n' in PARAMETERS, \
        f'docs/parameters.md: the table after {marker} must be, as generated:\n{rendered}'


def test_the_readme_is_a_front_door() -> None:
    """At most about 200 lines, with the two commands, the picture and every docs page."""
    lines = README.count('\n')
    assert lines <= README_LINES, f'README.md has {lines} lines; move detail into docs/'
    assert 'make test' in README and 'make demo' in README
    match = re.search(r'!\[[^\]]*\]\(([^)]+\.png)\)', README)
    assert match, 'no embedded PNG'
    assert (REPO / match.group(1)).is_file()
    assert PAGES, 'docs/ has no pages'
    linked = {(REPO / target.split('#')[0]).resolve() for target in LINK.findall(README)}
    unlinked = [p.name for p in PAGES if p.resolve() not in linked]
    assert not unlinked, f'README.md does not link {unlinked}'


def test_readme_names_every_executable() -> None:
    """Every console script has a ``ros2 run`` line and a row of the executables table."""
    scripts = _console_scripts()
    for exe in scripts:
        assert f'ros2 run diffdrive_ros {exe}' in README, exe
    section = README[README.index('## Executables'):]
    section = section[:section.find('\n\n', section.index('| --- |'))]
    rows = re.findall(r'^\| `(\w+)[^`]*` \|', section, re.MULTILINE)
    assert sorted(rows) == sorted(scripts)


def test_parameters_page_names_every_config_file() -> None:
    """Every shipped parameter file is named in the parameters page."""
    configs = sorted((REPO / 'config').glob('*.yaml'))
    assert configs
    for cfg in configs:
        assert f'`config/{cfg.name}`' in PARAMETERS, cfg.name


def _documents() -> List[Path]:
    return [REPO / 'README.md', *PAGES]


@pytest.mark.parametrize('page', _documents(), ids=lambda p: p.name)
def test_every_relative_link_and_anchor_exists(page: Path) -> None:
    """A link to a file finds it; a link to ``page#anchor`` finds a heading of that anchor."""
    broken = []
    for target in LINK.findall(page.read_text()):
        if re.match(r'^[a-z]+:', target):
            continue
        path, _, anchor = target.partition('#')
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(target)
        elif anchor and (file.suffix != '.md' or anchor not in _anchors(file.read_text())):
            broken.append(target)
    assert not broken, f'{page.name}: broken links {broken}'


@pytest.mark.parametrize('document', [*_documents(), *sorted((REPO / 'config').glob('*.yaml'))],
                         ids=lambda p: p.name)
def test_every_path_named_exists(document: Path) -> None:
    """A file path named in the README, a page or a config comment exists in the repository."""
    missing = []
    for path in sorted(set(PATH.findall(document.read_text()))):
        if not any((root / path).exists() for root in (REPO, REPO / 'diffdrive_ros')):
            missing.append(path)
    assert not missing, f'{document.relative_to(REPO)} names files that do not exist: {missing}'


def test_nothing_points_outside_the_repository() -> None:
    """The docs and the code cite the lecture note by title, never by a path of one machine."""
    forbidden = ('shared' + '/reference', '/work' + '/')
    files = [*_documents(), REPO / 'package.xml', REPO / 'setup.py', REPO / 'Makefile']
    for folder in ('diffdrive_ros', 'bench', 'launch', 'test', 'config'):
        files += sorted((REPO / folder).rglob('*.py')) + sorted((REPO / folder).rglob('*.yaml'))
    found = [f'{path.relative_to(REPO)}: {word}' for path in files
             for word in forbidden if word in path.read_text()]
    assert not found, found
    citation = 'Phayuth, *My Lecture Note: Mobile Robot*, 2023'
    assert citation in README and citation in (DOCS / 'equations.md').read_text()
