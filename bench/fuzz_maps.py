"""
Mutation fuzzer for map files: ``load_map`` on mutated PGM, PNG and YAML files.

Seeds are valid maps written here (``write_seeds``): 8-bit and 16-bit binary PGM (P5), an ASCII
PGM (P2), grey, RGB with a tRNS colour key, RGBA, grey + alpha and palette PNGs, in the three
modes, and the project's ``maps/room.yaml``. Each case copies one seed (YAML and image) and
applies one seeded mutation:

* ``bitflip``: one to eight bits of the image flipped;
* ``truncate``: the image cut at an arbitrary offset;
* ``header``: an absurd size in the image's header (a PGM's width, height or maxval; a PNG's
  ``IHDR`` width or height, its CRC fixed or not): 0, negative, 2^31 - 1, 2^32 + k, 20000, a
  400-digit number, a word;
* ``value``: one YAML field given an absurd value or type: 10^400, -10^400, NaN, +-inf, 1e308,
  0, negative, a string, a list, a mapping, null, a boolean, a list nested 200 deep, a 50 KB
  string;
* ``missing``: one YAML field removed (or the whole document empty);
* ``yaml``: the YAML text damaged: bits flipped, cut, nested 60,000 deep, an alias bomb, a
  2 MiB file, binary junk, a timestamp that is no date, duplicate keys, 5,000 more keys;
* ``path``: ``image`` names no file, a directory, ``/dev/zero``, ``/dev/null``, a FIFO, the YAML
  itself, an empty file, a symlink loop, a 5,000-character name, a name with a NUL or a newline.

Every case is loaded in this process through the real loader
(:func:`diffdrive_ros.world.mapfile.load_map`) with the process's address space capped at its
size plus ``--memory-mb`` and a ``--timeout`` s alarm. A case passes when the loader returns a
grid or raises :class:`~diffdrive_ros.world.mapfile.MapError` whose message is one line that
names the YAML; it fails on any other exception, a warning, the alarm (a hang), or a message of
more than one line or 1,000 characters. The table gives the outcomes per mutation, the slowest
cases and the largest peak-RSS growth of a case.

Run: ``.venv/bin/python bench/fuzz_maps.py [--cases 1000] [--seed 1] [--markdown
docs/hostile-input.md]``. ``test/world/test_fuzz_maps.py`` runs 50 cases of the same engine.
"""

import argparse
import contextlib
from dataclasses import dataclass
import os
from pathlib import Path
import resource
import shutil
import signal
import struct
import sys
import tempfile
import time
import traceback
from typing import Any, Callable, Dict, List, Optional, Sequence
import warnings
import zlib

import numpy as np

KINDS = ('bitflip', 'truncate', 'header', 'value', 'missing', 'yaml', 'path')
FIELDS = ('image', 'mode', 'resolution', 'origin', 'negate', 'occupied_thresh', 'free_thresh')
REPO = Path(__file__).resolve().parents[1]


@dataclass
class Seed:
    """A valid map: its YAML and image file names in the seeds directory."""

    name: str
    yaml: str
    image: str
    fields: Dict[str, Any]


def _yaml_text(fields: Dict[str, Any]) -> str:
    lines = []
    for key, value in fields.items():
        lines.append(f'{key}: {value}')
    return '\n'.join(lines) + '\n'


