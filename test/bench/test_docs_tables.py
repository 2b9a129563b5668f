"""
``docs/benchmarks.md``: every benchmark table is written by its script (``bench/docs_tables.py``).

Each block of the page is parsed back and must be exactly what the writer renders, with a date,
a commit and the load; every benchmark script has its block and offers ``--markdown``. The
fuzzers of hostile input (:data:`PAGES`) write theirs into ``docs/hostile-input.md``, checked
the same way.
"""

import ast
import datetime
from pathlib import Path
import re
from typing import Any

from helpers import script_module
import pytest

REPO = Path(__file__).resolve().parents[2]
PAGE = REPO / 'docs' / 'benchmarks.md'
SCRIPTS = sorted(p.stem for p in (REPO / 'bench').glob('*.py') if p.stem != 'docs_tables')
#: Scripts whose block is on another page than docs/benchmarks.md.
PAGES = {name: REPO / 'docs' / 'hostile-input.md' for name in ('fuzz_maps', 'fuzz_view')}


#: Second tables of a script, in blocks ``NAME-SUFFIX`` (``--block``): the block, its script.
SECOND = {'world-large': 'world'}


docs_tables = script_module(REPO / 'bench' / 'docs_tables.py')


def test_every_benchmark_has_a_block_on_its_page() -> None:
    """The scripts, and no others, each have one parsed block: on their page, or benchmarks.md."""
    assert set(SCRIPTS) == {'base_node', 'batch', 'feedforward', 'fleet', 'fuzz_bags',
                            'fuzz_maps', 'fuzz_view', 'map_load', 'scan', 'replay', 'soak',
                            'soak_view', 'view', 'world', 'imu', 'learn'}
    assert sorted(set(docs_tables.blocks(PAGE.read_text())) - set(SECOND)) == sorted(
        set(SCRIPTS) - set(PAGES))
    assert set(SECOND) <= set(docs_tables.blocks(PAGE.read_text()))
    for page in set(PAGES.values()):
        assert sorted(docs_tables.blocks(page.read_text())) == sorted(
            name for name, where in PAGES.items() if where == page)


def test_the_readme_shows_the_views_cost_as_the_page_does() -> None:
    """The README's view block (both cost figures, issue 18) is the benchmarks page's, verbatim."""
    readme = docs_tables.blocks((REPO / 'README.md').read_text())
    assert set(readme) == {'view'}
    assert readme['view'] == docs_tables.blocks(PAGE.read_text())['view']


def test_the_view_page_shows_the_soak_as_the_benchmarks_page_does() -> None:
    """docs/view.md's soak block (issue 26) is the benchmarks page's, verbatim."""
    view = docs_tables.blocks((REPO / 'docs' / 'view.md').read_text())
    assert set(view) == {'soak_view'}
    assert view['soak_view'] == docs_tables.blocks(PAGE.read_text())['soak_view']


@pytest.mark.parametrize('name', SCRIPTS + sorted(SECOND))
def test_each_block_is_what_the_script_wrote(name: str) -> None:
    """The block renders back to itself, and its stamp holds a date, a commit and the load."""
    text = PAGES.get(name, PAGE).read_text()
    block = docs_tables.blocks(text)[name]
    assert docs_tables.render(block) in text
    assert block.command.split()[0] == f'bench/{SECOND.get(name, name)}.py'
    assert '--markdown' not in block.command
    started = datetime.datetime.strptime(block.date, '%Y-%m-%d %H:%M')
    assert datetime.datetime(2026, 1, 1) < started
    assert re.fullmatch(r'[0-9a-f]{7,40}(-dirty)?', block.commit)
    for load in (block.load_start, block.load_end):
        assert len(load) == 3 and all(0 <= x < 1000 for x in load)
    assert block.cores >= 1
    lines = block.table.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith('| '))
    assert re.fullmatch(r'\|( --- \|)+', lines[header + 1])
    width = lines[header].count('|')
    rows = [line for line in lines[header + 2:] if line.startswith('|')]
    assert rows and all(row.count('|') == width for row in rows)


