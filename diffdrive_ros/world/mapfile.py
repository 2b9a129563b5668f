"""
Map files in map_server's format, read into a :class:`~diffdrive_ros.core.grid.Grid`.

A YAML with ``image``, ``mode``, ``resolution``, ``origin``, ``negate``, ``occupied_thresh``
and ``free_thresh``, and its PGM or PNG image.

The rules are those of ``nav2_map_server``'s ``map_io.cpp`` (``loadMapYaml`` and
``loadMapFromFile``, navigation2, Jazzy):

- ``image`` is required and not empty; a relative path is relative to the YAML's directory.
  ``resolution``, ``origin`` (exactly three numbers), ``occupied_thresh``, ``free_thresh``
  and ``negate`` (an integer or a boolean) are required; ``mode`` defaults to ``trinary``.
  Beyond map_io, which leaves them to the caller, this reader also refuses a resolution
  outside 1 mm .. 1 km (:data:`~diffdrive_ros.world.occupancy.MIN_RESOLUTION`, ``MAX_RESOLUTION``,
  the same for a map topic), an origin more than ``MAX_ORIGIN_CELLS`` (2^31) cells from the
  map frame's (0, 0), thresholds outside ``0 <= free_thresh < occupied_thresh <= 1`` (the
  order ``map_saver`` enforces), a key given twice, and images of more than
  :data:`MAX_CELLS` pixels. Numbers are read as map_io's yaml-cpp reads them (``5e-2`` is
  0.05, ``010`` is 10; ``0x10``, ``1_0`` and ``1:30`` are not numbers), not by PyYAML's
  YAML 1.1 rules.
- Per pixel, ``shade`` is the mean of the red, green and blue channels scaled to ``[0, 1]``
  (a grey image has all three equal); in trinary mode an image with alpha also averages in the
  alpha channel (opaque = 1). ``occ = shade`` if ``negate`` else ``1 - shade``.
- **trinary**: ``occupied_thresh < occ`` gives 100, ``occ < free_thresh`` gives 0, anything
  else -1 (unknown). The comparisons are strict, as in map_io.
- **scale**: a pixel that is not fully opaque is -1; otherwise as trinary, but a value between
  the thresholds becomes ``rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100)``
  (round half to even, as ``std::rint``).
- **raw**: ``round(shade * 255)`` (half away from zero, as ``std::round``) if it is in
  ``0..100``, else -1. ``negate`` does not apply in raw mode (map_io uses ``shade`` there).
- Image row 0 is the *top* of the picture and the grid's last row: pixel ``(x, y)`` goes to
  ``data[width * (height - y - 1) + x]``, so the map's lower-left pixel is cell ``(0, 0)`` at
  ``origin``.

**Transparency.** map_io reads images with (Graphics)Magick, which gives every image with
transparency a matte (alpha) channel: an ``LA`` or ``RGBA`` PNG, a palette PNG with a ``tRNS``
chunk, and also a grey or RGB PNG whose ``tRNS`` chunk names one transparent colour key. Here
the key makes the pixels of exactly that value transparent (alpha 0) and all others opaque, as
for a palette, so such an image is read as having alpha: averaged in for trinary
(``channels.push_back(MaxRGB - pixel.alphaQuantum())`` when ``img.matte()``), a transparent
pixel unknown in scale (``pixel.alphaQuantum() != OpaqueOpacity``), ignored in raw.

**The origin's yaw.** map_io puts ``origin[2]`` into ``info.origin.orientation``, but Nav2's
costmap (``nav2_costmap_2d/plugins/static_layer.cpp``, ``StaticLayer::processMap``: the
layer is resized at ``info.origin.position.x, .y``) and AMCL
(``nav2_amcl/src/amcl_node.cpp``, ``AmclNode::convertMap``: ``origin_x, origin_y`` from
``position`` only) use only x and y; map_server's docs say "many parts of the system currently
ignore yaw". So :func:`load_map` follows Nav2 by default (``origin_yaw='ignore'``: the grid is
placed at ``(x, y, 0)``, where Nav2 plans), ``'apply'`` rotates it by the yaw, and either way
a yaw that is not 0 gives one warning (:func:`origin_yaw_note`). The nodes' parameter is
``map_origin_yaw`` (:mod:`diffdrive_ros.params.world`).

**Hostile files.** Every failure is a :class:`MapError` of one line naming the file and the
problem; no other exception leaves :func:`load_map`. Sizes are bounded before memory is
allocated: the YAML is read only if it is a regular file of at most :data:`MAX_YAML_BYTES`
(64 KiB); the image must be a regular file, and its width and height are read from its header
(a PGM's own, a PNG's ``IHDR``, or Pillow's header parse, which decodes nothing) and refused
beyond :data:`MAX_CELLS` before any pixel is decoded. Memory: the image's own pixels (1 byte
per cell for an 8-bit grey file or a palette image, whose indices are looked up a block of
rows at a time, 2 for 16-bit, up to 4 for RGBA) plus the int8 grid; the shades are looked up
in a table over the channel sums (one entry per possible sum, computed once in float64 with
map_io's formula), a block of rows at a time, so no float array per cell is ever made.

PGM files (P2 and P5, 8 or 16 bit, scaled by their ``maxval``; a maxval other than 255 or
65535 is first scaled to the nearest of 0..65535, as (Graphics)Magick's 16-bit quanta, which
Debian's and Ubuntu's builds use, hold it for map_io) are read here without dependencies;
every other format (PNG, BMP, ...) needs Pillow. :func:`save_map` writes the inverse, as
``map_saver`` does in trinary mode: occupied 0 (black), free 254, unknown 205.
"""