def write_seeds(directory: Path) -> List[Seed]:
    """Write the seed maps into ``directory`` (each a YAML and its image)."""
    from PIL import Image

    rng = np.random.default_rng(11)
    grey = rng.choice(np.array([0, 205, 254], dtype=np.uint8), size=(24, 32))
    grey[0, :] = grey[-1, :] = 0
    seeds = []

    def add(name: str, image: str, mode: str, **extra: Any) -> None:
        fields = {'image': image, 'mode': mode, 'resolution': 0.05,
                  'origin': '[-0.8, -0.6, 0.0]', 'negate': 0, 'occupied_thresh': 0.65,
                  'free_thresh': 0.25, **extra}
        (directory / f'{name}.yaml').write_text(_yaml_text(fields))
        seeds.append(Seed(name, f'{name}.yaml', image, fields))

    (directory / 'p5.pgm').write_bytes(b'P5\n# seed\n32 24\n255\n' + grey.tobytes())
    add('p5', 'p5.pgm', 'trinary')
    wide = (grey.astype(np.uint16) * 257).astype('>u2')
    (directory / 'p5_16.pgm').write_bytes(b'P5\n32 24\n65535\n' + wide.tobytes())
    add('p5_16', 'p5_16.pgm', 'scale')
    body = '\n'.join(' '.join(str(v) for v in row) for row in grey)
    (directory / 'p2.pgm').write_text(f'P2\n# ascii\n32 24\n255\n{body}\n')
    add('p2', 'p2.pgm', 'raw')
    Image.fromarray(grey, 'L').save(directory / 'grey_key.png', transparency=205)
    add('grey_key', 'grey_key.png', 'trinary')
    rgb = np.stack([grey, grey, grey], axis=2)
    Image.fromarray(rgb, 'RGB').save(directory / 'rgb_key.png', transparency=(205, 205, 205))
    add('rgb_key', 'rgb_key.png', 'scale', negate='true')
    rgba = np.concatenate([rgb, np.where(grey == 205, 0, 255).astype(np.uint8)[:, :, None]],
                          axis=2)
    Image.fromarray(rgba, 'RGBA').save(directory / 'rgba.png')
    add('rgba', 'rgba.png', 'scale')
    la = np.stack([grey, np.full_like(grey, 255)], axis=2)
    Image.fromarray(la, 'LA').save(directory / 'la.png')
    add('la', 'la.png', 'trinary')
    Image.fromarray(rgba, 'RGBA').convert('P').save(directory / 'palette.png')
    add('palette', 'palette.png', 'trinary')
    shutil.copy(REPO / 'maps' / 'room.pgm', directory / 'room.pgm')
    shutil.copy(REPO / 'maps' / 'room.yaml', directory / 'room.yaml')
    seeds.append(Seed('room', 'room.yaml', 'room.pgm', {}))
    return seeds


# --------------------------------------------------------------------------- mutations

HUGE_TEXT = ['0', '-1', '-32', '2147483647', '4294967297', '20000', '1' + '0' * 399, 'many',
             '4096', '65536', '99999999999999999999']
ABSURD = ['1' + '0' * 400, '-1' + '0' * 400, '.nan', '.inf', '-.inf', '1e308', '0', '-0.05',
          "'0.05'", '[1, 2, 3]', '{a: 1}', 'null', 'true', '[' * 200 + ']' * 200,
          "'" + 'x' * 50_000 + "'", '[.nan, 0, 0]', '[0, 0, ' + '9' * 400 + ']',
          '[1e400, 0, 0]', '[0, 0]', '[0, 0, 0, 0]', "[0, 0, 'z']", '!!binary aGVsbG8=',
          '2001-02-03', '0x7fffffffffffffff', "'trinary\\nraw'", '[[[0]]]', '-1', '2', '1.5']


def _flip(data: bytearray, rng: np.random.Generator, bits: int) -> None:
    for _ in range(bits):
        k = int(rng.integers(len(data)))
        data[k] ^= 1 << int(rng.integers(8))


def _mutate_header(path: Path, rng: np.random.Generator) -> str:
    data = bytearray(path.read_bytes())
    value = HUGE_TEXT[int(rng.integers(len(HUGE_TEXT)))]
    if data[:2] in (b'P2', b'P5'):
        text = bytes(data[:64])
        tokens = text.split(b'\n')
        # header lines: magic, [comment], "w h", maxval
        lines = [t for t in tokens[:4] if not t.startswith(b'#')]
        size_line = lines[1]
        which = int(rng.integers(3))
        w, h = size_line.split()[:2]
        maxval = lines[2]
        parts = [w, h, maxval]
        parts[which] = value.encode()
        new_head = b'\n'.join([lines[0], parts[0] + b' ' + parts[1], parts[2]]) + b'\n'
        old_len = len(b'\n'.join(tokens[:4 if tokens[1].startswith(b'#') else 3])) + 1
        out = new_head + bytes(data[old_len:])
        path.write_bytes(out)
        return f"PGM {('width', 'height', 'maxval')[which]} {value[:20]}"
    if data[:8] == b'\x89PNG\r\n\x1a\n':
        number = int(value) if value.lstrip('-').isdigit() and len(value) < 12 else 20000
        number &= 0xffffffff
        which = int(rng.integers(2))
        data[16 + 4 * which:20 + 4 * which] = struct.pack('>I', number)
        fix = bool(rng.integers(2))
        if fix:
            data[29:33] = struct.pack('>I', zlib.crc32(bytes(data[12:29])) & 0xffffffff)
        path.write_bytes(bytes(data))
        return f"PNG IHDR {('width', 'height')[which]} {number}{' (CRC fixed)' if fix else ''}"
    _flip(data, rng, 4)
    path.write_bytes(bytes(data))
    return 'bits flipped (no header known)'


