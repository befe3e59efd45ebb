"""Calibration targets: their TOML description and their detection in an image (OpenCV underneath).

A board is described once in a small TOML file::

    [board]                      # a checkerboard
    kind = "checkerboard"
    inner_corners = [9, 6]       # at least this many inner corners along x and y (larger boards are found)
    square_mm = 20.0

    [board]                      # a ChArUco board (cv2.aruco; partial views allowed)
    kind = "charuco"
    squares = [8, 6]             # squares along x and y
    square_mm = 15.0
    marker_mm = 11.0
    dictionary = "DICT_5X5_100"

    [board]                      # a grid of circles (dark on light or light on dark)
    kind = "circles"
    grid = [4, 11]               # circles per row, rows
    pitch_mm = 10.0              # asymmetric: the x spacing of a row is 2 * pitch, rows pitch apart
    diameter_mm = 5.0
    asymmetric = true

Detection (:func:`detect_board`) returns the image points (x, y) px of the board's features, their
board coordinates (z = 0, mm), an estimate of the feature noise (px) and, for a checkerboard, the
detection scale it chose.  A checkerboard is searched at several image scales (the sector-based
detector misses grids whose squares are too large or too small for it, and may return a lattice
along the squares' diagonals); a candidate grid is accepted only when its cells alternate dark /
light (the topology check), and the accepted grid with the most corners wins.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusedge.errors import InputError, NothingFoundError

KINDS = ("checkerboard", "charuco", "circles")
# Dark/light separation of the cells of an accepted checkerboard grid (difference of the two cell
# classes' means over their pooled std). Real boards measure 35-55; a lattice along the squares'
# diagonals puts every "cell centre" on a corner and measures < 0.1.
MIN_CELL_SEPARATION = 6.0


@dataclass(frozen=True)
class Board:
    """A calibration target.

    Attributes
    ----------
    kind : "checkerboard", "charuco" or "circles"
    size : (nx, ny)
        checkerboard: inner corners; charuco: squares; circles: circles per row and rows.
    square_mm : float
        checkerboard / charuco square side; circles: the pitch (see the module docstring).
    marker_mm : float or None
        charuco marker side.
    dictionary : str or None
        charuco: an OpenCV predefined dictionary name (``DICT_5X5_100``, ...).
    diameter_mm : float or None
        circles: the circle diameter (for the ellipse-centre bias).
    asymmetric : bool
        circles: an asymmetric grid.
    source : str
        File it was read from (messages).
    """

    kind: str
    size: tuple[int, int]
    square_mm: float
    marker_mm: float | None = None
    dictionary: str | None = None
    diameter_mm: float | None = None
    asymmetric: bool = False
    source: str = ""

    @classmethod
    def checkerboard(cls, inner_corners, square_mm: float) -> "Board":
        b = cls("checkerboard", (int(inner_corners[0]), int(inner_corners[1])), float(square_mm))
        b.validate()
        return b

    def validate(self, path=None) -> None:
        """InputError naming ``path`` (or the board) when a value is out of range."""
        where = path or self.source or "board"
        nx, ny = self.size
        if self.kind not in KINDS:
            raise InputError(f"board kind must be one of {', '.join(KINDS)}, got {self.kind!r}", where)
        if self.square_mm <= 0 or not np.isfinite(self.square_mm):
            raise InputError(f"square/pitch must be > 0 mm, got {self.square_mm}", where)
        if self.kind == "checkerboard" and (nx < 3 or ny < 3):
            raise InputError(f"a checkerboard needs at least 3 x 3 inner corners, got {nx} x {ny}", where)
        if self.kind == "charuco":
            if nx < 3 or ny < 3:
                raise InputError(f"a ChArUco board needs at least 3 x 3 squares, got {nx} x {ny}", where)
            if self.marker_mm is None or not 0 < self.marker_mm < self.square_mm:
                raise InputError(f"marker_mm must be in (0, square_mm), got {self.marker_mm}", where)
            if not isinstance(self.dictionary, str) or not self.dictionary.startswith("DICT_"):
                raise InputError(f"dictionary must be an OpenCV name such as DICT_5X5_100, got {self.dictionary!r}", where)
            import cv2

            if not hasattr(cv2.aruco, self.dictionary):
                raise InputError(f"unknown ArUco dictionary {self.dictionary!r}", where)
        if self.kind == "circles":
            if nx < 2 or ny < 3:
                raise InputError(f"a circle grid needs at least 2 x 3 circles, got {nx} x {ny}", where)
            if self.diameter_mm is not None and not 0 < self.diameter_mm < self.square_mm * (2 if self.asymmetric else 1):
                raise InputError(f"diameter_mm must be in (0, pitch), got {self.diameter_mm}", where)

    def object_points_mm(self) -> np.ndarray:
        """All features of the board, (N, 3) mm, z = 0, in the detector's order."""
        nx, ny = self.size
        s = self.square_mm
        if self.kind == "charuco":
            return np.asarray(self._aruco_board().getChessboardCorners(), np.float64).reshape(-1, 3)
        if self.kind == "circles" and self.asymmetric:
            return np.array([((2 * i + j % 2) * s, j * s, 0.0) for j in range(ny) for i in range(nx)])
        return np.array([(i * s, j * s, 0.0) for j in range(ny) for i in range(nx)])

    def _aruco_board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(self.size), self.square_mm, self.marker_mm, d)

    def to_dict(self) -> dict:
        out = {"kind": self.kind, "size": list(self.size), "square_mm": self.square_mm}
        for k in ("marker_mm", "dictionary", "diameter_mm"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        if self.kind == "circles":
            out["asymmetric"] = self.asymmetric
        return out


def _pair(v, key, path) -> tuple[int, int]:
    if (not isinstance(v, list) or len(v) != 2
            or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v)):
        raise InputError(f"`{key}` must be [nx, ny] positive integers, got {v!r}", path)
    return int(v[0]), int(v[1])