from dataclasses import dataclass
import math
import os
from pathlib import Path
import re
import reprlib
import stat
import struct
from typing import Any, BinaryIO, Callable, Mapping, Optional, Sequence, Tuple
import warnings

from diffdrive_ros.core.geometry import wrap_angle_float
from diffdrive_ros.core.grid import Grid, OCCUPIED_AT
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.world.occupancy import MAX_CELLS, origin_problem, resolution_problem
import numpy as np
from numpy.typing import ArrayLike
import yaml

MODES = ('trinary', 'scale', 'raw')
MAX_PIXELS = MAX_CELLS  # the former name
#: The largest map YAML read (a map_server YAML is a few hundred bytes; PyYAML's pure-Python
#: parser takes about 0.3 s for 64 KiB of keys, and 12 s for 1 MiB).
MAX_YAML_BYTES = 1 << 16
#: What to do with the origin's yaw: ``ignore`` (Nav2's costmap and AMCL) or ``apply``.
ORIGIN_YAW = ('ignore', 'apply')
FREE_SHADE = 254
OCCUPIED_SHADE = 0
UNKNOWN_SHADE = 205
_PGM_HEAD_BYTES = 1 << 16  # a PGM header (comments included) longer than this is refused
_BLOCK_CELLS = 1 << 18  # cells per block of rows while the values are looked up
_PNG = b'\x89PNG\r\n\x1a\n'
_SKIP = re.compile(rb'(?:[ \t\n\r\v\f]+|#[^\n\r]*)*')
_TOKEN = re.compile(rb'[^ \t\n\r\v\f#]{1,32}')
_NOT_DIGITS = re.compile(rb'[^0-9 \t\n\r\v\f]')
_SHOW = reprlib.Repr()
_SHOW.maxstring = _SHOW.maxother = 60
_SHOW.maxlist = _SHOW.maxdict = 4
_SHOW.maxlevel = 2


def _show(value: Any) -> str:
    """Return a short repr of a YAML value (bounded however large or nested it is)."""
    return _SHOW.repr(value)


def _short(path: Any) -> str:
    """Return a path for a message: a name longer than 240 characters keeps its two ends."""
    text = str(path)
    return text if len(text) <= 240 else f'{text[:120]}...{text[-100:]}'


class MapError(ValueError):
    """A map file that cannot be used; the message names the file and what is wrong."""

    def __init__(self, path: Any, problem: str) -> None:
        """
        Build the error (one line: control characters in the path or problem are escaped).

        :param path: the file at fault (the YAML, or the image it names).
        :param problem: what is wrong, e.g. ``"field 'resolution' must be > 0, not -1"``.
        """
        self.path = str(path)
        self.problem = problem
        super().__init__(peer_text(f'map file {_short(self.path)}: {problem}', None))


@dataclass(frozen=True)
class MapMeta:
    """
    The fields of a map YAML, checked.

    :param yaml_path: the YAML file.
    :param image: the image path, resolved against the YAML's directory.
    :param mode: ``'trinary'``, ``'scale'`` or ``'raw'``.
    :param resolution: cell edge (m).
    :param origin: ``(x, y, yaw)`` of the lower-left pixel's corner in ``map``, as written.
    :param negate: swap the meaning of black and white.
    :param occupied_thresh: occupancy above which a cell is occupied.
    :param free_thresh: occupancy below which a cell is free.
    """

    yaml_path: Path
    image: Path
    mode: str
    resolution: float
    origin: Tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float


_INT = 'tag:yaml.org,2002:int'
_FLOAT = 'tag:yaml.org,2002:float'


