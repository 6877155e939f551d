"""Occupancy maps in the Nav2 map_server format (YAML + image), without ROS: the loader and the writer.

The loader reproduces ``nav2_map_server/src/map_io.cpp`` (``loadMapYaml`` and
``loadMapFromFile``) value for value:

* ``image`` is absolute or relative to the folder of the YAML file.
* Every pixel is read as (R, G, B) on the 16-bit quantum scale of the
  GraphicsMagick/ImageMagick Q16 build Nav2 links against (an 8-bit value ``v``
  becomes ``257 * v``; a grey image has R = G = B).
* ``trinary`` (default): if the image has an alpha channel, the alpha value
  (255 = opaque) is averaged in as a fourth channel, exactly as map_io.cpp does
  ("to preserve existing behavior"). ``shade = mean(channels) / 65535``;
  ``occ = 1 - shade`` (``shade`` if ``negate``); ``occ > occupied_thresh`` -> 100,
  ``occ < free_thresh`` -> 0, otherwise -1.
* ``scale``: any pixel that is not fully opaque (alpha < 255) is unknown (-1);
  otherwise ``shade`` is the mean of R, G, B (alpha is *not* averaged in);
  ``occ > occupied_thresh`` -> 100, ``occ < free_thresh`` -> 0, otherwise
  ``rint(100 * (occ - free_thresh) / (occupied_thresh - free_thresh))``
  (round half to even, like ``std::rint``).
* ``raw``: ``v = round(255 * shade)`` with ``shade`` the mean of R, G, B (alpha and
  ``negate`` ignored); ``0 <= v <= 100`` is used as is, anything else is -1.
* Image row 0 is the top; grid row 0 is the bottom (rows flipped).

Deliberate differences from map_io.cpp, all of them refusals of input Nav2
accepts silently: a non-zero origin yaw (see docs/CORES.md), thresholds outside
[0, 1] or ``free_thresh >= occupied_thresh``, a non-positive or non-finite
resolution, and ``negate`` values other than 0/1/true/false.

:func:`save_map` writes a map as map_saver does (a trinary P5 PGM with a ``# CREATOR`` comment line,
and its YAML), from map_saver's pixel values; :func:`load_map` reads it back.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    'LETHAL_OCCUPANCY',
    'MapError',
    'OccupancyMap',
    'known_bounds',
    'load_map',
    'obstacle_mask',
    'occupancy_from_image',
    'pgm_bytes',
    'save_map',
    'speckle',
    'trinary_pixels',
]

#: Occupancy value from which a cell is an obstacle (Nav2's default ``occupied_thresh`` 0.65).
LETHAL_OCCUPANCY = 65
#: Default margin around the known area of :func:`known_bounds`: this share of its larger side ...
KNOWN_MARGIN_SHARE = 0.05
#: ... and at least this many metres.
KNOWN_MARGIN_MIN_M = 0.5

#: map_saver's trinary pixel values (what :func:`save_map` writes): occupied, unknown, free.
OCCUPIED_PIXEL, UNKNOWN_PIXEL, FREE_PIXEL = 0, 205, 254

_MODES = ('trinary', 'scale', 'raw')
_REQUIRED_KEYS = ('image', 'resolution', 'origin', 'negate', 'occupied_thresh', 'free_thresh')
_Q16_MAX = 65535.0


class MapError(ValueError):
    """A map file (YAML or image) that cannot be loaded; the message names the file."""


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """An occupancy grid with nav_msgs/OccupancyGrid values, row 0 at the bottom.

    Parameters
    ----------
    data : numpy.ndarray of int8, shape (rows, cols)
        -1 unknown, 0 free ... 100 occupied. Copied and made read-only.
    resolution : float
        Cell edge in metres (> 0).
    origin : tuple of float
        (x, y) of the lower-left corner of cell (0, 0), metres.

    Examples
    --------
    >>> m = OccupancyMap(np.zeros((2, 3), np.int8), 0.5, (-1.0, 0.0))
    >>> m.shape, m.width_m, m.height_m
    ((2, 3), 1.5, 1.0)
    >>> m.cell_of(-0.9, 0.6)
    (1, 0)
    >>> m.center_of(1, 0)
    (-0.75, 0.75)
    >>> m.contains(0.4, 0.0), m.contains(0.5, 0.0)  # right and top edges are excluded
    (True, False)
    """

    data: np.ndarray
    resolution: float
    origin: tuple[float, float]

    def __post_init__(self):
        data = np.asarray(self.data)
        if data.ndim != 2 or data.size == 0:
            raise ValueError(f'map data must be a non-empty 2-D array, got shape {data.shape}')
        if not (np.issubdtype(data.dtype, np.integer)):
            raise ValueError(f'map data must be integer occupancy values, got dtype {data.dtype}')
        if data.min() < -1 or data.max() > 100:
            raise ValueError('map data values must lie in -1..100')
        data = data.astype(np.int8, copy=True)
        data.flags.writeable = False
        resolution = float(self.resolution)
        if not math.isfinite(resolution) or resolution <= 0.0:
            raise ValueError(f'map resolution must be finite and > 0, got {self.resolution!r}')
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f'map origin must be two finite numbers (x, y), got {self.origin!r}')
        object.__setattr__(self, 'data', data)
        object.__setattr__(self, 'resolution', resolution)
        object.__setattr__(self, 'origin', origin)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the grid."""
        return self.data.shape

    @property
    def width_m(self) -> float:
        """Extent along x in metres (cols * resolution)."""
        return self.data.shape[1] * self.resolution

    @property
    def height_m(self) -> float:
        """Extent along y in metres (rows * resolution)."""
        return self.data.shape[0] * self.resolution

    def contains(self, x: float, y: float) -> bool:
        """True if the point lies on the map (lower/left edges included, upper/right excluded)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        # in floats: (x - x0) / res of a finite but huge x (1e308) overflows to inf, which floor() refuses
        c = (x - self.origin[0]) / self.resolution
        r = (y - self.origin[1]) / self.resolution
        return 0.0 <= r < self.data.shape[0] and 0.0 <= c < self.data.shape[1]     # floor(r) in [0, rows)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing the point; ``ValueError`` if it is off the map."""
        if not self.contains(x, y):
            raise ValueError(f'point ({x}, {y}) lies outside the map')
        c = math.floor((x - self.origin[0]) / self.resolution)
        r = math.floor((y - self.origin[1]) / self.resolution)
        return int(r), int(c)

    def center_of(self, r: int, c: int) -> tuple[float, float]:
        """World (x, y) of the centre of cell (r, c)."""
        return (self.origin[0] + (c + 0.5) * self.resolution,
                self.origin[1] + (r + 0.5) * self.resolution)

    def known_bounds(self, margin: float | None = None) -> tuple[float, float, float, float]:
        """World (x0, x1, y0, y1) of the known cells with a margin, never beyond the map: see :func:`known_bounds`."""
        return known_bounds(self.data, self.resolution, self.origin, margin)


