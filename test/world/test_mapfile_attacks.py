"""Map files that lie, found in review: numbers as yaml-cpp reads them, bounds, PNG keys, PGM."""

from pathlib import Path
import struct
import tracemalloc
from typing import List
import warnings
import zlib

from diffdrive_ros.world.mapfile import load_map, MapError, place_origin, read_map_yaml
from diffdrive_ros.world.occupancy import grid_from_occupancy, OccupancyError
import numpy as np
from PIL import Image, TiffImagePlugin
import pytest

FIELDS = {'image': 'm.pgm', 'resolution': '0.05', 'origin': '[0, 0, 0]', 'negate': '0',
          'occupied_thresh': '0.65', 'free_thresh': '0.25'}


def write(tmp_path: Path, **over: str) -> Path:
    """Write m.pgm (black, white) and m.yaml with the FIELDS, as text, overridden."""
    (tmp_path / 'm.pgm').write_bytes(b'P5\n2 1\n255\n\x00\xff')
    path = tmp_path / 'm.yaml'
    path.write_text(''.join(f'{k}: {v}\n' for k, v in {**FIELDS, **over}.items()))
    return path


@pytest.mark.parametrize('text,value', [('5e-2', 0.05), ('1.0e-1', 0.1), ('5E-2', 0.05),
                                        ('.05', 0.05), ('+0.05', 0.05)])
def test_numbers_yaml_cpp_reads_are_numbers(tmp_path: Path, text: str, value: float) -> None:
    """map_io's yaml-cpp reads 5e-2 as 0.05; PyYAML's YAML 1.1 rules made it a string."""
    assert read_map_yaml(write(tmp_path, resolution=text)).resolution == value


def test_leading_zeros_are_decimal_as_in_yaml_cpp(tmp_path: Path) -> None:
    """An origin [010, -012, 0] is (10, -12) as map_io reads it, not octal (8, -10)."""
    meta = read_map_yaml(write(tmp_path, origin='[010, -012, 0]'))
    assert meta.origin == (10.0, -12.0, 0.0)


@pytest.mark.parametrize('text', ['0x10', '1_0', '1:30', '0o10'])
def test_numbers_yaml_cpp_refuses_are_refused(tmp_path: Path, text: str) -> None:
    """Hex, underscores, sexagesimal, 0o: not numbers to yaml-cpp's as<double>, nor here."""
    with pytest.raises(MapError, match="field 'resolution' must be a number"):
        read_map_yaml(write(tmp_path, resolution=text))


def test_a_key_given_twice_is_refused(tmp_path: Path) -> None:
    """A resolution given twice: one line naming the key (PyYAML took the last)."""
    path = write(tmp_path)
    path.write_text(path.read_text() + 'resolution: -1\n')
    with pytest.raises(MapError, match="found the key 'resolution' twice") as err:
        load_map(path)
    assert '\n' not in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize('text', ['1.0e-300', '5.0e-324', '1.0e-4', '1.0e+39', '1.0e+300'])
def test_a_resolution_out_of_bounds_is_one_map_error(tmp_path: Path, text: str) -> None:
    """1e-300 and 5e-324 made base_node die in its start check (ValueError, OverflowError)."""
    with pytest.raises(MapError, match=r"field 'resolution' must be a cell edge in \[0.001, "):
        load_map(write(tmp_path, resolution=text))
    with pytest.raises(OccupancyError, match='info.resolution must be a cell edge'):
        grid_from_occupancy([0], 1, 1, float(text), (0.0, 0.0, 0.0))


def test_the_bounds_keep_ordinary_maps(tmp_path: Path) -> None:
    """1 mm and 1 km cells, an origin 100 km away: loaded."""
    for text in ('0.001', '1000'):
        assert load_map(write(tmp_path, resolution=text)).resolution == float(text)
    assert load_map(write(tmp_path, origin='[-1.0e+5, 1.0e+5, 0]')).origin[:2] == (-1e5, 1e5)


@pytest.mark.parametrize('x,y', [(1e300, 0.0), (0.0, -1.7e308), (2e8, 0.0)])
def test_an_origin_beyond_reach_is_one_map_error(tmp_path: Path, x: float, y: float) -> None:
    """A corner 1e300 m away (no cell is representable there): refused, file and topic."""
    with pytest.raises(MapError, match="field 'origin' must lie within 2147483648 cells"):
        load_map(write(tmp_path, origin=f'[{x!r}, {y!r}, 0.0]'))
    with pytest.raises(OccupancyError, match='info.origin must lie within'):
        grid_from_occupancy([0], 1, 1, 0.05, (x, y, 0.0))


def test_an_applied_yaw_is_wrapped() -> None:
    """A yaw of 1e300 as written is placed as the same angle in (-pi, pi] (0.25 untouched)."""
    yaw = place_origin((0.0, 0.0, 1e300), 'apply')[2]
    assert -3.2 < yaw <= 3.2
    assert place_origin((1.0, 2.0, 0.25), 'apply') == (1.0, 2.0, 0.25)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack('>I', len(data)) + kind + data + struct.pack('>I', zlib.crc32(kind + data))