def _fields(yaml_path: Path) -> Dict[str, str]:
    out = {}
    for line in yaml_path.read_text().splitlines():
        key, _, value = line.partition(':')
        if key.strip():
            out[key.strip()] = value.strip()
    return out


def _mutate_yaml_text(yaml_path: Path, rng: np.random.Generator) -> str:
    text = yaml_path.read_text()
    choice = int(rng.integers(9))
    if choice == 0:
        data = bytearray(text.encode())
        _flip(data, rng, int(rng.integers(1, 9)))
        yaml_path.write_bytes(bytes(data))
        return 'YAML bits flipped'
    if choice == 1:
        cut = int(rng.integers(len(text)))
        yaml_path.write_text(text[:cut])
        return f'YAML cut at {cut}'
    if choice == 2:
        yaml_path.write_text(text + 'extra: ' + '[' * 60_000 + '\n')
        return 'nested 60,000 deep'
    if choice == 3:
        bomb = 'a: &a [x, x, x, x, x, x, x, x, x]\n' + ''.join(
            f'{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n'
            for p, c in zip('abcdefgh', 'bcdefghi'))
        key = FIELDS[int(rng.integers(len(FIELDS)))]
        lines = [f'{key}: *i' if line.startswith(key + ':') else line
                 for line in text.splitlines()]
        yaml_path.write_text(bomb + '\n'.join(lines) + '\n')
        return f'alias bomb as {key}'
    if choice == 4:
        yaml_path.write_text(text + '# ' + 'x' * (2 << 20) + '\n')
        return '2 MiB YAML'
    if choice == 5:
        yaml_path.write_bytes(bytes(rng.integers(0, 256, 512, dtype=np.uint8)))
        return 'binary junk'
    if choice == 6:
        yaml_path.write_text(text + 'when: 2001-02-30\n')
        return 'a timestamp that is no date'
    if choice == 7:
        yaml_path.write_text(text + 'resolution: 0\nresolution: 1\n')
        return 'duplicate keys'
    yaml_path.write_text(text + ''.join(f'k{i}: {i}\n' for i in range(5000)))
    return '5,000 more keys (under 64 KiB)'


def _mutate_path(case: Path, yaml_path: Path, rng: np.random.Generator) -> str:
    choice = int(rng.integers(11))
    if choice == 0:
        target = 'missing.pgm'
    elif choice == 1:
        (case / 'adir').mkdir()
        target = 'adir'
    elif choice == 2:
        target = '/dev/zero'
    elif choice == 3:
        target = '/dev/null'
    elif choice == 4:
        os.mkfifo(case / 'fifo')
        target = 'fifo'
    elif choice == 5:
        target = yaml_path.name
    elif choice == 6:
        (case / 'empty.png').write_bytes(b'')
        target = 'empty.png'
    elif choice == 7:
        os.symlink(case / 'loop_b', case / 'loop_a')
        os.symlink(case / 'loop_a', case / 'loop_b')
        target = 'loop_a'
    elif choice == 8:
        target = 'x' * 5000 + '.pgm'
    elif choice == 9:
        target = 'bad\x00name.pgm'
    else:
        target = 'bad\nFORGED LINE.pgm'
    fields = _fields(yaml_path)
    fields['image'] = repr(target) if choice >= 9 else f"'{target}'"
    if choice >= 9:
        fields['image'] = '"' + target.replace('\x00', '\\0').replace('\n', '\\n') + '"'
    yaml_path.write_text(_yaml_text(fields))
    return f'image: {target[:30]!r}'