class _MapLoader(yaml.SafeLoader):
    """
    PyYAML's safe loader, reading numbers as map_io's yaml-cpp does, and refusing duplicate keys.

    PyYAML resolves plain scalars by YAML 1.1: ``5e-2`` (no dot) and ``1.0e5`` (no exponent
    sign) are strings, ``010`` is octal 8, ``1_000`` and ``1:30`` are numbers. yaml-cpp's
    ``as<double>()`` and ``as<int>()`` (``yaml_get_value`` in map_io's ``loadMapYaml``) read
    decimal numbers with any exponent and leading zeros as decimal, and nothing else. So here a
    plain scalar is an int if it is ``[-+]?[0-9]+`` (decimal) and a float if it is a decimal
    number with an optional exponent, ``.inf`` or ``.nan`` (YAML 1.2's core schema); a key given
    twice is refused, as a careful reader expects (yaml-cpp would silently take the first).
    """

    yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag not in (_INT, _FLOAT)]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        """Build a mapping, refusing a scalar key that appears twice in it."""
        seen = set()
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != 'tag:yaml.org,2002:merge':
                if key.value in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'found the key {_show(key.value)} twice', key.start_mark)
                seen.add(key.value)
        return super().construct_mapping(node, deep=deep)


_MapLoader.add_implicit_resolver(_INT, re.compile(r'^[-+]?[0-9]+$'), list('-+0123456789'))
_MapLoader.add_implicit_resolver(
    _FLOAT, re.compile(r'^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?'
                       r'|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$'), list('-+0123456789.'))
_MapLoader.add_constructor(_INT, lambda loader, node: int(loader.construct_scalar(node), 10))


