"""map_server map files (diffdrive_ros.world.mapfile): map_io's three modes, cell by cell."""

from pathlib import Path
import struct
import tracemalloc
from typing import Any, Dict
import warnings

from diffdrive_ros.world.mapfile import (load_map, MapError, MODES, origin_yaw_note, read_image,
                                         read_map_yaml, save_map)
from helpers import png_claiming
import numpy as np
from PIL import Image
import pytest

BASE = {'resolution': 0.05, 'origin': [0.0, 0.0, 0.0], 'negate': 0, 'occupied_thresh': 0.65,
        'free_thresh': 0.25}


def write_pgm(path: Path, pixels: np.ndarray, maxval: int = 255) -> Path:
    """Write a binary PGM, row 0 at the top of the picture."""
    dtype = '>u2' if maxval > 255 else np.uint8
    path.write_bytes(f'P5\n# test\n{pixels.shape[1]} {pixels.shape[0]}\n{maxval}\n'.encode()
                     + np.asarray(pixels, dtype=dtype).tobytes())
    return path


def write_yaml(path: Path, fields: Dict[str, Any]) -> Path:
    """Write a map YAML with the given fields, by hand."""
    lines = []
    for key, value in fields.items():
        if isinstance(value, str):
            value = f"'{value}'"
        elif isinstance(value, bool):
            value = 'true' if value else 'false'
        lines.append(f'{key}: {value}')
    path.write_text('\n'.join(lines) + '\n')
    return path


def load(tmp_path: Path, pixels, **fields) -> np.ndarray:
    """Return the values of a one-row map with BASE fields overridden."""
    write_pgm(tmp_path / 'm.pgm', np.asarray(pixels, dtype=np.uint8).reshape(1, -1))
    write_yaml(tmp_path / 'm.yaml', {'image': 'm.pgm', **BASE, **fields})
    return load_map(tmp_path / 'm.yaml').values[0].tolist()


# pixel -> occ = 1 - v / 255: 89 -> 0.65098 (> 0.65), 90 -> 0.64706, 191 -> 0.25098,
# 192 -> 0.24706 (< 0.25), 0 -> 1, 255 -> 0
PIXELS = [0, 89, 90, 128, 191, 192, 255]


def test_trinary_cells_and_both_thresholds(tmp_path: Path) -> None:
    """Trinary (the default): occ > occupied_thresh 100, occ < free_thresh 0, else -1."""
    assert load(tmp_path, PIXELS) == [100, 100, -1, -1, -1, 0, 0]
    assert load(tmp_path, PIXELS, mode='trinary') == [100, 100, -1, -1, -1, 0, 0]


def test_thresholds_are_strict(tmp_path: Path) -> None:
    """Strict thresholds: occ = 1 at occupied_thresh 1, occ = 0 at free_thresh 0: unknown."""
    assert load(tmp_path, [0, 255], occupied_thresh=1.0, free_thresh=0.0) == [-1, -1]


def test_negate_swaps_black_and_white(tmp_path: Path) -> None:
    """negate: occ = v / 255 (89 -> 0.349, 191 -> 0.749): black free, white occupied."""
    assert load(tmp_path, PIXELS, negate=1) == [0, -1, -1, -1, 100, 100, 100]
    assert load(tmp_path, PIXELS, negate=True) == [0, -1, -1, -1, 100, 100, 100]


def test_scale_mode_interpolates_between_the_thresholds(tmp_path: Path) -> None:
    """rint((occ - 0.25) / 0.4 * 100): 128 -> 62.0, 150 -> 40.4, 90 -> 99.3, 191 -> 0.2."""
    assert load(tmp_path, [0, 90, 128, 150, 191, 255], mode='scale') == [
        100, 99, 62, 40, 0, 0]


def test_raw_mode_takes_the_pixel_and_ignores_negate(tmp_path: Path) -> None:
    """round(shade * 255) if in 0..100, else -1; negate does not apply."""
    raw = [0, 37, 100, 101, 255]
    assert load(tmp_path, raw, mode='raw') == [0, 37, 100, -1, -1]
    assert load(tmp_path, raw, mode='raw', negate=1) == [0, 37, 100, -1, -1]