def mutate(seed: Seed, seeds_dir: Path, case: Path, kind: str,
           rng: np.random.Generator) -> str:
    """Copy ``seed`` into ``case`` and apply one mutation of ``kind``; return what was done."""
    case.mkdir()
    shutil.copy(seeds_dir / seed.yaml, case / seed.yaml)
    shutil.copy(seeds_dir / seed.image, case / seed.image)
    yaml_path, image = case / seed.yaml, case / seed.image
    if kind == 'bitflip':
        data = bytearray(image.read_bytes())
        bits = int(rng.integers(1, 9))
        _flip(data, rng, bits)
        image.write_bytes(bytes(data))
        return f'{bits} bits'
    if kind == 'truncate':
        data = image.read_bytes()
        cut = int(rng.integers(len(data)))
        image.write_bytes(data[:cut])
        return f'cut at {cut} of {len(data)}'
    if kind == 'header':
        return _mutate_header(image, rng)
    fields = _fields(yaml_path)
    if kind == 'value':
        key = list(fields)[int(rng.integers(len(fields)))]
        value = ABSURD[int(rng.integers(len(ABSURD)))]
        fields[key] = value
        yaml_path.write_text(_yaml_text(fields))
        return f'{key}: {value[:24]}'
    if kind == 'missing':
        if rng.integers(10) == 0:
            yaml_path.write_text('')
            return 'empty YAML'
        key = list(fields)[int(rng.integers(len(fields)))]
        del fields[key]
        yaml_path.write_text(_yaml_text(fields))
        return f'no {key}'
    if kind == 'yaml':
        return _mutate_yaml_text(yaml_path, rng)
    return _mutate_path(case, yaml_path, rng)


# --------------------------------------------------------------------------- running

class Hang(BaseException):
    """Raised by the alarm: the case ran past its time limit."""


@dataclass
class Case:
    """One mutated map and how the loader did on it."""

    number: int
    seed: str
    kind: str
    note: str
    outcome: str  # 'grid', 'MapError' or 'FAIL'
    problem: str
    seconds: float
    memory_mb: float