def known_bounds(data, resolution: float, origin, margin: float | None = None) -> tuple[float, float, float, float]:
    """The part of a map worth drawing: the known cells (not -1) with a margin, clipped to the map.

    Parameters
    ----------
    data : array-like of int, shape (rows, cols)
        Occupancy values, row 0 at the bottom (-1 = unknown).
    resolution : float
        Cell edge in metres.
    origin : (float, float)
        World (x, y) of the lower-left corner of cell (0, 0).
    margin : float, optional
        Metres added on every side of the known cells' bounding box; default
        ``max(KNOWN_MARGIN_MIN_M, KNOWN_MARGIN_SHARE * larger side of the box)``.

    Returns
    -------
    (x0, x1, y0, y1) : tuple of float
        World-frame bounds, metres, with ``x0 < x1`` and ``y0 < y1``. The whole map
        (exactly ``origin`` to ``origin + (cols, rows) * resolution``) when every cell is
        known, when no cell is known, or when the margin reaches past the map's edges.

    Examples
    --------
    >>> d = np.full((100, 100), -1, np.int8); d[40:60, 30:50] = 0  # 1 m x 1 m known at 5 cm
    >>> known_bounds(d, 0.05, (-2.5, -2.5))  # 0.5 m around x -1.0..0.0, y -0.5..0.5
    (-1.5, 0.5, -1.0, 1.0)
    >>> known_bounds(np.zeros((4, 6), np.int8), 0.5, (1.0, 2.0))  # fully known: the whole map
    (1.0, 4.0, 2.0, 4.0)
    """
    known = np.asarray(data) != -1
    rows, cols = known.shape
    res = float(resolution)
    ox, oy = float(origin[0]), float(origin[1])
    full = (ox, ox + cols * res, oy, oy + rows * res)
    if not known.any():
        return full
    r = np.flatnonzero(known.any(axis=1))
    c = np.flatnonzero(known.any(axis=0))
    r0, r1, c0, c1 = int(r[0]), int(r[-1]) + 1, int(c[0]), int(c[-1]) + 1   # cell edges of the known box
    if margin is None:
        margin = max(KNOWN_MARGIN_MIN_M, KNOWN_MARGIN_SHARE * max(r1 - r0, c1 - c0) * res)
    margin = float(margin)
    if not math.isfinite(margin) or margin < 0.0:
        raise ValueError(f'margin must be finite and >= 0, got {margin!r}')
    # the same expressions as ``full`` at the edges, so that a box touching an edge gives it bit for bit
    x0 = full[0] if c0 == 0 else max(full[0], ox + c0 * res - margin)
    x1 = full[1] if c1 == cols else min(full[1], ox + c1 * res + margin)
    y0 = full[2] if r0 == 0 else max(full[2], oy + r0 * res - margin)
    y1 = full[3] if r1 == rows else min(full[3], oy + r1 * res + margin)
    return (x0, x1, y0, y1)


