"""
Map files in map_server's format, read into a :class:`~diffdrive_ros.core.grid.Grid`.

A YAML with ``image``, ``mode``, ``resolution``, ``origin``, ``negate``, ``occupied_thresh``
and ``free_thresh``, and its PGM or PNG image.

The rules are those of ``nav2_map_server``'s ``map_io.cpp`` (``loadMapYaml`` and
``loadMapFromFile``, navigation2, Jazzy):

- ``image`` is required and not empty; a relative path is relative to the YAML's directory.
  ``resolution``, ``origin`` (exactly three numbers), ``occupied_thresh``, ``free_thresh``
  and ``negate`` (an integer or a boolean) are required; ``mode`` defaults to ``trinary``.
  Beyond map_io, which leaves them to the caller, this reader also refuses a resolution that
  is not > 0 and thresholds outside ``0 <= free_thresh < occupied_thresh <= 1`` (the order
  ``map_saver`` enforces), and images of more than :data:`MAX_PIXELS` pixels.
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

PGM files (P2 and P5, 8 or 16 bit, scaled by their ``maxval``) are read here without
dependencies; every other format (PNG, BMP, ...) needs Pillow. :func:`save_map` writes the
inverse, as ``map_saver`` does in trinary mode: occupied 0 (black), free 254, unknown 205.
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.core.grid import Grid, OCCUPIED_AT
import numpy as np
from numpy.typing import ArrayLike
import yaml

MODES = ('trinary', 'scale', 'raw')
MAX_PIXELS = 4096 * 4096
FREE_SHADE = 254
OCCUPIED_SHADE = 0
UNKNOWN_SHADE = 205


class MapError(ValueError):
    """A map file that cannot be used; the message names the file and what is wrong."""

    def __init__(self, path: Any, problem: str) -> None:
        """
        Build the error.

        :param path: the file at fault (the YAML, or the image it names).
        :param problem: what is wrong, e.g. ``"field 'resolution' must be > 0, not -1"``.
        """
        self.path = str(path)
        self.problem = problem
        super().__init__(f'map file {self.path}: {problem}')


@dataclass(frozen=True)
class MapMeta:
    """
    The fields of a map YAML, checked.

    :param yaml_path: the YAML file.
    :param image: the image path, resolved against the YAML's directory.
    :param mode: ``'trinary'``, ``'scale'`` or ``'raw'``.
    :param resolution: cell edge (m).
    :param origin: ``(x, y, yaw)`` of the lower-left pixel's corner in ``map``.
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


def _number(doc: Mapping[str, Any], key: str, path: Path) -> float:
    if key not in doc:
        raise MapError(path, f"field '{key}' is missing")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(path, f"field '{key}' must be a number, not {value!r}")
    if not math.isfinite(value):
        raise MapError(path, f"field '{key}' must be finite, not {value!r}")
    return float(value)