def _png(width: int, depth: int, colour_type: int, row: bytes, trns: bytes) -> bytes:
    ihdr = struct.pack('>IIBBBBB', width, 1, depth, colour_type, 0, 0, 0)
    return (b'\x89PNG\r\n\x1a\n' + _chunk(b'IHDR', ihdr) + _chunk(b'tRNS', trns)
            + _chunk(b'IDAT', zlib.compress(b'\x00' + row)) + _chunk(b'IEND', b''))


# 4-bit grey 0, 8, 15 with 15 (white) transparent; 2-bit 0..3 with 3 (white) transparent.
# trinary: the key (3 * 255 + 0) / 1020 -> occ 0.25, not < 0.25: -1 (it was read as free)
LOW_BIT = [
    (4, bytes([0x08, 0xf0]), 3, 15, 'trinary', [100, -1, -1]),
    (4, bytes([0x08, 0xf0]), 3, 15, 'scale', [100, 54, -1]),
    (2, bytes([0b00011011]), 4, 3, 'trinary', [100, -1, -1, -1]),
    (2, bytes([0b00011011]), 4, 3, 'scale', [100, 100, 21, -1]),
]


@pytest.mark.parametrize('depth,row,width,key,mode,expected', LOW_BIT)
def test_a_low_bit_grey_png_keeps_its_trns_key(tmp_path: Path, depth: int, row: bytes,
                                               width: int, key: int, mode: str,
                                               expected: List[int]) -> None:
    """Pillow scales 2- and 4-bit grey to 0..255 but not the key: it matched nothing."""
    (tmp_path / 'k.png').write_bytes(_png(width, depth, 0, row, struct.pack('>H', key)))
    path = write(tmp_path, image='k.png', mode=mode)
    assert load_map(path).values.tolist() == [expected]


def test_a_sixteen_bit_rgb_png_with_a_trns_key_is_refused(tmp_path: Path) -> None:
    """Pillow reads 16-bit RGB as 8 bits: the key 0x00ff matched white (0xffff); raw is read."""
    row = struct.pack('>9H', 0, 0, 0, 0x1a1a, 0x1a1a, 0x1a1a, 0xffff, 0xffff, 0xffff)
    (tmp_path / 'k.png').write_bytes(_png(3, 16, 2, row, struct.pack('>3H', 0xff, 0xff, 0xff)))
    for mode in ('scale', 'trinary'):
        with pytest.raises(MapError, match='k.png is a 16-bit RGB PNG with a tRNS colour key') \
                as e:
            load_map(write(tmp_path, image='k.png', mode=mode))
        assert '\n' not in str(e.value)
    # raw mode ignores alpha: read (0x1a1a is 26 / 255 exactly; 0xffff is 255: beyond 100)
    assert load_map(write(tmp_path, image='k.png', mode='raw')).values.tolist() == [[0, 26, -1]]


@pytest.mark.parametrize('data', [b'P5\n+2 1\n255\n\x00\xff', b'P5\n2 1\n2_55\n\x00\xff',
                                  b'P2\n2 1\n255\n+0 255\n', b'P2\n2 1\n255\n0 25_5\n'])
def test_pgm_numbers_are_digits_only(tmp_path: Path, data: bytes) -> None:
    """'+2' and '2_55' were read by Python's int(); GraphicsMagick reads digits only."""
    path = write(tmp_path)
    (tmp_path / 'm.pgm').write_bytes(data)
    with pytest.raises(MapError, match='m.pgm has (a )?PGM (header|data) that is not'):
        load_map(path)