def test_image_rows_are_flipped_into_the_grid(tmp_path: Path) -> None:
    """The picture's top row is the grid's last row; origin (with yaw) as given."""
    pixels = np.array([[0, 255, 0], [255, 255, 255]], dtype=np.uint8)
    write_pgm(tmp_path / 'm.pgm', pixels)
    write_yaml(tmp_path / 'm.yaml', {**BASE, 'image': 'm.pgm', 'origin': [1.5, -2.0, 0.25]})
    g = load_map(tmp_path / 'm.yaml', origin_yaw='apply')
    assert g.values.tolist() == [[0, 0, 0], [100, 0, 100]]
    assert g.origin == (1.5, -2.0, 0.25) and g.resolution == 0.05
    assert g.is_occupied(g.to_map([[0.5, 1.5], [1.5, 1.5]])).tolist() == [True, False]


def test_png_colour_and_alpha(tmp_path: Path) -> None:
    """RGB averages its channels; alpha is averaged in trinary and makes -1 in scale."""
    rgb = np.array([[[255, 0, 0], [0, 255, 255], [255, 255, 255]]], dtype=np.uint8)
    Image.fromarray(rgb, 'RGB').save(tmp_path / 'c.png')
    write_yaml(tmp_path / 'c.yaml', {**BASE, 'image': 'c.png'})
    # shade 1/3 -> occ 0.667 (100); shade 2/3 -> occ 0.333 (-1); white -> 0
    assert load_map(tmp_path / 'c.yaml').values.tolist() == [[100, -1, 0]]
    la = np.array([[[0, 255], [0, 0], [255, 0], [255, 254]]], dtype=np.uint8)
    Image.fromarray(la, 'LA').save(tmp_path / 'a.png')
    write_yaml(tmp_path / 'a.yaml', {**BASE, 'image': 'a.png'})
    # trinary: shade = (3 L + A) / 4: 0.25 -> occ 0.75 (100); 0 -> 100; 0.75 -> occ 0.25 (-1);
    # (3 + 254/255) / 4 -> occ 0.00098 (0)
    assert load_map(tmp_path / 'a.yaml').values.tolist() == [[100, 100, -1, 0]]
    write_yaml(tmp_path / 'a.yaml', {**BASE, 'image': 'a.png', 'mode': 'scale'})
    assert load_map(tmp_path / 'a.yaml').values.tolist() == [[100, -1, -1, -1]]


def test_sixteen_bit_and_ascii_pgm(tmp_path: Path) -> None:
    """A 16-bit PGM scales by its maxval; a P2 file with comments reads the same."""
    write_pgm(tmp_path / 'w.pgm', np.array([[0, 32768, 65535]]), maxval=65535)
    write_yaml(tmp_path / 'w.yaml', {**BASE, 'image': 'w.pgm', 'mode': 'scale'})
    # 32768 / 65535 -> occ 0.49999 -> rint(62.498) = 62
    assert load_map(tmp_path / 'w.yaml').values.tolist() == [[100, 62, 0]]
    (tmp_path / 'p.pgm').write_text('P2\n# a comment\n3 1\n# another\n255\n0 128 255\n')
    write_yaml(tmp_path / 'p.yaml', {**BASE, 'image': 'p.pgm'})
    assert load_map(tmp_path / 'p.yaml').values.tolist() == [[100, -1, 0]]


def test_absolute_image_paths_and_options(tmp_path: Path) -> None:
    """An absolute image path is taken as is; unknown_occupied reaches the grid."""
    write_pgm(tmp_path / 'm.pgm', np.array([[0, 128, 255]]))
    sub = tmp_path / 'elsewhere'
    sub.mkdir()
    write_yaml(sub / 'm.yaml', {**BASE, 'image': str(tmp_path / 'm.pgm')})
    assert read_map_yaml(sub / 'm.yaml').image == tmp_path / 'm.pgm'
    g = load_map(sub / 'm.yaml', unknown_occupied=True)
    assert g.occupied.tolist() == [[True, True, False]]


def test_save_map_round_trip(tmp_path: Path) -> None:
    """save_map writes what load_map reads back as the same 100 / 0 / -1 values."""
    values = np.array([[0, 100, -1], [100, 0, 0]], dtype=np.int8)
    save_map(tmp_path / 'r.yaml', values, 0.1, (1.0, 2.0, 0.5))
    g = load_map(tmp_path / 'r.yaml', origin_yaw='apply')
    np.testing.assert_array_equal(g.values, values)
    assert g.origin == (1.0, 2.0, 0.5) and g.resolution == 0.1