def obstacle_mask(omap: OccupancyMap, *, lethal: int = LETHAL_OCCUPANCY) -> np.ndarray:
    """Cells that count as obstacles: occupied (``>= lethal``) or unknown (-1).

    In trinary maps occupied cells are exactly 100; in scale/raw maps every value
    from ``lethal`` (default 65, Nav2's default ``occupied_thresh``) up counts.

    Examples
    --------
    >>> m = OccupancyMap(np.array([[0, 64, 65], [100, -1, 10]], np.int8), 1.0, (0, 0))
    >>> obstacle_mask(m)
    array([[False, False,  True],
           [ True,  True, False]])
    """
    return (omap.data >= lethal) | (omap.data == -1)


def speckle(omap: OccupancyMap, n: int, seed: int) -> OccupancyMap:
    """``omap`` with ``n`` of its free cells (value 0) turned occupied (100), drawn with numpy ``seed``:
    SLAM speckle, free-standing obstacles close together (the robustness tests and
    ``tools/stall_survey.py``).

    >>> m = speckle(OccupancyMap(np.zeros((2, 3), np.int8), 1.0, (0, 0)), 2, 0)
    >>> int((m.data == 100).sum()), int((m.data == 0).sum())
    (2, 4)
    """
    data = omap.data.copy()
    cells = np.argwhere(data == 0)
    pick = cells[np.random.default_rng(seed).choice(len(cells), n, replace=False)]
    data[pick[:, 0], pick[:, 1]] = 100
    return OccupancyMap(data, omap.resolution, omap.origin)


def trinary_pixels(omap: OccupancyMap) -> np.ndarray:
    """map_saver's pixels (uint8, row 0 at the bottom) of ``omap``: free (0) as ``FREE_PIXEL``, occupied
    (100) as ``OCCUPIED_PIXEL``, anything else as ``UNKNOWN_PIXEL``; what :func:`save_map` writes back.

    >>> trinary_pixels(OccupancyMap(np.array([[0, 100, -1]], np.int8), 1.0, (0, 0))).tolist()
    [[254, 0, 205]]
    """
    return np.select([omap.data == 0, omap.data == 100], [FREE_PIXEL, OCCUPIED_PIXEL], UNKNOWN_PIXEL).astype(np.uint8)


