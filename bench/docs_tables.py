"""
The benchmarks' tables in ``docs/benchmarks.md``: one writer for every ``bench/*.py``.

A script given ``--markdown FILE`` writes its table into FILE between ``<!-- bench:NAME -->``
and ``<!-- /bench:NAME -->``, replacing what was there (the two markers alone reserve the place
in a page), or appending the block at the end when the page has no such markers,
under one line that says what ran (the command line), when (UTC), on which commit
(``git rev-parse --short HEAD`` at the start, ``-dirty`` when the measured code,
``diffdrive_ros/`` or ``bench/``, differs from it), and the machine's load average
(``os.getloadavg()``) at the start and at the end of the run. No table is pasted by hand:
:func:`blocks` parses the blocks back, and ``test/bench/test_docs_tables.py`` checks that every
block of ``docs/benchmarks.md`` is exactly what :func:`render` writes.

Usage in a script (``bench/`` is on the path when a bench script runs)::

    import docs_tables
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('fleet', argv)
    ...
    if args.markdown:
        run.write(args.markdown, table)
"""

import argparse
from dataclasses import dataclass
import datetime
import os
from pathlib import Path
import re
import shlex
import subprocess
import sys
from typing import Dict, Optional, Sequence, Tuple

REPO = Path(__file__).resolve().parents[1]
BEGIN = '<!-- bench:{name} -->'
END = '<!-- /bench:{name} -->'
_LOAD = r'\d+\.\d\d \d+\.\d\d \d+\.\d\d'
STAMP = re.compile(
    r'\*`(?P<command>[^`]+)`: (?P<date>\d{4}-\d\d-\d\d \d\d:\d\d) UTC, commit '
    r'(?P<commit>[0-9a-f]{7,40}(?:-dirty)?), load (?P<load_start>' + _LOAD + r') at the start '
    r'and (?P<load_end>' + _LOAD + r') at the end \(1, 5, 15 min\), (?P<cores>\d+) cores\.\*')
#: A block's name: a script's, or ``NAME-SUFFIX`` for its second table (``--block``).
NAME = r'\w+(?:-[a-z0-9]+)?'
BLOCK = re.compile(r'^<!-- bench:(?P<name>' + NAME + r') -->\n(?P<body>.*?)\n'
                   r'<!-- /bench:(?P=name) -->$', re.MULTILINE | re.DOTALL)

Load = Tuple[float, float, float]


@dataclass(frozen=True)
class Block:
    """
    One benchmark's table as written into the docs page.

    :param name: the benchmark (``bench/NAME.py``).
    :param command: the command line that ran it, ``--markdown`` left out.
    :param date: start time, UTC, ``YYYY-MM-DD HH:MM``.
    :param commit: the short commit hash, with ``-dirty`` for uncommitted changes.
    :param load_start: the 1, 5 and 15 minute load averages when the run started.
    :param load_end: the same when it ended.
    :param cores: ``os.cpu_count()``.
    :param table: the Markdown the script produced (a table, and any lines around it).
    """

    name: str
    command: str
    date: str
    commit: str
    load_start: Load
    load_end: Load
    cores: int
    table: str


def _load_text(load: Load) -> str:
    return ' '.join(f'{x:.2f}' for x in load)


def render(block: Block) -> str:
    """
    Return the block as it stands in the page, markers included.

    :param block: the block.
    :returns: the Markdown text, from the opening to the closing marker.
    """
    stamp = (f'*`{block.command}`: {block.date} UTC, commit {block.commit}, load '
             f'{_load_text(block.load_start)} at the start and {_load_text(block.load_end)} '
             f'at the end (1, 5, 15 min), {block.cores} cores.*')
    return '\n'.join([BEGIN.format(name=block.name), stamp, '', block.table.strip('\n'),
                      END.format(name=block.name)])


def blocks(text: str) -> Dict[str, Block]:
    """
    Parse every benchmark block of a page.

    :param text: the page.
    :returns: name -> block.
    :raises ValueError: on a block whose stamp line is not the one :func:`render` writes, a
        name given twice, or an opening marker without its closing one.
    """
    found: Dict[str, Block] = {}
    for match in BLOCK.finditer(text):
        name = match.group('name')
        stamp, _, table = match.group('body').partition('\n\n')
        fields = STAMP.fullmatch(stamp)
        if fields is None:
            raise ValueError(f'bench:{name}: the line under the marker is not a stamp: {stamp!r}')
        if name in found:
            raise ValueError(f'bench:{name} appears twice')
        found[name] = Block(
            name, fields['command'], fields['date'], fields['commit'],
            tuple(float(x) for x in fields['load_start'].split()),
            tuple(float(x) for x in fields['load_end'].split()), int(fields['cores']), table)
    opened = set(re.findall(r'<!-- bench:(' + NAME + r') -->', text))
    if opened != set(found):
        raise ValueError(f'blocks with no table written by their script, or no closing marker: '
                         f'{sorted(opened - set(found))}')
    return found