def test_an_ascii_pgm_loads_in_a_few_bytes_per_cell(tmp_path: Path) -> None:
    """A 1024 x 1024 P2: traced peak under 6 bytes per cell (a Python int per token before)."""
    rng = np.random.default_rng(3)
    rows = rng.choice([0, 205, 254], size=(1024, 1024))
    path = write(tmp_path)  # writes a 2 x 1 m.pgm: replaced by the P2 image
    (tmp_path / 'm.pgm').write_text('P2\n1024 1024\n255\n'
                                    + '\n'.join(' '.join(map(str, r)) for r in rows) + '\n')
    load_map(path)  # imports and caches first
    tracemalloc.start()
    try:
        grid = load_map(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # 205 -> occ 0.196 < free_thresh 0.25: free
    assert grid.values[::-1].tolist() == np.where(rows == 0, 100, 0).tolist()
    assert peak / grid.values.size < 6.0


def _palette_png(tmp_path: Path, size: int, seed: int, trns: bool) -> Image.Image:
    rng = np.random.default_rng(seed)
    img = Image.fromarray(rng.integers(0, 256, size=(size, size), dtype=np.uint8), 'P')
    img.putpalette(rng.integers(0, 256, size=768, dtype=np.uint8).tobytes())
    extra = {'transparency': rng.integers(0, 256, size=256, dtype=np.uint8).tobytes()} \
        if trns else {}
    img.save(tmp_path / 'p.png', **extra)
    return Image.open(tmp_path / 'p.png')


@pytest.mark.parametrize('trns', [False, True])
@pytest.mark.parametrize('mode', ['trinary', 'scale', 'raw'])
def test_a_palette_png_reads_as_its_colours(tmp_path: Path, mode: str, trns: bool) -> None:
    """Random palette (and tRNS alphas): the same cells as the image Pillow converts."""
    img = _palette_png(tmp_path, 64, 11, trns)
    img.convert('RGBA' if trns else 'RGB').save(tmp_path / 'c.png')
    expected = load_map(write(tmp_path, image='c.png', mode=mode)).values
    assert (load_map(write(tmp_path, image='p.png', mode=mode)).values == expected).all()


def test_a_palette_png_loads_in_a_few_bytes_per_cell(tmp_path: Path) -> None:
    """A 1024 x 1024 palette PNG with tRNS: under 6 bytes per cell (8 before: RGBA, copied)."""
    _palette_png(tmp_path, 1024, 12, True)
    path = write(tmp_path, image='p.png')
    load_map(path)  # imports and caches first
    tracemalloc.start()
    try:
        grid = load_map(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak / grid.values.size < 6.0


def _tiff_with_a_tag_past_its_end(path: Path, offset: bool) -> None:
    """Write a 3 x 1 TIFF whose ImageDescription claims 1 MiB (or lies past the end)."""
    info = TiffImagePlugin.ImageFileDirectory_v2()
    info[270] = 'a map description'
    Image.fromarray(np.array([[0, 128, 255]], np.uint8)).save(path, tiffinfo=info)
    data = bytearray(path.read_bytes())
    ifd = struct.unpack('<I', data[4:8])[0]
    for i in range(struct.unpack('<H', data[ifd:ifd + 2])[0]):
        entry = ifd + 2 + 12 * i
        if struct.unpack('<H', data[entry:entry + 2])[0] == 270:
            data[entry + 4:entry + 12] = struct.pack('<II', 17, len(data) - 4) if offset \
                else struct.pack('<II', 1 << 20, 8)
    path.write_bytes(bytes(data))


def test_pillow_warnings_become_part_of_one_line(tmp_path: Path) -> None:
    """A damaged TIFF: Pillow's UserWarning (two stderr lines) ends the MapError or is warned."""
    _tiff_with_a_tag_past_its_end(tmp_path / 'w.tif', offset=False)
    path = write(tmp_path, image='w.tif')
    said: List[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        grid = load_map(path, warn=said.append)
    assert grid.values.tolist() == [[100, -1, 0]]
    assert said == [f'map image {tmp_path / "w.tif"}: Pillow warned while reading it: Tag data '
                    'larger than file. Skipping tag 270']
    _tiff_with_a_tag_past_its_end(tmp_path / 'w.tif', offset=True)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        with pytest.raises(MapError, match='w.tif is not an image .*; Pillow warned: ') as err:
            load_map(path)
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('mode,expected', [('trinary', [100, 100, -1, 0]),
                                           ('scale', [100, 100, 97, 0])])
def test_a_pgm_of_another_maxval_is_scaled_to_sixteen_bits_as_magick_does(
        tmp_path: Path, mode: str, expected: List[int]) -> None:
    """
    Maxval 100: 35 is 22937 / 65535 (occ 0.650004 > 0.65: occupied), not 35 / 100 (0.65).

    36 is 23593 / 65535: occ 0.639994, rint(97.4985) = 97 in scale mode (36 / 100 gave
    rint(97.5) = 98).
    """
    path = write(tmp_path, mode=mode)
    (tmp_path / 'm.pgm').write_bytes(b'P5\n4 1\n100\n' + bytes([0, 35, 36, 100]))
    assert load_map(path).values.tolist() == [expected]


def test_a_map_of_one_long_row_loads_in_a_few_bytes_per_cell(tmp_path: Path) -> None:
    """A 2^21 x 1 PGM: under 4 bytes per cell (one block of the whole row before: 5)."""
    rng = np.random.default_rng(4)
    row = rng.choice(np.array([0, 205, 254], dtype=np.uint8), size=1 << 21)
    path = write(tmp_path)
    (tmp_path / 'm.pgm').write_bytes(b'P5\n%d 1\n255\n' % row.size + row.tobytes())
    load_map(path)  # imports and caches first
    tracemalloc.start()
    try:
        grid = load_map(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert (grid.values[0] == np.where(row == 0, 100, 0)).all()
    assert peak / grid.values.size < 4.0


def test_a_map_topic_beyond_max_cells_is_refused_as_a_file_is() -> None:
    """A 4097 x 4096 OccupancyGrid: refused naming the limit (a file's image of it already was)."""
    with pytest.raises(OccupancyError, match='4097 x 4096, beyond the limit of 16777216 cells'):
        grid_from_occupancy(bytes(4097 * 4096), 4097, 4096, 0.05, (0.0, 0.0, 0.0))
    assert grid_from_occupancy(bytes(4096 * 4096), 4096, 4096, 0.05, (0.0, 0.0, 0.0)).width \
        == 4096