def _num(t: dict, key: str, path, required=True):
    v = t.get(key)
    if v is None and not required:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"`{key}` must be a number (mm), got {v!r}", path)
    return float(v)


def board_from_dict(obj, path=None) -> Board:
    """Validate a ``[board]`` table (or a mapping holding one)."""
    t = obj.get("board", obj) if isinstance(obj, dict) else None
    if not isinstance(t, dict):
        raise InputError("needs a [board] table", path)
    kind = t.get("kind")
    if kind not in KINDS:
        raise InputError(f"`kind` must be one of {', '.join(KINDS)}, got {kind!r}", path)
    known = {"checkerboard": {"kind", "inner_corners", "square_mm"},
             "charuco": {"kind", "squares", "square_mm", "marker_mm", "dictionary"},
             "circles": {"kind", "grid", "pitch_mm", "diameter_mm", "asymmetric"}}[kind]
    extra = sorted(set(t) - known)
    if extra:
        raise InputError(f"unknown key(s) for a {kind} board: {', '.join(extra)}", path)
    if kind == "checkerboard":
        b = Board(kind, _pair(t.get("inner_corners"), "inner_corners", path), _num(t, "square_mm", path),
                  source=str(path or ""))
    elif kind == "charuco":
        b = Board(kind, _pair(t.get("squares"), "squares", path), _num(t, "square_mm", path),
                  marker_mm=_num(t, "marker_mm", path), dictionary=t.get("dictionary"), source=str(path or ""))
    else:
        asym = t.get("asymmetric", False)
        if not isinstance(asym, bool):
            raise InputError(f"`asymmetric` must be true or false, got {asym!r}", path)
        b = Board(kind, _pair(t.get("grid"), "grid", path), _num(t, "pitch_mm", path),
                  diameter_mm=_num(t, "diameter_mm", path, required=False), asymmetric=asym, source=str(path or ""))
    b.validate(path)
    return b


def read_board(path: str | os.PathLike) -> Board:
    """Read a board TOML file; InputError naming the file on any problem."""
    p = Path(path)
    if not p.is_file():
        raise InputError("board file not found", p)
    try:
        obj = tomllib.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(f"not a valid TOML board description ({str(e).splitlines()[0]})", p) from None
    return board_from_dict(obj, p)


@dataclass(frozen=True)
class BoardCorners:
    """The features of a board found in one image.

    Attributes
    ----------
    uv_px : ndarray (N, 2)
        Feature positions (x, y) px (corners; circle blob centroids).
    board_mm : ndarray (N, 3)
        The same features on the board (z = 0), mm.
    grid_shape : (cols, rows)
        Grid of the features found (checkerboard / circles); ChArUco: the board's inner corners.
    ids : ndarray (N,) int
        Index of each feature in :meth:`Board.object_points_mm` order (checkerboard: row-major in
        the grid found).
    noise_px : float
        Feature noise estimated from the grid itself (robust third differences along its rows and
        columns; NaN when the grid is too small).
    scale : float
        Image scale the board was detected at (refined at full resolution).
    view : str
        Name of the image (messages).
    notes : tuple of str
        What the detection tried and rejected.
    """

    uv_px: np.ndarray
    board_mm: np.ndarray
    grid_shape: tuple[int, int]
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    noise_px: float = float("nan")
    scale: float = 1.0
    view: str = ""
    notes: tuple = ()