def replace(text: str, block: Block) -> str:
    """
    Return ``text`` with the block of the same name replaced, or appended when there is none.

    :param text: the page.
    :param block: the new block.
    :returns: the new page.
    """
    new = render(block)
    pattern = re.compile(re.escape(BEGIN.format(name=block.name)) + r'\n(?:.*?\n)?'
                         + re.escape(END.format(name=block.name)), re.DOTALL)
    if pattern.search(text):
        return pattern.sub(lambda _: new, text, count=1)
    return (text.rstrip('\n') + '\n\n' if text.strip() else '') + new + '\n'


def commit(root: Path = REPO) -> str:
    """Return the short commit of a checkout, ``-dirty`` when the measured code differs."""
    def git(*args: str) -> str:
        return subprocess.run(['git', '-C', str(root), *args], check=True, text=True,
                              capture_output=True).stdout.strip()
    head = git('rev-parse', '--short', 'HEAD')
    dirty = git('status', '--porcelain', '--', 'diffdrive_ros', 'bench')
    return head + ('-dirty' if dirty else '')


def checkout_name(path: str) -> str:
    """
    Name an older checkout (``--before DIR``) by its commit, never by a path of this machine.

    :param path: the checkout's directory.
    :returns: its short commit (``-dirty`` as :func:`commit`), or the directory's own name
        when it is not a git work tree (a ``git archive`` export named after its commit).
    """
    try:
        return commit(Path(path))
    except (OSError, subprocess.CalledProcessError):
        return Path(path).name


def add_option(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--markdown FILE`` to a benchmark's parser.

    :param parser: the script's parser.
    """
    parser.add_argument('--markdown', type=Path, metavar='FILE', default=None,
                        help='also write the table into FILE (docs/benchmarks.md) between '
                             'the markers of this benchmark, with the date, commit and load')


def _command(name: str, argv: Sequence[str]) -> str:
    """Return the command line without ``--markdown FILE``, ``--before DIR`` as its commit."""
    kept, skip, before = [], False, False
    for arg in argv:
        if skip:
            skip = False
        elif before:
            before = False
            kept.append(checkout_name(arg))
        elif arg == '--markdown':
            skip = True
        elif arg == '--before':
            before = True
            kept.append(arg)
        elif arg.startswith('--before='):
            kept.append('--before=' + checkout_name(arg.split('=', 1)[1]))
        elif not arg.startswith('--markdown='):
            kept.append(arg)
    return shlex.join([f'bench/{name}.py', *kept])


class Run:
    """
    A benchmark run: what :func:`start` noted at the start, written out by :meth:`write`.

    :param name: the benchmark (``bench/NAME.py``).
    :param argv: its arguments.
    :param block: the block it writes: ``NAME`` (default), or ``NAME-SUFFIX`` for a second
        table of the same script (``bench/world.py --block world-large``).
    """

    def __init__(self, name: str, argv: Optional[Sequence[str]],
                 block: Optional[str] = None) -> None:
        if block is not None and not re.fullmatch(re.escape(name) + r'(-[a-z0-9]+)?', block):
            raise ValueError(f'block {block!r}: {name} or {name}-SUFFIX (lower case)')
        self.name = name if block is None else block
        self.command = _command(name, sys.argv[1:] if argv is None else argv)
        self.date = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M')
        self.commit = commit()  # at the start: the code that runs, and no git is found late
        self.load_start: Load = os.getloadavg()

    def block(self, table: str) -> Block:
        """
        Return the block for ``table``, with the load now as the end load.

        :param table: the Markdown the benchmark produced.
        :returns: the block.
        """
        return Block(self.name, self.command, self.date, self.commit, self.load_start,
                     os.getloadavg(), os.cpu_count() or 1, table)

    def write(self, path: Path, table: str) -> None:
        """
        Write the table into ``path``, replacing this benchmark's block, and say so.

        :param path: the page (created when missing).
        :param table: the Markdown the benchmark produced.
        """
        path = Path(path)
        text = path.read_text() if path.exists() else ''
        path.write_text(replace(text, self.block(table)))
        print(f'table written into {path} (bench:{self.name})', flush=True)


def start(name: str, argv: Optional[Sequence[str]] = None, block: Optional[str] = None) -> Run:
    """
    Note the start of a benchmark run: the time, the commit, the load and the command line.

    :param name: the benchmark (``bench/NAME.py``).
    :param argv: its arguments (default ``sys.argv[1:]``).
    :param block: the block written, ``NAME`` or ``NAME-SUFFIX`` (default ``NAME``).
    :returns: the run, whose :meth:`Run.write` writes the table.
    :raises ValueError: on a block not of this benchmark.
    """
    return Run(name, argv, block)