def _rgb_alpha_q16(image):
    """(R, G, B) and alpha (or None) as float64 arrays on the Q16 scale, image row order."""
    mode = image.mode
    if mode in ('I', 'I;16', 'I;16B', 'I;16L', 'I;16N'):
        grey = np.asarray(image).astype(np.float64)
        if grey.min() < 0 or grey.max() > _Q16_MAX:
            raise ValueError(f'{mode} image values outside 0..65535')
        return (grey, grey, grey), None
    if mode == '1':
        image = image.convert('L')
    elif mode == 'P':
        image = image.convert('RGBA' if 'transparency' in image.info else 'RGB')
    elif mode in ('PA', 'La', 'RGBa'):
        image = image.convert('RGBA')
    elif mode not in ('L', 'LA', 'RGB', 'RGBA'):
        if mode in ('F',):
            raise ValueError('floating-point images are not supported')
        image = image.convert('RGB')
    arr = np.asarray(image).astype(np.float64) * 257.0  # 8-bit -> Q16 quantum, as Magick does
    if image.mode == 'L':
        return (arr, arr, arr), None
    if image.mode == 'LA':
        return (arr[..., 0], arr[..., 0], arr[..., 0]), arr[..., 1]
    if image.mode == 'RGB':
        return (arr[..., 0], arr[..., 1], arr[..., 2]), None
    return (arr[..., 0], arr[..., 1], arr[..., 2]), arr[..., 3]