def grey_u8(image: np.ndarray) -> np.ndarray:
    """uint8 grey copy of an image (colour converted, other dtypes stretched min-max)."""
    import cv2

    a = np.asarray(image)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.dtype != np.uint8:
        a = cv2.normalize(a.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return a


def grid_noise_px(uv_grid: np.ndarray) -> float:
    """Feature noise (px) of a (rows, cols, 2) grid: robust std of the third differences along rows
    and columns over sqrt(20) (a third difference of white noise has variance 20 sigma^2; a
    projective grid's own third differences are negligible at a few pixels per square)."""
    d = []
    for ax in (0, 1):
        if uv_grid.shape[ax] >= 4:
            d.append(np.diff(uv_grid, 3, axis=ax).reshape(-1, 2))
    if not d:
        return float("nan")
    d = np.concatenate(d).ravel()
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(20.0))


def cell_separation(grey: np.ndarray, uv_grid: np.ndarray) -> float:
    """Dark/light separation of a checkerboard grid's cells (see MIN_CELL_SEPARATION)."""
    import cv2

    c = 0.25 * (uv_grid[:-1, :-1] + uv_grid[1:, 1:] + uv_grid[1:, :-1] + uv_grid[:-1, 1:])
    val = cv2.remap(grey.astype(np.float32), c[..., 0].astype(np.float32), c[..., 1].astype(np.float32),
                    cv2.INTER_LINEAR)
    r, q = c.shape[:2]
    even = (np.add.outer(np.arange(r), np.arange(q)) % 2) == 0
    a, b = val[even], val[~even]
    if a.size < 1 or b.size < 1:
        return 0.0
    pooled = np.sqrt(0.5 * (a.var() + b.var())) + 1e-6 * max(1.0, float(np.ptp(val)))
    return float(abs(a.mean() - b.mean()) / max(pooled, 0.5))


def _refine(grey, uv, spacing_px):
    import cv2

    win = int(np.clip(round(0.3 * spacing_px), 2, 15))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
    out = cv2.cornerSubPix(grey, uv.astype(np.float32).reshape(-1, 1, 2), (win, win), (-1, -1), crit)
    return out.reshape(-1, 2).astype(np.float64)