def _finite(value: Any) -> Optional[float]:
    """Return a YAML number as a finite float, or None (not a number, too large, NaN, inf)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)  # an int of 400 digits overflows here
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _number(doc: Mapping[str, Any], key: str, path: Path) -> float:
    if key not in doc:
        raise MapError(path, f"field '{key}' is missing")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(path, f"field '{key}' must be a number, not {_show(value)}")
    number = _finite(value)
    if number is None:
        raise MapError(path, f"field '{key}' must be a finite number, not {_show(value)}")
    return number


def _read_bounded(path: Path, limit: int) -> bytes:
    """Read a regular file of at most ``limit`` bytes (a FIFO or a device is refused)."""
    info = os.stat(path)
    if not stat.S_ISREG(info.st_mode):
        raise ValueError('is not a regular file')
    if info.st_size > limit:
        raise ValueError(f'is {info.st_size} bytes, more than the {limit} a map YAML may have')
    with open(path, 'rb') as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f'is more than the {limit} bytes a map YAML may have')
    return data


def read_map_yaml(path: Any) -> MapMeta:
    """
    Read and check a map YAML (the module lists the rules).

    :param path: the YAML file.
    :returns: its fields.
    :raises MapError: naming the file and the field at fault.
    """
    path = Path(path)
    try:
        text = _read_bounded(path, MAX_YAML_BYTES).decode('utf-8')
    except OSError as err:
        raise MapError(path, f'cannot be read ({err.__class__.__name__}: {err.strerror})') from err
    except (ValueError, UnicodeDecodeError) as err:  # embedded NUL, not a file, too big, not UTF-8
        raise MapError(path, f'cannot be read ({err})') from err
    try:
        doc = yaml.load(text, Loader=_MapLoader)  # a SafeLoader
    except yaml.YAMLError as err:
        raise MapError(path, f'is not valid YAML ({" ".join(str(err).split())[:200]})') from err
    except RecursionError as err:
        raise MapError(path, 'is not valid YAML (nested too deeply)') from err
    except (ValueError, OverflowError, TypeError) as err:  # e.g. a timestamp 2001-02-30
        raise MapError(path, f'is not valid YAML ({err.__class__.__name__}: '
                             f'{str(err)[:200]})') from err
    if not isinstance(doc, dict):
        raise MapError(path, f'must be a YAML mapping of map fields, not {type(doc).__name__}')
    image = doc.get('image')
    if not isinstance(image, str) or not image.strip():
        raise MapError(path, f"field 'image' must be a non-empty file name, not {_show(image)}")
    if '\x00' in image:
        raise MapError(path, f"field 'image' must be a file name, not {_show(image)}")
    if len(image) > 4096:
        raise MapError(path, f"field 'image' is a name of {len(image)} characters, more than "
                             'a path may have (4096)')
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    mode = doc.get('mode', 'trinary')
    if not isinstance(mode, str) or mode not in MODES:
        raise MapError(path, f"field 'mode' must be one of {', '.join(MODES)}, not {_show(mode)}")
    resolution = _number(doc, 'resolution', path)
    if resolution <= 0.0:
        raise MapError(path, f"field 'resolution' must be > 0, not {_show(doc['resolution'])}")
    problem = resolution_problem(resolution)
    if problem is not None:
        raise MapError(path, f"field 'resolution' {problem}")
    origin = doc.get('origin')
    xyz = [_finite(c) for c in origin] if isinstance(origin, list) and len(origin) == 3 else None
    if xyz is None or None in xyz:
        raise MapError(path, "field 'origin' must be three finite numbers [x, y, yaw], not "
                             + _show(origin))
    problem = origin_problem(xyz, resolution)
    if problem is not None:
        raise MapError(path, f"field 'origin' {problem}")
    if 'negate' not in doc:
        raise MapError(path, "field 'negate' is missing")
    negate = doc['negate']
    if not isinstance(negate, (bool, int)):
        raise MapError(path, f"field 'negate' must be 0, 1, true or false, not {_show(negate)}")
    occupied = _number(doc, 'occupied_thresh', path)
    free = _number(doc, 'free_thresh', path)
    for key, value in (('free_thresh', free), ('occupied_thresh', occupied)):
        if not 0.0 <= value <= 1.0:
            raise MapError(path, f"field '{key}' must be in [0, 1], not {value!r}")
    if not free < occupied:
        raise MapError(path, f"fields 'free_thresh' ({free!r}) and 'occupied_thresh' "
                             f'({occupied!r}) are out of order: free_thresh must be smaller')
    return MapMeta(yaml_path=path, image=image_path, mode=mode, resolution=resolution,
                   origin=(xyz[0], xyz[1], xyz[2]), negate=bool(negate),
                   occupied_thresh=occupied, free_thresh=free)


@dataclass(frozen=True)
class Pixels:
    """
    A map image's pixels, as stored (integers, picture order: row 0 at the top).

    :param colour: ``(height, width)`` grey or ``(height, width, 3)`` RGB, uint8 or uint16;
        with a ``palette``, the ``(height, width)`` uint8 palette indices.
    :param alpha: ``(height, width)``, same dtype (``top`` opaque), or None: no alpha at all.
    :param top: the value of full intensity (255, 65535, or a PGM's ``maxval``).
    :param palette: ``(256, 3)`` RGB or ``(256, 4)`` RGBA uint8 colours of the indices (as
        Pillow converts them, the tRNS chunk included), or None. A palette image is looked
        up a block of rows at a time, never expanded to 3 or 4 bytes per cell.
    :param alpha_lost: why the image's transparency could not be read (then only raw mode,
        which ignores alpha, can use it), or ``''``.
    """

    colour: np.ndarray
    alpha: Optional[np.ndarray]
    top: int
    palette: Optional[np.ndarray] = None
    alpha_lost: str = ''

    @property
    def shape(self) -> Tuple[int, int]:
        """Return ``(height, width)``."""
        return self.colour.shape[0], self.colour.shape[1]

    @property
    def has_alpha(self) -> bool:
        """Say whether the image has alpha (map_io: ``img.matte()``)."""
        return self.alpha is not None or (self.palette is not None
                                          and self.palette.shape[1] == 4)

    def block(self, rows: slice, cols: slice) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """
        Return the colour and alpha of a block of pixels (a palette's looked up).

        :param rows: the block's rows.
        :param cols: its columns.
        :returns: ``(colour, alpha)`` of the block; alpha None without alpha.
        """
        c = self.colour[rows, cols]
        if self.palette is None:
            return c, None if self.alpha is None else self.alpha[rows, cols]
        rgba = self.palette[c]
        return rgba[..., :3], rgba[..., 3] if rgba.shape[-1] == 4 else None


def _check_size(width: int, height: int, max_pixels: int) -> None:
    if width <= 0 or height <= 0:
        raise ValueError(f'is empty ({width} x {height} pixels)')
    if width * height > max_pixels:
        raise ValueError(f'is {width} x {height} pixels, beyond the limit of {max_pixels} '
                         '(mapfile.MAX_CELLS)')


def _pgm_header(head: bytes) -> Tuple[list, int]:
    tokens, pos = [], 0
    while len(tokens) < 4:
        pos = _SKIP.match(head, pos).end()
        token = _TOKEN.match(head, pos)
        if token is None:
            raise ValueError('has a truncated or malformed PGM header')
        pos = token.end()
        if pos < len(head) and not head[pos:pos + 1].isspace() and head[pos:pos + 1] != b'#':
            raise ValueError('has a PGM header field that is too long')
        tokens.append(token.group())
    if pos >= len(head):
        raise ValueError('has a truncated PGM header')
    return tokens, pos + 1  # one whitespace byte ends the header


def _read_pgm(f: BinaryIO, max_pixels: int) -> Pixels:
    head = f.read(_PGM_HEAD_BYTES)
    (magic, w, h, maxval), pos = _pgm_header(head)
    if not (w.isdigit() and h.isdigit() and maxval.isdigit()):  # int() takes '+3' and '1_0'
        raise ValueError(f'has a PGM header that is not numbers: {w!r} {h!r} {maxval!r}')
    width, height, top = int(w), int(h), int(maxval)
    if not 0 < top < 65536:
        raise ValueError(f'has a PGM maxval of {top}, not in 1..65535')
    _check_size(width, height, max_pixels)
    dtype = np.dtype('>u2') if top > 255 else np.dtype(np.uint8)
    count = width * height
    have = os.fstat(f.fileno()).st_size - pos  # nothing is allocated for bytes not there
    need = count * dtype.itemsize if magic == b'P5' else 2 * count - 1
    if have < need:
        raise ValueError(f'has short PGM data: {max(have, 0)} bytes for {width} x {height}')
    if magic == b'P5':
        f.seek(pos)
        raw = np.empty(count * dtype.itemsize, dtype=np.uint8)
        got = f.readinto(memoryview(raw))
        if got < raw.size:
            raise ValueError(f'has short PGM data: {got} bytes for {width} x {height}')
        pixels = raw.view(dtype)
        if dtype.itemsize == 2:
            pixels = pixels.astype(np.uint16)
    else:
        pixels = _read_p2(f, pos, count, top)
    pixels = pixels.reshape(height, width)
    if int(pixels.max()) > top:  # beyond maxval: full intensity
        np.minimum(pixels, top, out=pixels)
    if top not in (255, 65535):
        # (Graphics)Magick at quantum depth 16, as map_io reads it, scales a sample v of another
        # maxval to the nearest of 0..65535 first (v 35 of 100 is 22937 / 65535 = 0.349996,
        # occ 0.650004: above an occupied_thresh of 0.65, where 35 / 100 is not)
        scale = np.floor(np.arange(top + 1, dtype=np.float64) * 65535.0 / top + 0.5)
        return Pixels(scale.astype(np.uint16)[pixels], None, 65535)
    return Pixels(pixels, None, top)


def _read_p2(f: BinaryIO, pos: int, count: int, top: int) -> np.ndarray:
    """Read ``count`` ASCII values a piece at a time (never a list of every token)."""
    out = np.empty(count, dtype=np.uint16 if top > 255 else np.uint8)
    f.seek(pos)
    filled, rest = 0, b''
    while filled < count:
        piece = f.read(1 << 18)
        text = rest + piece
        if piece:
            cut = max(text.rfind(c) for c in (b' ', b'\n', b'\t', b'\r', b'\v', b'\f'))
            if cut < 0:
                if len(text) > 64:
                    raise ValueError('has a PGM value that is too long')
                rest = text
                continue
            text, rest = text[:cut], text[cut:]
        else:
            rest = b''
        need = count - filled
        if _NOT_DIGITS.search(text) is None:  # digits and whitespace: parsed in C
            values = np.fromstring(text, dtype=np.int64, sep=' ')[:need]
        else:  # refused, unless all of it follows the last value needed
            tokens = text.split()[:need]
            if not all(t.isdigit() for t in tokens):  # int() would take '+1', '-1', '1_0'
                raise ValueError('has PGM data that is not whole numbers')
            values = np.array([int(t) for t in tokens], dtype=np.int64)
        if not values.size and not piece:
            raise ValueError(f'has short PGM data: {filled} values for {count} pixels')
        if values.size and (values.min() < 0 or values.max() > 65535):
            raise ValueError('has PGM values outside 0..65535')
        out[filled:filled + values.size] = np.minimum(values, top)
        filled += values.size
    return out


def _key_alpha(colour: np.ndarray, key: Any, top: int) -> Optional[np.ndarray]:
    """Alpha of a tRNS colour key: 0 where the pixel is the key, ``top`` elsewhere."""
    if colour.ndim == 3:
        if not (isinstance(key, tuple) and len(key) == 3):
            return None
        match = ((colour[:, :, 0] == key[0]) & (colour[:, :, 1] == key[1])
                 & (colour[:, :, 2] == key[2]))
    else:
        if not isinstance(key, int):
            return None
        match = colour == key
    alpha = np.full(match.shape, top, dtype=colour.dtype)
    alpha[match] = 0
    return alpha


def _pillow_pixels(img: Any, png: Optional[Tuple[int, int]] = None) -> Pixels:
    """
    Pixels of an opened Pillow image.

    :param img: the image (header parsed, nothing decoded yet).
    :param png: a PNG's ``(bit depth, colour type)`` from its IHDR, else None.
    """
    mode = img.mode
    key = img.info.get('transparency')
    if key is not None and png is not None:
        depth, colour_type = png
        if colour_type == 0 and depth in (2, 4) and isinstance(key, int):
            # Pillow scales 2- and 4-bit grey to 0..255 but leaves the tRNS key as stored
            key *= 255 // ((1 << depth) - 1)
        if colour_type == 2 and depth == 16:  # raw mode, which ignores alpha, can read it
            return Pixels(np.asarray(img, dtype=np.uint8), None, 255, alpha_lost=(
                'is a 16-bit RGB PNG with a tRNS colour key: Pillow reads it as 8 bits a '
                'channel, so the transparent colour cannot be told exactly; save it with an '
                'alpha channel (RGBA) or as 8-bit'))
    if mode in ('I;16', 'I;16B', 'I;16L', 'I'):
        arr = np.asarray(img)
        if mode == 'I':
            arr = np.clip(arr, 0, 65535)
        colour = arr.astype(np.uint16)
        alpha = _key_alpha(colour, key, 65535) if key is not None else None
        return Pixels(colour, alpha, 65535)
    if mode == '1':
        img = img.convert('L')
        key = None if key is None else (255 if key else 0)
        mode = 'L'
    if mode in ('L', 'RGB'):
        colour = np.asarray(img, dtype=np.uint8)
        alpha = _key_alpha(colour, key, 255) if key is not None else None
        return Pixels(colour, alpha, 255)
    if mode == 'P':  # the indices, and the 256 colours as Pillow converts them (tRNS too)
        from PIL import Image

        ramp = Image.frombytes('P', (256, 1), bytes(range(256)))
        ramp.putpalette(img.getpalette(rawmode=img.palette.mode), rawmode=img.palette.mode)
        ramp.info = dict(img.info)
        palette = np.asarray(ramp.convert('RGB' if key is None else 'RGBA'), dtype=np.uint8)
        return Pixels(np.asarray(img, dtype=np.uint8), None, 255, palette[0])
    if mode not in ('LA', 'RGBA'):  # CMYK, float, ...
        has_alpha = 'A' in mode or key is not None
        img = img.convert('RGBA' if has_alpha else 'RGB')
        if not has_alpha:
            return Pixels(np.asarray(img, dtype=np.uint8), None, 255)
        mode = 'RGBA'
    arr = np.asarray(img, dtype=np.uint8)
    colour = arr[:, :, 0] if mode == 'LA' else arr[:, :, :3]
    return Pixels(colour, arr[:, :, -1], 255)


def _png_size(head: bytes) -> Optional[Tuple[int, int]]:
    if head[:8] == _PNG and head[12:16] == b'IHDR' and len(head) >= 26:
        return struct.unpack('>II', head[16:24])
    return None


def _pillow_said(caught: Sequence[Any]) -> str:
    """Return Pillow's first warning, bounded, to end a message (or '')."""
    return f'; Pillow warned: {str(caught[0].message)[:200]}' if caught else ''


def _read_pillow(path: Path, head: bytes, max_pixels: int,
                 warn: Optional[Callable[[str], None]] = None) -> Pixels:
    try:
        from PIL import Image
    except ImportError as err:  # pragma: no cover - Pillow is in the venv
        raise ValueError('needs Pillow to be read (PGM does not)') from err
    size = _png_size(head)
    if size is not None:
        _check_size(size[0], size[1], max_pixels)  # before Pillow looks at it
    caught: list = []
    try:
        # Pillow's warnings (a damaged TIFF's tags, ...) would print two lines to stderr:
        # they end the error's line, or go to ``warn``, one line each
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            warnings.simplefilter('error', Image.DecompressionBombWarning)
            with Image.open(path) as img:  # parses the header only
                _check_size(img.width, img.height, max_pixels)
                pixels = _pillow_pixels(img, None if size is None else (head[24], head[25]))
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
        raise ValueError(f'claims too many pixels: beyond the limit of {max_pixels} '
                         f'(mapfile.MAX_CELLS; Pillow: {err})') from None
    except ValueError as err:
        if str(err).startswith(('is ', 'claims ')):
            raise
        raise ValueError(f'is not an image Pillow can read (ValueError: {err})'
                         + _pillow_said(caught)) from None
    except MemoryError:
        raise ValueError('is an image too large to decode') from None
    except Exception as err:  # noqa: B902 - Pillow's decoders raise many types on damage
        raise ValueError(f'is not an image Pillow can read ({err.__class__.__name__}: '
                         f'{str(err)[:200]})' + _pillow_said(caught)) from None
    if warn is not None:
        for text in dict.fromkeys(str(w.message)[:200] for w in caught[:8]):
            said = f'map image {_short(path)}: Pillow warned while reading it: {text}'
            warn(peer_text(said, None))
    return pixels


def read_image(path: Any, max_pixels: int = MAX_CELLS,
               warn: Optional[Callable[[str], None]] = None) -> Pixels:
    """
    Read a map image's pixels, its size checked before any pixel is decoded.

    :param path: a PGM (read here) or any format Pillow reads; a regular file.
    :param max_pixels: the largest image accepted.
    :param warn: given one line per warning Pillow gave while reading an image it did read.
    :returns: the pixels, as stored (no float copy).
    :raises ValueError: for a file that cannot be read or decoded, or one too large; the
        message continues the image's name (``'is not a regular file'``).
    """
    path = Path(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError('is not a regular file')
        with open(path, 'rb') as f:
            head = f.read(32)
            if head[:2] in (b'P2', b'P5'):
                f.seek(0)
                return _read_pgm(f, max_pixels)
    except OSError as err:
        raise ValueError(f'cannot be read ({err.__class__.__name__}: {err.strerror})') from err
    except MemoryError:
        raise ValueError('is an image too large to read') from None
    return _read_pillow(path, head, max_pixels, warn)


def _lookup(meta: MapMeta, n: int, top: int) -> np.ndarray:
    """Cell value of every channel sum ``0 .. n * top`` (map_io's formulas, in float64)."""
    shade = np.arange(n * top + 1, dtype=np.float64) / (n * top)
    occ = shade if meta.negate else 1.0 - shade
    hi, lo = meta.occupied_thresh, meta.free_thresh
    if meta.mode == 'raw':
        raw = np.floor(shade * 255.0 + 0.5)  # std::round of a non-negative value
        values = np.where((raw >= 0) & (raw <= 100), raw, -1)
    else:
        values = np.where(hi < occ, 100, np.where(occ < lo, 0, -1))
        if meta.mode == 'scale':
            between = np.rint((occ - lo) / (hi - lo) * 100.0)
            values = np.where(values == -1, between, values)
    return values.astype(np.int8)


def occupancy_values(pixels: Pixels, meta: MapMeta) -> np.ndarray:
    """
    Per-pixel OccupancyGrid values by map_io's rules, flipped into grid row order.

    :param pixels: :func:`read_image`'s pixels.
    :param meta: the YAML's fields (mode, negate, thresholds).
    :returns: ``int8`` ``(height, width)``, row 0 the image's bottom row.
    :raises ValueError: ``pixels.alpha_lost`` outside raw mode.
    """
    if pixels.alpha_lost and meta.mode != 'raw':
        raise ValueError(pixels.alpha_lost)
    height, width = pixels.shape
    top = pixels.top
    with_alpha = meta.mode == 'trinary' and pixels.has_alpha  # map_io: img.matte()
    n = 4 if with_alpha else 3
    lut = _lookup(meta, n, top)
    dtype = np.uint16 if n * top < 65536 else np.uint32
    out = np.empty((height, width), dtype=np.int8)
    rows = max(1, _BLOCK_CELLS // width)
    cols = min(width, _BLOCK_CELLS)  # a map of one very long row, too, in blocks
    for r0, c0 in ((r, c) for r in range(0, height, rows) for c in range(0, width, cols)):
        r1, c1 = min(height, r0 + rows), min(width, c0 + cols)
        c, alpha = pixels.block(slice(r0, r1), slice(c0, c1))
        if c.ndim == 2:  # grey: red = green = blue
            s = c.astype(dtype)
            s *= 3
        else:
            s = c[:, :, 0].astype(dtype)
            s += c[:, :, 1]
            s += c[:, :, 2]
        if with_alpha:
            s += alpha
        v = lut[s]
        if meta.mode == 'scale' and alpha is not None:
            v[alpha != top] = -1  # map_io: alphaQuantum() != OpaqueOpacity
        out[height - r1:height - r0, c0:c1] = v[::-1]
    return out


def origin_yaw_note(source: Any, yaw: float, origin_yaw: str) -> Optional[str]:
    """
    Return the warning for a map origin whose yaw is not 0, or None when it is 0.

    :param source: the map file or topic, for the message.
    :param yaw: the origin's yaw (rad).
    :param origin_yaw: ``'ignore'`` or ``'apply'`` (the ``map_origin_yaw`` parameter).
    :returns: one line saying what is done with the yaw and what Nav2 does.
    """
    if yaw == 0.0:
        return None
    nav2 = "Nav2's costmap (StaticLayer) and AMCL use only the origin's x and y"
    source = peer_text(_short(source), None)
    if origin_yaw == 'apply':
        return (f'map {source}: origin yaw {yaw:g} rad applied (map_origin_yaw: apply): the '
                f'walls are rotated by it, but {nav2}, so what Nav2 plans in will not line '
                'up; map_origin_yaw: ignore follows Nav2')
    return (f'map {source}: origin yaw {yaw:g} rad ignored (map_origin_yaw: ignore): {nav2}, '
            'so the walls are placed unrotated, where Nav2 plans; map_origin_yaw: apply '
            'rotates them')


def place_origin(origin: Sequence[float], origin_yaw: str) -> Tuple[float, float, float]:
    """
    Return the origin a grid is placed at under the ``map_origin_yaw`` policy.

    :param origin: ``(x, y, yaw)`` as the file or the message gives it.
    :param origin_yaw: ``'ignore'`` (yaw 0, as Nav2's costmap and AMCL) or ``'apply'``.
    :returns: ``(x, y, yaw)`` (the yaw wrapped into ``(-pi, pi]``: a yaw of ``1e300`` as
        written would leave no precision in the headings measured from it) or ``(x, y, 0)``.
    :raises ValueError: on another policy.
    """
    if origin_yaw not in ORIGIN_YAW:
        raise ValueError(f"origin_yaw must be one of {', '.join(ORIGIN_YAW)}, not {origin_yaw!r}")
    x, y, yaw = (float(c) for c in origin)
    return (x, y, wrap_angle_float(yaw) if origin_yaw == 'apply' else 0.0)


def load_map(path: Any, *, occupied_at: int = OCCUPIED_AT, unknown_occupied: bool = False,
             max_pixels: int = MAX_CELLS, origin_yaw: str = 'ignore',
             warn: Optional[Callable[[str], None]] = None) -> Grid:
    """
    Read a map YAML and its image into a :class:`Grid`, as map_server would serve it.

    The one loader of the package: ``base_node``, ``fleet_node`` (``nodes/world.py``),
    ``replay`` and the world demo all call it, with the ``map_origin_yaw`` parameter.

    :param path: the YAML file (the ``map`` parameter).
    :param occupied_at: values at or above this block (see :mod:`diffdrive_ros.core.grid`).
    :param unknown_occupied: make unknown cells occupied.
    :param max_pixels: the largest image accepted.
    :param origin_yaw: ``'ignore'`` (default, as Nav2) or ``'apply'`` the origin's yaw.
    :param warn: called once with :func:`origin_yaw_note`'s line when the yaw is not 0, and
        with a line for each warning Pillow gave while reading an image it could read.
    :returns: the grid, whose ``values`` are the OccupancyGrid data map_server would publish.
    :raises MapError: naming the YAML or the image and what is wrong with it.
    """
    meta = read_map_yaml(path)
    if origin_yaw not in ORIGIN_YAW:
        raise ValueError(f"origin_yaw must be one of {', '.join(ORIGIN_YAW)}, not {origin_yaw!r}")
    try:
        pixels = read_image(meta.image, max_pixels, warn)
        values = occupancy_values(pixels, meta)
    except ValueError as err:
        raise MapError(meta.yaml_path, f"field 'image': {_short(meta.image)} {err}") from err
    del pixels
    grid = Grid(values, meta.resolution, place_origin(meta.origin, origin_yaw),
                occupied_at=occupied_at, unknown_occupied=unknown_occupied)
    note = origin_yaw_note(meta.yaml_path, meta.origin[2], origin_yaw)
    if note is not None and warn is not None:
        warn(note)
    return grid


def save_map(yaml_path: Any, values: ArrayLike, resolution: float,
             origin: Sequence[float] = (0.0, 0.0, 0.0), *,
             image: Optional[str] = None) -> Path:
    """
    Write a trinary map as ``map_saver`` does: a P5 PGM and its YAML beside it.

    Cells >= 65 are written black (occupied), 0..19 white (254, free), the rest grey (205,
    unknown), with ``occupied_thresh: 0.65``, ``free_thresh: 0.196`` (ROS 1 map_saver's
    value: the grey's ``occ = 1 - 205 / 255 = 0.19608`` stays above it, which nav2's default
    0.25 would read as free) and ``negate: 0``, so reading the pair back gives 100, 0 and -1.

    :param yaml_path: the YAML to write; the image goes beside it.
    :param values: ``(height, width)`` OccupancyGrid values in grid row order.
    :param resolution: cell edge (m).
    :param origin: ``(x, y, yaw)`` of cell ``(0, 0)``'s corner.
    :param image: the image file name (default: the YAML's stem with ``.pgm``).
    :returns: the image path.
    """
    yaml_path = Path(yaml_path)
    v = np.asarray(values)
    name = image or yaml_path.with_suffix('.pgm').name
    shade = np.full(v.shape, UNKNOWN_SHADE, dtype=np.uint8)
    shade[(v >= 0) & (v <= 19)] = FREE_SHADE
    shade[v >= 65] = OCCUPIED_SHADE
    img_path = yaml_path.parent / name
    header = f'P5\n# diffdrive_ros map\n{v.shape[1]} {v.shape[0]}\n255\n'.encode()
    img_path.write_bytes(header + shade[::-1].tobytes())
    o = [float(c) for c in origin]
    yaml_path.write_text(
        f'image: {name}\nmode: trinary\nresolution: {float(resolution)!r}\n'
        f'origin: [{o[0]!r}, {o[1]!r}, {o[2]!r}]\nnegate: 0\n'
        'occupied_thresh: 0.65\nfree_thresh: 0.196\n')
    return img_path