def occupancy_from_image(image, *, negate: bool = False, occupied_thresh: float = 0.65,
                         free_thresh: float = 0.25, mode: str = 'trinary') -> np.ndarray:
    """Convert a Pillow image to OccupancyGrid values, exactly as Nav2's map_io.cpp.

    Parameters
    ----------
    image : PIL.Image.Image
        Any Pillow image (grey, grey+alpha, RGB, RGBA, palette, 1-bit, 16-bit grey).
    negate : bool
        White is occupied when True (thresholds are not inverted).
    occupied_thresh, free_thresh : float
        Thresholds on the occupancy probability ``occ``.
    mode : {'trinary', 'scale', 'raw'}
        Nav2 map mode (case-insensitive); see the module docstring.

    Returns
    -------
    numpy.ndarray of int8, shape (rows, cols)
        Row 0 is the *bottom* of the image (grid convention).

    Examples
    --------
    >>> from PIL import Image
    >>> img = Image.fromarray(np.array([[0, 128, 254], [255, 200, 100]], np.uint8))
    >>> occupancy_from_image(img)
    array([[  0,   0,  -1],
           [100,  -1,   0]], dtype=int8)
    >>> occupancy_from_image(img, mode='scale')
    array([[  0,   0,  89],
           [100,  62,   0]], dtype=int8)
    """
    mode = str(mode).lower()
    if mode not in _MODES:
        raise ValueError(f'unknown map mode {mode!r} (expected one of {", ".join(_MODES)})')
    (red, green, blue), alpha = _rgb_alpha_q16(image)
    if mode == 'trinary' and alpha is not None:
        total = red + green + blue + alpha
        count = 4.0
    else:
        total = red + green + blue
        count = 3.0
    shade = (total / count) / _Q16_MAX
    occ = shade if negate else 1.0 - shade
    if mode == 'raw':
        value = np.round(shade * 255.0)
        out = np.where((value >= 0) & (value <= 100), value, -1.0)
    else:
        between = -1.0 if mode == 'trinary' else np.rint(
            (occ - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
        out = np.where(occupied_thresh < occ, 100.0, np.where(occ < free_thresh, 0.0, between))
        if mode == 'scale' and alpha is not None:
            out = np.where(alpha != _Q16_MAX, -1.0, out)
    return np.ascontiguousarray(out[::-1]).astype(np.int8)


def _number(doc, key, path):
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(f'{path}: {key!r} must be a number, got {value!r}')
    return float(value)


def load_map(yaml_path) -> OccupancyMap:
    """Load a Nav2 map_server map (YAML + image) into an :class:`OccupancyMap`.

    Parameters
    ----------
    yaml_path : str or os.PathLike
        The map YAML. Required keys: ``image``, ``resolution``, ``origin``
        ``[x, y, yaw]``, ``negate``, ``occupied_thresh``, ``free_thresh``;
        optional ``mode`` (``trinary`` default, ``scale``, ``raw``).

    Returns
    -------
    OccupancyMap

    Raises
    ------
    MapError
        With a one-line message naming the file: missing/unreadable YAML, a
        missing or malformed key, a non-zero yaw, bad thresholds, an unknown mode,
        or an image that is missing, unreadable or truncated.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from PIL import Image
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> Image.fromarray(np.array([[0, 255], [255, 255]], np.uint8)).save(d / 'm.pgm')
    >>> _ = (d / 'm.yaml').write_text('image: m.pgm\\nresolution: 0.1\\norigin: [1.0, 2.0, 0.0]\\n'
    ...                               'negate: 0\\noccupied_thresh: 0.65\\nfree_thresh: 0.25\\n')
    >>> m = load_map(d / 'm.yaml')
    >>> m.data  # the black pixel is the image's top-left, so it lands in the top grid row
    array([[  0,   0],
           [100,   0]], dtype=int8)
    >>> m.resolution, m.origin  # float32 precision, as nav_msgs/OccupancyGrid carries it
    (0.10000000149011612, (1.0, 2.0))
    """
    import yaml
    from PIL import Image, UnidentifiedImageError

    path = os.fspath(yaml_path)
    if not os.path.isfile(path):
        raise MapError(f'{path}: map YAML file does not exist')
    try:
        with open(path, encoding='utf-8') as stream:
            doc = yaml.safe_load(stream)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MapError(f'{path}: cannot read map YAML ({first})') from exc
    if not isinstance(doc, dict):
        raise MapError(f'{path}: map YAML must be a mapping of keys, got {type(doc).__name__}')
    for key in _REQUIRED_KEYS:
        if key not in doc or doc[key] is None:
            raise MapError(f'{path}: missing key {key!r}')

    image_name = doc['image']
    if not isinstance(image_name, str) or not image_name.strip():
        raise MapError(f"{path}: 'image' must be a non-empty file name")
    image_path = image_name if os.path.isabs(image_name) else os.path.join(
        os.path.dirname(os.path.abspath(path)), image_name)

    resolution = _number(doc, 'resolution', path)
    if not math.isfinite(resolution) or resolution <= 0.0:
        raise MapError(f'{path}: resolution must be finite and > 0, got {doc["resolution"]!r}')
    with np.errstate(over="ignore"):
        r32 = float(np.float32(resolution))  # what nav_msgs/OccupancyGrid can carry
    if not math.isfinite(r32) or r32 <= 0.0:
        raise MapError(f'{path}: resolution {doc["resolution"]!r} is outside the float32 range of '
                       'nav_msgs/OccupancyGrid')

    origin = doc['origin']
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(f'{path}: origin must be a list [x, y, yaw] of 3 numbers, got {origin!r}')
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
           for v in origin):
        raise MapError(f'{path}: origin must hold 3 finite numbers, got {origin!r}')
    if float(origin[2]) != 0.0:
        raise MapError(f'{path}: origin yaw must be 0 (got {origin[2]}); rotated maps are not supported')

    negate = doc['negate']
    if isinstance(negate, bool):
        negate = bool(negate)
    elif isinstance(negate, int) and negate in (0, 1):
        negate = bool(negate)
    else:
        raise MapError(f'{path}: negate must be 0, 1, true or false, got {negate!r}')

    occupied_thresh = _number(doc, 'occupied_thresh', path)
    free_thresh = _number(doc, 'free_thresh', path)
    for key, value in (('occupied_thresh', occupied_thresh), ('free_thresh', free_thresh)):
        if not (0.0 <= value <= 1.0):
            raise MapError(f'{path}: {key} must lie in [0, 1], got {value}')
    if free_thresh >= occupied_thresh:
        raise MapError(f'{path}: free_thresh ({free_thresh}) must be smaller than '
                       f'occupied_thresh ({occupied_thresh})')

    mode = doc.get('mode', 'trinary')
    if mode is None:
        mode = 'trinary'
    if not isinstance(mode, str) or mode.lower() not in _MODES:
        raise MapError(f'{path}: unknown mode {mode!r} (expected trinary, scale or raw)')

    if not os.path.isfile(image_path):
        raise MapError(f'{path}: image file {image_path} does not exist')
    try:
        with Image.open(image_path) as image:
            image.load()
            data = occupancy_from_image(image, negate=negate, occupied_thresh=occupied_thresh,
                                        free_thresh=free_thresh, mode=mode)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MapError(f'{path}: cannot read image {image_path} ({detail})') from exc
    if data.size == 0:
        raise MapError(f'{path}: image {image_path} is empty')
    # nav_msgs/OccupancyGrid carries the resolution as float32: store it at that precision so that
    # every consumer (the field node, the sim behind /map, the headless trainer) sees the same grid.
    resolution = float(np.float32(resolution))
    return OccupancyMap(data, resolution, (float(origin[0]), float(origin[1])))


def pgm_bytes(pixels, *, comment: str | None = None) -> bytes:
    """A binary greyscale PGM (P5, maxval 255) of 8-bit pixels given with row 0 at the bottom.

    The image's first row is the top of the map (grid row ``rows - 1``), as map_server reads it;
    ``comment`` (one line) goes into the header after the magic number, as map_saver writes its
    ``# CREATOR`` line.

    >>> pgm_bytes(np.array([[254, 254], [0, 205]], np.uint8), comment='two rows')
    b'P5\\n# two rows\\n2 2\\n255\\n\\x00\\xcd\\xfe\\xfe'
    """
    img = np.asarray(pixels)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f'pixels must be a non-empty 2-D array, got shape {img.shape}')
    if img.dtype != np.uint8:
        raise ValueError(f'pixels must be 8-bit (uint8), got dtype {img.dtype}')
    if comment is not None and ('\n' in comment or '\r' in comment):
        raise ValueError('the PGM comment must be one line')
    rows, cols = img.shape
    header = 'P5\n' + (f'# {comment}\n' if comment is not None else '') + f'{cols} {rows}\n255\n'
    return header.encode('ascii') + np.ascontiguousarray(img[::-1]).tobytes()