@pytest.mark.parametrize('name', SCRIPTS)
def test_each_script_offers_markdown_and_writes_with_its_own_name(name: str) -> None:
    """The script adds ``--markdown`` and starts its run under its own file name."""
    tree = ast.parse((REPO / 'bench' / f'{name}.py').read_text())
    calls = {(node.func.attr, tuple(a.value for a in node.args if isinstance(a, ast.Constant)))
             for node in ast.walk(tree) if isinstance(node, ast.Call)
             and isinstance(node.func, ast.Attribute) and isinstance(node.func.value, ast.Name)
             and node.func.value.id == 'docs_tables'}
    assert ('add_option', ()) in calls
    assert any(func == 'start' and args[:1] == (name,) for func, args in calls), calls


def _block(table: str = '| a | b |\n| --- | --- |\n| 1 | 2 |', name: str = 'fleet') -> Any:
    return docs_tables.Block(name, f'bench/{name}.py --duration 4', '2026-12-16 18:00', 'abc1234',
                             (0.5, 1.25, 2.0), (3.0, 2.5, 2.25), 2, table)


def test_write_replaces_its_own_block_and_keeps_the_rest(tmp_path: Path) -> None:
    """A second write replaces the block; the prose and the other blocks stay as they were."""
    page = tmp_path / 'benchmarks.md'
    page.write_text('# Benchmarks\n\nprose\n\n<!-- bench:fleet -->\n<!-- /bench:fleet -->\n\n'
                    'more prose\n')
    run = docs_tables.start('fleet', ['--duration', '4', '--markdown', str(page)])
    assert run.command == 'bench/fleet.py --duration 4'
    run.write(page, '| a |\n| --- |\n| 1 |')
    run.write(page, '| a |\n| --- |\n| 2 |')
    other = docs_tables.start('soak', ['--markdown=' + str(page)])
    other.write(page, '| b |\n| --- |\n| 3 |')
    text = page.read_text()
    found = docs_tables.blocks(text)
    assert sorted(found) == ['fleet', 'soak']
    assert found['fleet'].table == '| a |\n| --- |\n| 2 |'
    assert found['soak'].command == 'bench/soak.py'
    assert text.startswith('# Benchmarks\n\nprose\n\n<!-- bench:fleet -->\n')
    assert '<!-- /bench:fleet -->\n\nmore prose\n' in text
    assert text.count('<!-- bench:fleet -->') == 1


def test_render_and_blocks_round_trip() -> None:
    """What render writes, blocks reads back field for field."""
    block = _block()
    assert docs_tables.blocks('x\n\n' + docs_tables.render(block) + '\n') == {'fleet': block}


@pytest.mark.parametrize('edit', [
    lambda t: t.replace('commit abc1234', 'commit (pasted)'),
    lambda t: t.replace('load 0.50 1.25 2.00', 'load 0.5'),
    lambda t: t.replace('2026-12-16 18:00 UTC', 'yesterday'),
    lambda t: t.replace('<!-- /bench:fleet -->', ''),
])
def test_a_block_not_in_the_writers_format_is_refused(edit: Any) -> None:
    """A stamp edited by hand, or a block left open, does not parse."""
    with pytest.raises(ValueError):
        docs_tables.blocks(edit(docs_tables.render(_block())))


def test_an_older_checkout_is_named_by_its_commit_not_its_path(tmp_path: Path) -> None:
    """``--before DIR`` is stamped as the checkout's commit (or a plain export's name)."""
    run = docs_tables.start('fleet', ['--before', str(REPO), '--markdown', 'docs/x.md'])
    assert run.command == f'bench/fleet.py --before {docs_tables.commit(REPO)}'
    export = tmp_path / 'd97e4a1'
    export.mkdir()
    run = docs_tables.start('view', [f'--before={export}', '--readme', 'README.md'])
    assert run.command == 'bench/view.py --before=d97e4a1 --readme README.md'
    assert str(tmp_path) not in run.command


def test_a_second_block_of_a_script_is_named_after_it_and_stamped_with_the_script(
        tmp_path: Path) -> None:
    """--block world-large writes that block, its stamp naming bench/world.py; others refused."""
    page = tmp_path / 'benchmarks.md'
    run = docs_tables.start('world', ['--ns', '3000', '--block', 'world-large'], 'world-large')
    assert run.command == 'bench/world.py --ns 3000 --block world-large'
    run.write(page, '| a |\n| --- |\n| 1 |')
    assert set(docs_tables.blocks(page.read_text())) == {'world-large'}
    for bad in ('fleet', 'world-', 'worldx', 'world-Large'):
        with pytest.raises(ValueError, match='world or world-SUFFIX'):
            docs_tables.start('world', [], bad)