BAD = [
    ({'resolution': '0.05'}, "field 'resolution' must be a number"),
    ({'resolution': 0.0}, "field 'resolution' must be > 0"),
    ({'resolution': -1}, "field 'resolution' must be > 0"),
    ({'origin': [0.0, 0.0]}, "field 'origin' must be three finite numbers"),
    ({'origin': '[0, 0, 0]'}, "field 'origin' must be three finite numbers"),
    ({'negate': 'yes'}, "field 'negate' must be 0, 1, true or false"),
    ({'occupied_thresh': 1.5}, "field 'occupied_thresh' must be in [0, 1]"),
    ({'free_thresh': -0.1}, "field 'free_thresh' must be in [0, 1]"),
    ({'free_thresh': 0.7}, 'out of order'),
    ({'free_thresh': True}, "field 'free_thresh' must be a number"),
    ({'mode': 'binary'}, "field 'mode' must be one of trinary, scale, raw"),
    ({'image': ''}, "field 'image' must be a non-empty file name"),
    ({'image': 'missing.pgm'}, "field 'image': "),
]


@pytest.mark.parametrize('fields,problem', BAD, ids=[p for _, p in BAD])
def test_bad_fields_name_the_file_and_the_field(tmp_path: Path, fields, problem: str) -> None:
    """One line naming the YAML and what is wrong with which field."""
    write_pgm(tmp_path / 'm.pgm', np.zeros((1, 1)))
    path = write_yaml(tmp_path / 'm.yaml', {'image': 'm.pgm', **BASE, **fields})
    with pytest.raises(MapError) as err:
        load_map(path)
    assert problem in str(err.value) and str(path) in str(err.value)
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('key', ['image', 'resolution', 'origin', 'negate', 'occupied_thresh',
                                 'free_thresh'])
def test_missing_required_fields(tmp_path: Path, key: str) -> None:
    """Each field map_io requires is named when it is missing."""
    fields = {'image': 'm.pgm', **BASE}
    del fields[key]
    path = write_yaml(tmp_path / 'm.yaml', fields)
    with pytest.raises(MapError, match=f"field '{key}'"):
        read_map_yaml(path)


def test_bad_files(tmp_path: Path) -> None:
    """No YAML, YAML that is not YAML or not a mapping, an image that is no image or too big."""
    with pytest.raises(MapError, match='cannot be read'):
        load_map(tmp_path / 'nope.yaml')
    (tmp_path / 'bad.yaml').write_text('image: [unclosed\n')
    with pytest.raises(MapError, match='not valid YAML') as err:
        load_map(tmp_path / 'bad.yaml')
    assert '\n' not in str(err.value)
    (tmp_path / 'list.yaml').write_text('- 1\n- 2\n')
    with pytest.raises(MapError, match='mapping'):
        load_map(tmp_path / 'list.yaml')
    (tmp_path / 'junk.png').write_bytes(b'not a picture at all')
    write_yaml(tmp_path / 'j.yaml', {**BASE, 'image': 'junk.png'})
    with pytest.raises(MapError, match="field 'image': .*junk.png is not an image"):
        load_map(tmp_path / 'j.yaml')
    write_pgm(tmp_path / 'big.pgm', np.zeros((4, 5)))
    write_yaml(tmp_path / 'big.yaml', {**BASE, 'image': 'big.pgm'})
    with pytest.raises(MapError, match='beyond the limit of 19'):
        load_map(tmp_path / 'big.yaml', max_pixels=19)
    (tmp_path / 'short.pgm').write_bytes(b'P5\n4 4\n255\n\x00\x00')
    write_yaml(tmp_path / 's.yaml', {**BASE, 'image': 'short.pgm'})
    with pytest.raises(MapError, match='short'):
        load_map(tmp_path / 's.yaml')
    (tmp_path / 'short.pgm').write_bytes(b'P5\n4096 4096\n255\n\x00\x00')
    tracemalloc.start()
    try:
        with pytest.raises(MapError, match='short PGM data: 2 bytes for 4096 x 4096'):
            load_map(tmp_path / 's.yaml')
        assert tracemalloc.get_traced_memory()[1] < 1 << 20  # no 16 MiB buffer for it
    finally:
        tracemalloc.stop()
    (tmp_path / 'short.pgm').write_bytes(b'P2\n3 1\n255\n0 1\n')
    with pytest.raises(MapError, match='short'):
        load_map(tmp_path / 's.yaml')