def save_map(yaml_path, pixels, resolution: float, origin=(0.0, 0.0), *, creator: str = 'harmonic_field.maps',
             occupied_thresh: float = 0.65, free_thresh: float = 0.25) -> Path:
    """Write a Nav2 map_server map: the YAML at ``yaml_path`` and its image ``<stem>.pgm`` beside it.

    Parameters
    ----------
    yaml_path : str or os.PathLike
        The YAML file to write (its folder is created); the image gets the same name with ``.pgm``.
    pixels : numpy.ndarray of uint8, shape (rows, cols)
        map_saver's pixel values, row 0 at the bottom (grid convention): ``OCCUPIED_PIXEL`` (0),
        ``UNKNOWN_PIXEL`` (205), ``FREE_PIXEL`` (254); any other grey level is written as given.
    resolution : float
        Cell edge in metres.
    origin : (float, float)
        Map-frame (x, y) of the lower-left corner of cell (0, 0), metres (yaw 0).
    creator : str
        Named in the image header: ``# CREATOR: <creator> <resolution> m/pix``, as map_saver writes it.
    occupied_thresh, free_thresh : float
        Written to the YAML (``mode: trinary``, ``negate: 0``). An unknown pixel (occupancy 0.196)
        reads back as unknown only with ``free_thresh <= 0.196``; with the default 0.25 it reads as free.

    Returns
    -------
    pathlib.Path
        The YAML path.

    Examples
    --------
    >>> import tempfile
    >>> px = np.full((2, 3), FREE_PIXEL, np.uint8); px[0, 0] = OCCUPIED_PIXEL; px[1, 2] = UNKNOWN_PIXEL
    >>> path = save_map(Path(tempfile.mkdtemp()) / 'm.yaml', px, 0.05, (-1.0, 2.0), free_thresh=0.196)
    >>> print(path.read_text(), end='')
    image: m.pgm
    mode: trinary
    resolution: 0.05
    origin: [-1.0, 2.0, 0.0]
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196
    >>> load_map(path).data
    array([[100,   0,   0],
           [  0,   0,  -1]], dtype=int8)
    """
    yaml_path = Path(yaml_path)
    resolution = float(resolution)
    ox, oy = (float(v) for v in origin)
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    image_path = yaml_path.with_suffix('.pgm')
    image_path.write_bytes(pgm_bytes(pixels, comment=f'CREATOR: {creator} {resolution:.3f} m/pix'))
    yaml_path.write_text(f'image: {image_path.name}\nmode: trinary\nresolution: {resolution!r}\n'
                         f'origin: [{ox!r}, {oy!r}, 0.0]\nnegate: 0\noccupied_thresh: {float(occupied_thresh)!r}\n'
                         f'free_thresh: {float(free_thresh)!r}\n')
    return yaml_path