def _checker_candidates(grey, pattern, scale, exhaustive):
    """Grids (rows, cols, 2) in full-resolution px found at ``scale`` (sector detector, then, in the
    exhaustive pass, its exhaustive mode and the classic detector)."""
    import cv2

    det = grey if scale == 1.0 else cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    flags = cv2.CALIB_CB_LARGER | (cv2.CALIB_CB_EXHAUSTIVE if exhaustive else 0)
    ok, corners, meta = cv2.findChessboardCornersSBWithMeta(det, tuple(pattern), flags)
    if ok:
        rows, cols = meta.shape
        # pixel centres of the resized image back to full resolution
        return [(corners.reshape(rows, cols, 2).astype(np.float64) + 0.5) / scale - 0.5]
    if exhaustive:
        ok, corners = cv2.findChessboardCorners(det, tuple(pattern),
                                                cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            cols, rows = pattern
            return [(corners.reshape(rows, cols, 2).astype(np.float64) + 0.5) / scale - 0.5]
    return []


def detection_scales(shape) -> list[float]:
    """Scales tried for a checkerboard: full resolution and halvings while the image keeps >= 240 px."""
    s, out = 1.0, []
    while min(shape[:2]) * s >= 240 and len(out) < 4:
        out.append(s)
        s *= 0.5
    return out or [1.0]


def _find_checkerboard(grey, board: Board, scale, view):
    pattern = board.size
    scales = [scale] if scale is not None else detection_scales(grey.shape)
    best, notes = None, []
    for s, exhaustive in [(s, False) for s in scales] + [(s, True) for s in scales]:
        if exhaustive and best is not None:
            break
        for uv in _checker_candidates(grey, pattern, s, exhaustive):
            rows, cols = uv.shape[:2]
            spacing = float(np.median(np.linalg.norm(np.diff(uv, axis=1), axis=2)))
            sep = cell_separation(grey, uv)
            if sep < MIN_CELL_SEPARATION:
                if exhaustive and any(n.startswith(f"scale {s:g}:") for n in notes):
                    continue
                notes.append(f"scale {s:g}: a {cols} x {rows} grid whose cells do not alternate dark/light "
                             f"(separation {sep:.1f}): it runs along the squares' diagonals, rejected")
                continue
            if best is None or rows * cols > best[0].shape[0] * best[0].shape[1]:
                best = (uv, s, spacing)
    if best is None:
        why = "; ".join(notes) if notes else f"no {pattern[0]} x {pattern[1]} checkerboard found at scale(s) " \
                                              f"{', '.join(f'{s:g}' for s in scales)}"
        raise NothingFoundError(f"{view}: {why}" if view else why)
    uv, s, spacing = best
    rows, cols = uv.shape[:2]
    uv = _refine(grey, uv.reshape(-1, 2), spacing).reshape(rows, cols, 2)
    ij = np.array([(c, r) for r in range(rows) for c in range(cols)], dtype=np.float64)
    board_mm = np.column_stack([ij * board.square_mm, np.zeros(len(ij))])
    return BoardCorners(uv.reshape(-1, 2), board_mm, (cols, rows), np.arange(rows * cols), grid_noise_px(uv), s,
                        view, tuple(notes))


def _find_charuco(grey, board: Board, view):
    import cv2

    cb = board._aruco_board()
    det = cv2.aruco.CharucoDetector(cb)
    corners, ids, _, marker_ids = det.detectBoard(grey)
    n = 0 if ids is None else len(ids)
    if n < 6:
        nm = 0 if marker_ids is None else len(marker_ids)
        raise NothingFoundError(f"{view + ': ' if view else ''}ChArUco board: {nm} marker(s), {n} corner(s) found "
                                f"(need >= 6 corners)")
    ids = ids.ravel().astype(int)
    obj = board.object_points_mm()[ids]
    uv = corners.reshape(-1, 2).astype(np.float64)
    nx, ny = board.size[0] - 1, board.size[1] - 1
    # noise from the rows/columns of the inner-corner grid that were seen whole
    grid = np.full((ny, nx, 2), np.nan)
    grid[ids // nx, ids % nx] = uv
    d = []
    for g in (grid, grid.transpose(1, 0, 2)):
        for row in g:
            ok = np.all(np.isfinite(row), axis=1)
            if ok.sum() >= 4:
                d.append(np.diff(row[ok], 3, axis=0))
    noise = float("nan")
    if d:
        dd = np.concatenate(d).ravel()
        noise = float(1.4826 * np.median(np.abs(dd - np.median(dd))) / np.sqrt(20.0))
    return BoardCorners(uv, obj, (nx, ny), ids, noise, 1.0, view)


def _find_circles(grey, board: Board, view):
    import cv2

    p = cv2.SimpleBlobDetector_Params()
    p.minArea, p.maxArea = 12.0, 0.05 * grey.shape[0] * grey.shape[1]
    p.minCircularity, p.minConvexity, p.minInertiaRatio = 0.5, 0.8, 0.1
    p.minDistBetweenBlobs = 3.0
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if board.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    found = None
    for img in (grey, 255 - grey):  # dark circles on light, then light on dark
        for extra in (0, cv2.CALIB_CB_CLUSTERING):
            ok, centres = cv2.findCirclesGrid(img, tuple(board.size), flags=flags | extra,
                                              blobDetector=cv2.SimpleBlobDetector_create(p))
            if ok:
                found = centres
                break
        if found is not None:
            break
    if found is None:
        raise NothingFoundError(f"{view + ': ' if view else ''}no {board.size[0]} x {board.size[1]} "
                                f"{'asymmetric ' if board.asymmetric else ''}circle grid found")
    uv = found.reshape(-1, 2).astype(np.float64)
    nx, ny = board.size
    noise = grid_noise_px(uv.reshape(ny, nx, 2)) if not board.asymmetric else float("nan")
    return BoardCorners(uv, board.object_points_mm(), (nx, ny), np.arange(nx * ny), noise, 1.0, view)


def detect_board(image: np.ndarray, board: Board, *, scale: float | None = None, view: str = "") -> BoardCorners:
    """Find ``board`` in ``image``.

    Parameters
    ----------
    image : ndarray (H, W) or (H, W, 3)
    board : Board
    scale : float, optional
        Checkerboards: detect only on the image resized by ``scale`` (default: try full resolution
        and its halvings, keep the largest grid that passes the topology check).
    view : str
        Name of the image, used in messages.

    Raises
    ------
    NothingFoundError
        The board was not found (the message names ``view`` and says what was rejected).
    """
    g = grey_u8(image)
    if board.kind == "checkerboard":
        return _find_checkerboard(g, board, scale, view)
    if board.kind == "charuco":
        return _find_charuco(g, board, view)
    return _find_circles(g, board, view)


def find_board_corners(image: np.ndarray, pattern: tuple[int, int], *, square_mm: float,
                       scale: float | None = None) -> BoardCorners:
    """Checkerboard shortcut: :func:`detect_board` with ``Board.checkerboard(pattern, square_mm)``."""
    if square_mm <= 0:
        raise InputError(f"square size must be > 0, got {square_mm}")
    return detect_board(image, Board.checkerboard(pattern, square_mm), scale=scale)