def _max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def load_case(yaml_path: Path, timeout: float) -> tuple:
    """Load one map in process; return (outcome, problem)."""
    from diffdrive_ros.world.mapfile import load_map, MapError

    said: List[str] = []

    def alarm(signum: int, frame: Any) -> None:
        raise Hang()

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            try:
                load_map(yaml_path, warn=said.append)
                outcome, problem = 'grid', ''
            except MapError as err:
                text = str(err)
                outcome, problem = 'MapError', ''
                if '\n' in text or '\r' in text:
                    outcome, problem = 'FAIL', 'MapError of more than one line'
                elif len(text) > 1000:
                    outcome, problem = 'FAIL', f'MapError of {len(text)} characters'
                elif str(yaml_path) not in text:
                    outcome, problem = 'FAIL', 'MapError not naming the YAML: ' + text[:200]
            except Hang:
                outcome, problem = 'FAIL', f'hang: over {timeout} s'
            except Exception:  # noqa: B902 - the fuzzer reports anything else that escapes
                outcome = 'FAIL'
                problem = 'exception: ' + traceback.format_exc().strip().splitlines()[-1]
        signal.setitimer(signal.ITIMER_REAL, 0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    if outcome != 'FAIL' and caught:
        outcome, problem = 'FAIL', f'warning: {caught[0].category.__name__}: {caught[0].message}'
    if outcome != 'FAIL' and len(said) > 1:
        outcome, problem = 'FAIL', f'{len(said)} origin warnings, not one'
    return outcome, problem


def run_case(number: int, seeds: Sequence[Seed], seeds_dir: Path, work: Path,
             master_seed: int, timeout: float) -> Case:
    """Build and run case ``number`` (repeatable: its mutation depends on the seeds only)."""
    rng = np.random.default_rng([master_seed, number])
    seed = seeds[number % len(seeds)]
    kind = KINDS[(number // len(seeds)) % len(KINDS)]
    case_dir = work / f'case{number:05d}'
    note = mutate(seed, seeds_dir, case_dir, kind, rng)
    rss0 = _max_rss_mb()
    start = time.perf_counter()
    outcome, problem = load_case(case_dir / seed.yaml, timeout)
    seconds = time.perf_counter() - start
    shutil.rmtree(case_dir, ignore_errors=True)
    return Case(number, seed.name, kind, note, outcome, problem, seconds, _max_rss_mb() - rss0)


@contextlib.contextmanager
def address_space_cap(extra_mb: int):
    """Cap this process's address space at its current size plus ``extra_mb``."""
    with open('/proc/self/statm') as handle:
        pages = int(handle.read().split()[0])
    current = pages * os.sysconf('SC_PAGE_SIZE')
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (current + extra_mb * 2 ** 20, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def run_cases(count: int, work: Path, master_seed: int = 1, start: int = 0,
              timeout: float = 20.0, memory_mb: int = 1024,
              report: Optional[Callable[[Case], None]] = None) -> List[Case]:
    """
    Write the seeds into ``work`` and run ``count`` cases from number ``start``.

    :param report: called with each case that fails, as it happens.
    """
    from diffdrive_ros.world.mapfile import load_map

    seeds_dir = work / 'seeds'
    seeds_dir.mkdir()
    seeds = write_seeds(seeds_dir)
    for seed in seeds:  # every seed loads (and the imports happen outside the cap)
        load_map(seeds_dir / seed.yaml)
    cases = []
    with address_space_cap(memory_mb):
        for number in range(start, start + count):
            case = run_case(number, seeds, seeds_dir, work, master_seed, timeout)
            cases.append(case)
            if case.outcome == 'FAIL' and report is not None:
                report(case)
    return cases


def table(cases: Sequence[Case], seconds: float, memory_mb: int, timeout: float) -> str:
    """Return the Markdown table of outcomes per mutation kind, the slowest, the largest."""
    lines = [f'{len(cases)} cases in {seconds:.0f} s (each: address space capped at the '
             f'process + {memory_mb} MB, alarm at {timeout:g} s)', '',
             '| mutation | cases | grid | MapError | FAIL | slowest (s) |',
             '| --- | --- | --- | --- | --- | --- |']
    for kind in KINDS + ('all',):
        mine = [c for c in cases if kind in ('all', c.kind)]
        if not mine:
            continue
        count = {o: sum(c.outcome == o for c in mine) for o in ('grid', 'MapError', 'FAIL')}
        name = f'**{kind}**' if kind == 'all' else kind
        lines.append(f"| {name} | {len(mine)} | {count['grid']} | {count['MapError']} | "
                     f"{count['FAIL']} | {max(c.seconds for c in mine):.3f} |")
    lines.append('')
    for c in sorted(cases, key=lambda c: -c.seconds)[:3]:
        lines.append(f'slowest: {c.seconds:.3f} s, case {c.number} ({c.seed}, {c.kind}: '
                     f'{c.note}), {c.outcome}')
    grown = max(cases, key=lambda c: c.memory_mb)
    lines.append(f'largest peak-RSS growth in a case: {grown.memory_mb:.0f} MB (case '
                 f'{grown.number}: {grown.seed}, {grown.kind}: {grown.note})')
    return '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the fuzz campaign and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--start', type=int, default=0, help='first case number')
    parser.add_argument('--timeout', type=float, default=20.0, help='alarm per case (s)')
    parser.add_argument('--memory-mb', type=int, default=1024,
                        help='address space allowed beyond the process size')
    parser.add_argument('--dir', type=Path, default=None)
    # imported here: test/world/test_fuzz_maps.py loads this file by path
    import docs_tables
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('fuzz_maps', argv)
    work = Path(tempfile.mkdtemp(prefix='fuzz_maps_', dir=args.dir))
    try:
        began = time.monotonic()
        cases = run_cases(args.cases, work, args.seed, args.start, args.timeout,
                          args.memory_mb, report=lambda c: print(
                              f'case {c.number} ({c.seed}, {c.kind}: {c.note}): {c.problem}',
                              flush=True))
        elapsed = time.monotonic() - began
        text = table(cases, elapsed, args.memory_mb, args.timeout)
        print(text)
        if args.markdown:
            run.write(args.markdown, text)
        return 1 if any(c.outcome == 'FAIL' for c in cases) else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
