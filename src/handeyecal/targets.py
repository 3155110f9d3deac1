"""Calibration targets: their description and the 3D coordinates of their points in the target frame.

The target frame (``docs/conventions.md``): x along the columns, y along the rows (down the printed page),
z = x × y, pointing into the board. Metres. Layouts follow OpenCV's boards so that detections map to points
without re-indexing:

- ``chessboard``: ``cols`` x ``rows`` inner corners; point ``j = r * cols + c`` at ``(c * square, r * square, 0)``.
  The origin is the first inner corner (OpenCV's ``findChessboardCorners`` order).
- ``charuco``: ``cols`` x ``rows`` squares (OpenCV's ``CharucoBoard((cols, rows), square, marker, dictionary)``);
  inner corner ``j = r * (cols - 1) + c`` at ``((c + 1) * square, (r + 1) * square, 0)``; origin at the board's
  top-left outer corner.
- ``apriltag_grid``: ``cols`` x ``rows`` tags of side ``marker`` with gaps of ``spacing * marker`` (Kalibr's
  AprilGrid parametrisation, laid out as OpenCV's ``GridBoard``): tag ``id = first_id + r * cols + c`` has its
  corners ``k = 0..3`` (clockwise from top-left, as OpenCV's detector returns them) at
  ``(x0, y0), (x0 + m, y0), (x0 + m, y0 + m), (x0, y0 + m)`` with ``x0 = c (1 + spacing) m``,
  ``y0 = r (1 + spacing) m``; point ``j = 4 * (r * cols + c) + k``. Origin at the top-left corner of the first tag.
- ``apriltag``: a single tag of side ``marker`` (the black border's outer size) and id ``tag_id``; corners
  clockwise from top-left at ``(-m/2, -m/2), (m/2, -m/2), (m/2, m/2), (-m/2, m/2)``; origin at the tag centre.
- ``circles``: ``cols`` x ``rows`` circle centres spaced ``square`` apart (``(c * square, r * square, 0)``, point
  ``j = r * cols + c``); with ``asymmetric=True`` OpenCV's asymmetric grid, centre ``((2 c + r % 2) * square,
  r * square, 0)``. ``marker`` is the circle diameter.

This module is part of the math core and never imports OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

__all__ = ["TAG_TYPES", "TARGET_TYPES", "TargetSpec"]

TARGET_TYPES = ("chessboard", "charuco", "apriltag_grid", "apriltag", "circles")
#: Targets whose points are tag corners (located from the tags' edges).
TAG_TYPES = ("apriltag", "apriltag_grid")


@dataclass(frozen=True)
class TargetSpec:
    """A calibration target.

    Parameters
    ----------
    type : {"chessboard", "charuco", "apriltag_grid", "apriltag", "circles"}
    cols, rows : int
        chessboard: inner corners per row / per column; charuco: squares; apriltag_grid: tags; circles: circles.
        Ignored for a single ``apriltag``.
    square : float
        Square side (chessboard, charuco) or circle spacing (circles), metres.
    marker : float
        ArUco marker side (charuco), tag side (apriltag, apriltag_grid) or circle diameter (circles), metres.
    spacing : float
        apriltag_grid: gap between tags as a fraction of the tag side.
    dictionary : str
        ArUco dictionary (``DICT_6X6_250``) or AprilTag family (``tag36h11``).
    asymmetric : bool
        circles: OpenCV's asymmetric grid.
    tag_id : int
        apriltag: the id of the single tag.
    first_id : int
        apriltag_grid: id of the first tag.
    legacy : bool
        charuco: OpenCV's legacy pattern (boards made before OpenCV 4.6 with an even number of rows).
    """

    type: str
    cols: int = 0
    rows: int = 0
    square: float = 0.0
    marker: float = 0.0
    spacing: float = 0.3
    dictionary: str = ""
    asymmetric: bool = False
    tag_id: int = 0
    first_id: int = 0
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.type not in TARGET_TYPES:
            raise ConfigError(f"target.type: expected one of {', '.join(TARGET_TYPES)}, got {self.type!r}")
        if self.type != "apriltag":
            minimum = 2 if self.type in ("charuco", "chessboard", "circles") else 1
            if int(self.cols) < minimum or int(self.rows) < minimum:
                raise ConfigError(
                    f"target ({self.type}): cols and rows must be at least {minimum}, got {self.cols} x {self.rows}"
                )
        if self.type in ("chessboard", "charuco", "circles") and not self.square > 0:
            raise ConfigError(f"target ({self.type}): 'square' must be a positive length in metres, got {self.square}")
        if self.type in ("charuco", "apriltag", "apriltag_grid") and not self.marker > 0:
            raise ConfigError(f"target ({self.type}): 'marker' must be a positive length in metres, got {self.marker}")
        if self.type == "charuco" and not self.marker < self.square:
            raise ConfigError(
                f"target (charuco): marker ({self.marker} m) must be smaller than square ({self.square} m)"
            )
        if self.type == "circles" and self.asymmetric and int(self.rows) % 2 == 0:
            raise ConfigError(
                f"target (circles, asymmetric): rows must be odd, got {self.rows}; OpenCV numbers the rows of an "
                "asymmetric grid with an even row count in swapped pairs, which no rigid board layout matches"
            )
        if self.type == "apriltag_grid" and not self.spacing > 0:
            raise ConfigError(f"target (apriltag_grid): 'spacing' must be positive, got {self.spacing}")
        if self.type in ("charuco", "apriltag", "apriltag_grid") and not self.dictionary:
            default = "DICT_6X6_250" if self.type == "charuco" else "tag36h11"
            object.__setattr__(self, "dictionary", default)

    # ------------------------------------------------------------------------------------------------------------
    @property
    def is_planar(self) -> bool:
        """All supported targets are planar (z = 0 in the target frame)."""
        return True

    @property
    def n_points(self) -> int:
        """Number of points the target defines (the length of :meth:`object_points`)."""
        return int(self.object_points().shape[0])

    @property
    def min_points(self) -> int:
        """Fewest detected points with which a view's pose is accepted."""
        return 4

    def object_points(self) -> NDArray[np.float64]:
        """Coordinates of every target point in the target frame, shape (M, 3), metres; index = point id."""
        c, r = int(self.cols), int(self.rows)
        if self.type == "chessboard":
            return _grid(c, r, self.square)
        if self.type == "charuco":
            return _grid(c - 1, r - 1, self.square) + np.array([self.square, self.square, 0.0])
        if self.type == "circles":
            if not self.asymmetric:
                return _grid(c, r, self.square)
            jj, ii = np.meshgrid(np.arange(c), np.arange(r))
            x = (2 * jj + ii % 2) * self.square
            y = ii * self.square
            return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1).astype(np.float64)
        m = self.marker
        corners = np.array([[0.0, 0.0], [m, 0.0], [m, m], [0.0, m]])
        if self.type == "apriltag":
            pts = corners - m / 2
            return np.column_stack([pts, np.zeros(4)])
        pitch = (1.0 + self.spacing) * m
        jj, ii = np.meshgrid(np.arange(c), np.arange(r))
        origins = np.stack([jj.ravel() * pitch, ii.ravel() * pitch], axis=-1)  # (T, 2), tag order r * cols + c
        pts = (origins[:, None, :] + corners[None]).reshape(-1, 2)
        return np.column_stack([pts, np.zeros(len(pts))])

    def tag_ids(self) -> NDArray[np.int64]:
        """Marker ids of an apriltag_grid (row-major from the top-left) or the single apriltag, shape (T,)."""
        if self.type == "apriltag":
            return np.array([self.tag_id], dtype=np.int64)
        if self.type == "apriltag_grid":
            return self.first_id + np.arange(int(self.cols) * int(self.rows), dtype=np.int64)
        raise ValueError(f"target type {self.type!r} has no tag ids")

    def extent(self) -> tuple[float, float, float, float]:
        """Printed area ``(x_min, y_min, x_max, y_max)`` in the target frame, metres, without a white margin."""
        s, m = self.square, self.marker
        if self.type == "chessboard":
            return (-s, -s, self.cols * s, self.rows * s)
        if self.type == "charuco":
            return (0.0, 0.0, self.cols * s, self.rows * s)
        if self.type == "apriltag":
            return (-m / 2, -m / 2, m / 2, m / 2)
        pts = self.object_points()
        pad = m / 2 if self.type == "circles" else 0.0
        return (
            float(pts[:, 0].min() - pad),
            float(pts[:, 1].min() - pad),
            float(pts[:, 0].max() + pad),
            float(pts[:, 1].max() + pad),
        )

    def to_dict(self) -> dict:
        """JSON/YAML-ready dictionary of the non-default fields relevant to this type."""
        d: dict = {"type": self.type}
        if self.type != "apriltag":
            d.update(cols=int(self.cols), rows=int(self.rows))
        if self.square:
            d["square"] = float(self.square)
        if self.marker:
            d["marker"] = float(self.marker)
        if self.type == "apriltag_grid":
            d["spacing"] = float(self.spacing)
            d["first_id"] = int(self.first_id)
        if self.dictionary:
            d["dictionary"] = self.dictionary
        if self.type == "circles":
            d["asymmetric"] = bool(self.asymmetric)
        if self.type == "apriltag":
            d["tag_id"] = int(self.tag_id)
        if self.type == "charuco" and self.legacy:
            d["legacy"] = True
        return d


def _grid(cols: int, rows: int, step: float) -> NDArray[np.float64]:
    """Row-major grid of points ``(c * step, r * step, 0)``, shape (cols * rows, 3)."""
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([jj.ravel() * step, ii.ravel() * step, np.zeros(jj.size)], axis=-1).astype(np.float64)