def read_map_yaml(path: Any) -> MapMeta:
    """
    Read and check a map YAML (the module lists the rules).

    :param path: the YAML file.
    :returns: its fields.
    :raises MapError: naming the file and the field at fault.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise MapError(path, f'cannot be read ({err.__class__.__name__}: {err})') from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MapError(path, f'is not valid YAML ({" ".join(str(err).split())})') from err
    if not isinstance(doc, dict):
        raise MapError(path, f'must be a YAML mapping of map fields, not {type(doc).__name__}')
    image = doc.get('image')
    if not isinstance(image, str) or not image.strip():
        raise MapError(path, f"field 'image' must be a non-empty file name, not {image!r}")
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    mode = doc.get('mode', 'trinary')
    if mode not in MODES:
        raise MapError(path, f"field 'mode' must be one of {', '.join(MODES)}, not {mode!r}")
    resolution = _number(doc, 'resolution', path)
    if resolution <= 0.0:
        raise MapError(path, f"field 'resolution' must be > 0, not {doc['resolution']!r}")
    origin = doc.get('origin')
    if (not isinstance(origin, list) or len(origin) != 3
            or any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c)
                   for c in origin)):
        raise MapError(path, f"field 'origin' must be three numbers [x, y, yaw], not {origin!r}")
    if 'negate' not in doc:
        raise MapError(path, "field 'negate' is missing")
    negate = doc['negate']
    if not isinstance(negate, (bool, int)):
        raise MapError(path, f"field 'negate' must be 0, 1, true or false, not {negate!r}")
    occupied = _number(doc, 'occupied_thresh', path)
    free = _number(doc, 'free_thresh', path)
    for key, value in (('free_thresh', free), ('occupied_thresh', occupied)):
        if not 0.0 <= value <= 1.0:
            raise MapError(path, f"field '{key}' must be in [0, 1], not {value!r}")
    if not free < occupied:
        raise MapError(path, f"fields 'free_thresh' ({free!r}) and 'occupied_thresh' "
                             f'({occupied!r}) are out of order: free_thresh must be smaller')
    return MapMeta(yaml_path=path, image=image_path, mode=mode, resolution=resolution,
                   origin=(float(origin[0]), float(origin[1]), float(origin[2])),
                   negate=bool(negate), occupied_thresh=occupied, free_thresh=free)


def _pgm_tokens(data: bytes, count: int) -> Tuple[list, int]:
    tokens, pos = [], 0
    while len(tokens) < count:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b'#':
            while pos < len(data) and data[pos:pos + 1] not in (b'\n', b'\r'):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos:pos + 1].isspace() and data[pos:pos + 1] != b'#':
            pos += 1
        if start == pos:
            raise ValueError('truncated PGM header')
        tokens.append(data[start:pos])
    return tokens, pos


def _read_pgm(data: bytes, max_pixels: int) -> Tuple[np.ndarray, bool]:
    (magic, w, h, maxval), pos = _pgm_tokens(data, 4)
    if magic not in (b'P2', b'P5'):
        raise ValueError(f'not a PGM (magic {magic!r})')
    width, height, top = int(w), int(h), int(maxval)
    if width <= 0 or height <= 0 or not 0 < top < 65536:
        raise ValueError(f'bad PGM header {width} x {height}, maxval {top}')
    _check_size(width, height, max_pixels)
    if magic == b'P5':
        dtype = np.dtype('>u2') if top > 255 else np.dtype(np.uint8)
        body = data[pos + 1:pos + 1 + width * height * dtype.itemsize]
        if len(body) < width * height * dtype.itemsize:
            raise ValueError(f'PGM data is short: {len(body)} bytes for {width} x {height}')
        pixels = np.frombuffer(body, dtype=dtype).reshape(height, width)
    else:
        values = data[pos:].split()
        if len(values) < width * height:
            raise ValueError(f'PGM data is short: {len(values)} values for {width} x {height}')
        pixels = np.array(values[:width * height], dtype=np.int64).reshape(height, width)
    shade = np.minimum(pixels.astype(np.float64) / top, 1.0)
    return shade[:, :, None], False


def _check_size(width: int, height: int, max_pixels: int) -> None:
    if width * height > max_pixels:
        raise ValueError(f'{width} x {height} pixels is beyond the limit of {max_pixels}')


def _read_pillow(path: Path, max_pixels: int) -> Tuple[np.ndarray, bool]:
    try:
        from PIL import Image
    except ImportError as err:  # pragma: no cover - Pillow is in the venv
        raise ValueError('reading this format needs Pillow (PGM does not)') from err
    with Image.open(path) as img:
        _check_size(img.width, img.height, max_pixels)
        if img.mode in ('I;16', 'I;16B', 'I;16L', 'I'):
            top = 65535.0
            arr = np.asarray(img, dtype=np.float64)[:, :, None]
            return np.clip(arr / top, 0.0, 1.0), False
        if img.mode == 'P':
            img = img.convert('RGBA' if 'transparency' in img.info else 'RGB')
        elif img.mode not in ('L', 'LA', 'RGB', 'RGBA'):
            img = img.convert('RGBA' if 'A' in img.mode else 'RGB')
        arr = np.asarray(img, dtype=np.float64) / 255.0
    if arr.ndim == 2:
        arr = arr[:, :, None]
    return arr, arr.shape[2] in (2, 4)


def read_image(path: Any, max_pixels: int = MAX_PIXELS) -> Tuple[np.ndarray, bool]:
    """
    Read a map image as channels scaled to ``[0, 1]``, in picture order (row 0 at the top).

    :param path: a PGM (read here) or any format Pillow reads.
    :param max_pixels: the largest image accepted.
    :returns: ``(height, width, channels)`` floats (colour channels, then alpha if any) and
        whether the last channel is alpha.
    :raises ValueError: for a file that cannot be read or decoded, or one too large.
    """
    path = Path(path)
    try:
        with open(path, 'rb') as f:
            head = f.read(2)
            if head in (b'P2', b'P5'):
                return _read_pgm(head + f.read(), max_pixels)
    except OSError as err:
        raise ValueError(f'cannot be read ({err.__class__.__name__}: {err.strerror})') from err
    try:
        return _read_pillow(path, max_pixels)
    except (OSError, SyntaxError) as err:  # Pillow's UnidentifiedImageError is an OSError
        raise ValueError(f'is not an image Pillow can read ({err})') from err


def occupancy_values(channels: np.ndarray, has_alpha: bool, meta: MapMeta) -> np.ndarray:
    """
    Per-pixel OccupancyGrid values by map_io's rules, flipped into grid row order.

    :param channels: :func:`read_image` channels, ``(height, width, C)`` in ``[0, 1]``.
    :param has_alpha: whether the last channel is alpha.
    :param meta: the YAML's fields (mode, negate, thresholds).
    :returns: ``int8`` ``(height, width)``, row 0 the image's bottom row.
    """
    colour = channels[:, :, :-1] if has_alpha else channels
    alpha = channels[:, :, -1] if has_alpha else np.ones(channels.shape[:2])
    if colour.shape[2] == 1:  # grey: red = green = blue
        colour = np.repeat(colour, 3, axis=2)
    if meta.mode == 'trinary' and has_alpha:
        shade = (colour.sum(axis=2) + alpha) / 4.0
    else:
        shade = colour.sum(axis=2) / 3.0
    occ = shade if meta.negate else 1.0 - shade
    hi, lo = meta.occupied_thresh, meta.free_thresh
    if meta.mode == 'raw':
        raw = np.floor(shade * 255.0 + 0.5)  # std::round of a non-negative value
        values = np.where((raw >= 0) & (raw <= 100), raw, -1)
    else:
        values = np.where(hi < occ, 100, np.where(occ < lo, 0, -1))
        if meta.mode == 'scale':
            between = np.rint((occ - lo) / (hi - lo) * 100.0)
            values = np.where((values == -1), between, values)
            values = np.where(alpha < 1.0, -1, values)
    return np.ascontiguousarray(values[::-1].astype(np.int8))


def load_map(path: Any, *, occupied_at: int = OCCUPIED_AT, unknown_occupied: bool = False,
             max_pixels: int = MAX_PIXELS) -> Grid:
    """
    Read a map YAML and its image into a :class:`Grid`, as map_server would serve it.

    :param path: the YAML file (the ``map`` parameter).
    :param occupied_at: values at or above this block (see :mod:`diffdrive_ros.core.grid`).
    :param unknown_occupied: make unknown cells occupied.
    :param max_pixels: the largest image accepted.
    :returns: the grid, whose ``values`` are the OccupancyGrid data map_server would publish.
    :raises MapError: naming the YAML or the image and what is wrong with it.
    """
    meta = read_map_yaml(path)
    try:
        channels, has_alpha = read_image(meta.image, max_pixels)
    except ValueError as err:
        raise MapError(meta.yaml_path, f"field 'image': {meta.image} {err}") from err
    values = occupancy_values(channels, has_alpha, meta)
    return Grid(values, meta.resolution, meta.origin, occupied_at=occupied_at,
                unknown_occupied=unknown_occupied)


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