def test_read_image_keeps_the_stored_integers(tmp_path: Path) -> None:
    """Pixels as stored (no float copy), picture order, no alpha for a PGM."""
    write_pgm(tmp_path / 'g.pgm', np.array([[0, 255], [51, 102]]))
    pixels = read_image(tmp_path / 'g.pgm')
    assert pixels.alpha is None and pixels.top == 255 and pixels.colour.dtype == np.uint8
    assert pixels.colour.tolist() == [[0, 255], [51, 102]]


def test_an_image_claiming_too_many_pixels_is_one_map_error(tmp_path: Path) -> None:
    """A PNG (and a BMP) whose header claims 20000 x 20000: MapError, not Pillow's bomb error."""
    (tmp_path / 'bomb.png').write_bytes(png_claiming(20000, 20000))
    write_yaml(tmp_path / 'b.yaml', {**BASE, 'image': 'bomb.png'})
    with pytest.raises(MapError, match=r'bomb.png is 20000 x 20000 pixels, beyond the limit'):
        load_map(tmp_path / 'b.yaml')
    Image.fromarray(np.zeros((2, 2), dtype=np.uint8)).save(tmp_path / 'bomb.bmp')
    data = bytearray((tmp_path / 'bomb.bmp').read_bytes())
    data[18:26] = struct.pack('<ii', 20000, 20000)  # BITMAPINFOHEADER width, height
    (tmp_path / 'bomb.bmp').write_bytes(bytes(data))
    write_yaml(tmp_path / 'b.yaml', {**BASE, 'image': 'bomb.bmp'})
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        with pytest.raises(MapError, match='bomb.bmp .*beyond the limit') as err:
            load_map(tmp_path / 'b.yaml')
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('fields', [{'resolution': 10 ** 400}, {'occupied_thresh': 10 ** 400},
                                    {'origin': [0, 10 ** 400, 0]}, {'origin': [0, 0, -10 ** 400]}])
def test_a_number_too_large_for_a_float_is_one_map_error(tmp_path: Path, fields) -> None:
    """A 400-digit integer: MapError naming the field, not OverflowError."""
    write_pgm(tmp_path / 'm.pgm', np.zeros((1, 1)))
    path = tmp_path / 'm.yaml'
    lines = [f'{k}: {v}' for k, v in {'image': 'm.pgm', **BASE, **fields}.items()]
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(MapError, match=f"field '{next(iter(fields))}' must be .*finite"):
        load_map(path)


def _key_png(tmp_path: Path, pixels: np.ndarray, key: Any, mode: str) -> Path:
    img = Image.fromarray(pixels, 'L' if pixels.ndim == 2 else 'RGB')
    img.save(tmp_path / 'k.png', transparency=key)
    return write_yaml(tmp_path / 'k.yaml', {**BASE, 'image': 'k.png', 'mode': mode})


# Grey 0, 128, 254 with 254 transparent (tRNS key). trinary averages alpha in (map_io, matte):
# (3 * 0 + 255) / 1020 = 0.25 -> occ 0.75 (100); (3 * 128 + 255) / 1020 -> occ 0.373 (-1);
# the key (3 * 254 + 0) / 1020 = 0.747 -> occ 0.253, not < 0.25 (-1). scale: the key is not
# opaque (-1); 128 -> occ 0.498 -> rint(62.0) = 62. raw: alpha plays no part.
KEYED = [('trinary', [100, -1, -1]), ('scale', [100, 62, -1]), ('raw', [0, -1, -1])]


@pytest.mark.parametrize('mode,expected', KEYED)
def test_a_grey_png_with_a_trns_key_has_transparency(tmp_path: Path, mode: str,
                                                     expected: list) -> None:
    """An L PNG's tRNS key is transparency, as for a palette PNG (map_io reads it as matte)."""
    path = _key_png(tmp_path, np.array([[0, 128, 254]], dtype=np.uint8), 254, mode)
    assert load_map(path).values.tolist() == [expected]


# RGB black, (254, 254, 254) and white, white transparent: trinary black (0 + 255) / 1020 ->
# occ 0.75 (100); 254 grey (762 + 255) / 1020 -> occ 0.003 (0); white 765 / 1020 -> occ 0.25
# (-1). scale: white not opaque (-1). raw: 0, 254 (-1), 255 (-1).
RGB_KEYED = [('trinary', [100, 0, -1]), ('scale', [100, 0, -1]), ('raw', [0, -1, -1])]


@pytest.mark.parametrize('mode,expected', RGB_KEYED)
def test_an_rgb_png_with_a_trns_key_has_transparency(tmp_path: Path, mode: str,
                                                     expected: list) -> None:
    """An RGB PNG's tRNS colour key makes exactly that colour transparent."""
    rgb = np.array([[[0, 0, 0], [254, 254, 254], [255, 255, 255]]], dtype=np.uint8)
    path = _key_png(tmp_path, rgb, (255, 255, 255), mode)
    assert load_map(path).values.tolist() == [expected]


def test_loading_allocates_a_few_bytes_per_cell(tmp_path: Path) -> None:
    """A 1024 x 1024 PGM: the traced peak stays under 6 bytes per cell (the grid keeps 2)."""
    rng = np.random.default_rng(5)
    write_pgm(tmp_path / 'm.pgm', rng.choice([0, 205, 254], size=(1024, 1024)))
    for mode in MODES:
        write_yaml(tmp_path / 'm.yaml', {**BASE, 'image': 'm.pgm', 'mode': mode})
        load_map(tmp_path / 'm.yaml')  # imports and caches first
        tracemalloc.start()
        try:
            grid = load_map(tmp_path / 'm.yaml')
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert grid.values.size == 1024 * 1024
        assert peak / grid.values.size < 6.0, (mode, peak / grid.values.size)


def test_the_origin_yaw_is_ignored_by_default_as_nav2_does(tmp_path: Path) -> None:
    """Default: placed at (x, y, 0) with one warning naming Nav2; 'apply' rotates, warns too."""
    write_pgm(tmp_path / 'm.pgm', np.array([[0, 255]], dtype=np.uint8))
    write_yaml(tmp_path / 'm.yaml', {**BASE, 'image': 'm.pgm', 'origin': [1.0, 2.0, 0.5]})
    said: list = []
    g = load_map(tmp_path / 'm.yaml', warn=said.append)
    assert g.origin == (1.0, 2.0, 0.0)
    assert len(said) == 1 and 'ignored' in said[0] and 'Nav2' in said[0]
    assert 'StaticLayer' in said[0] and 'AMCL' in said[0] and 'm.yaml' in said[0]
    said.clear()
    g = load_map(tmp_path / 'm.yaml', origin_yaw='apply', warn=said.append)
    assert g.origin == (1.0, 2.0, 0.5)
    assert len(said) == 1 and 'applied' in said[0] and 'Nav2' in said[0]
    said.clear()
    write_yaml(tmp_path / 'm.yaml', {**BASE, 'image': 'm.pgm', 'origin': [1.0, 2.0, 0.0]})
    load_map(tmp_path / 'm.yaml', warn=said.append)
    assert said == []
    assert origin_yaw_note('m', 0.0, 'ignore') is None


def test_hostile_yaml_and_image_paths_are_one_line(tmp_path: Path) -> None:
    """Deep nesting, a huge file, a device as image, a newline in the name, an alias bomb."""
    def refused(text: str, match: str) -> None:
        (tmp_path / 'h.yaml').write_text(text)
        with pytest.raises(MapError, match=match) as err:
            load_map(tmp_path / 'h.yaml')
        assert '\n' not in str(err.value) and len(str(err.value)) < 1000
    base = ''.join(f'{k}: {v}\n' for k, v in BASE.items())
    refused('image: ' + '[' * 60000 + '\n', 'not valid YAML')
    refused(base + 'x: ' + 'a' * (2 << 20) + '\n', 'bytes')
    refused(base + 'image: /dev/zero\n', 'not a regular file')
    refused(base + 'image: "m\\nFORGED.pgm"\n', r'm\\nFORGED.pgm cannot be read')
    bomb = 'a: &a [x, x, x, x, x, x, x, x, x]\n' + ''.join(
        f'{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n'
        for p, c in zip('abcdefgh', 'bcdefghi'))
    refused(bomb + base.replace('resolution: 0.05', 'resolution: *i') + 'image: m.pgm\n',
            "field 'resolution' must be a number")
    refused(base + 'image: m.pgm\nnegate: 0\nwhen: 2001-02-30\n', 'not valid YAML')


def test_map_errors_escape_as_peer_text_does(tmp_path: Path) -> None:
    """One escape (core.text.peer_text): a real newline and a written backslash-n differ."""
    from diffdrive_ros.core.text import peer_text

    messages = []
    for name in ('a\nb.yaml', 'a\\nb.yaml'):
        with pytest.raises(MapError) as err:
            load_map(tmp_path / name)
        messages.append(str(err.value))
        assert peer_text(str(tmp_path / name), 10 ** 6) in messages[-1]
        assert '\n' not in messages[-1]
    assert messages[0] != messages[1]
