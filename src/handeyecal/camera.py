"""Camera model in numpy: pinhole with OpenCV's radial-tangential (rational) distortion, or OpenCV's fisheye model.

This module is part of the math core (it never imports OpenCV) and reproduces OpenCV's ``projectPoints`` and
``fisheye.projectPoints`` formulas exactly, so that the simulator, the refinement and the image pipeline agree
on one model. Frames: points ``p_cam`` (N,3) in the camera's optical frame (x right, y down, z forward), metres;
pixels ``uv`` (N,2) with the centre of the top-left pixel at (0, 0). See ``docs/conventions.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InvalidInputError

Array = NDArray[np.float64]

__all__ = ["FISHEYE_NAMES", "PINHOLE_NAMES", "CameraModel"]

#: Names of the intrinsic parameters of each model, in the order of (fx, fy, cx, cy, distortion coefficients).
PINHOLE_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
FISHEYE_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    dist : ndarray, shape (D,)
        ``model="pinhole"``: OpenCV order ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``, D in {0, 4, 5, 8}.
        ``model="fisheye"``: ``(k1, k2, k3, k4)``.
    width, height : int
        Image size in pixels (0 when unknown).
    model : {"pinhole", "fisheye"}
    """

    K: Array
    dist: Array = field(default_factory=lambda: np.zeros(5))
    width: int = 0
    height: int = 0
    model: str = "pinhole"

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        dist = np.array(self.dist, dtype=np.float64).ravel()
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise InvalidInputError(f"camera matrix K: expected a finite (3, 3) array, got shape {K.shape}")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1.0) > 1e-9 or np.any(K[1:, :1]) or np.any(K[2, :2]):
            raise InvalidInputError(
                f"camera matrix K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got "
                f"{np.array2string(K, precision=4)}"
            )
        if self.model not in ("pinhole", "fisheye"):
            raise InvalidInputError(f"camera model: expected 'pinhole' or 'fisheye', got {self.model!r}")
        allowed = (0, 4, 5, 8) if self.model == "pinhole" else (4,)
        if dist.size not in allowed:
            raise InvalidInputError(
                f"distortion ({self.model}): expected {' or '.join(map(str, allowed))} coefficients, got {dist.size}"
            )
        if not np.isfinite(dist).all():
            raise InvalidInputError("distortion coefficients contain NaN or infinity")
        K.setflags(write=False)
        dist.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)

    # ------------------------------------------------------------------------------------------------------------
    @property
    def dist8(self) -> Array:
        """Pinhole distortion padded to (k1, k2, p1, p2, k3, k4, k5, k6)."""
        d = np.zeros(8)
        d[: self.dist.size] = self.dist
        return d

    def distort_normalized(self, xy: ArrayLike) -> Array:
        """Apply the distortion to normalised image coordinates ``xy = (X/Z, Y/Z)`` (..., 2) -> (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        x, y = xy[..., 0], xy[..., 1]
        if self.model == "fisheye":
            k1, k2, k3, k4 = self.dist
            r = np.hypot(x, y)
            th = np.arctan(r)
            th2 = th * th
            thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
            scale = np.where(r > 1e-12, thd / np.where(r > 1e-12, r, 1.0), 1.0)
            return xy * scale[..., None]
        k1, k2, p1, p2, k3, k4, k5, k6 = self.dist8
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def normalized_to_pixels(self, xy_d: ArrayLike) -> Array:
        """Distorted normalised coordinates (..., 2) -> pixels (..., 2) through K."""
        xy_d = np.asarray(xy_d, dtype=np.float64)
        K = self.K
        u = K[0, 0] * xy_d[..., 0] + K[0, 1] * xy_d[..., 1] + K[0, 2]
        v = K[1, 1] * xy_d[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def pixels_to_normalized_distorted(self, uv: ArrayLike) -> Array:
        """Pixels (..., 2) -> distorted normalised coordinates (..., 2) through inv(K)."""
        uv = np.asarray(uv, dtype=np.float64)
        K = self.K
        y = (uv[..., 1] - K[1, 2]) / K[1, 1]
        x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def project(self, p_cam: ArrayLike) -> Array:
        """Project points (..., 3) in the camera frame (metres) to pixels (..., 2).

        Points at or behind the camera (Z <= 0) give NaN.
        """
        p = np.asarray(p_cam, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[..., :2] / np.where(z > 0, z, np.nan)[..., None]
        return self.normalized_to_pixels(self.distort_normalized(xy))

    def undistort_normalized(self, xy_d: ArrayLike, iterations: int = 20) -> Array:
        """Invert :meth:`distort_normalized` (..., 2) -> (..., 2) by Newton iterations with a numeric Jacobian.

        Converges to machine precision within a few iterations wherever the distortion is monotonic
        (inside the calibrated field of view).
        """
        target = np.asarray(xy_d, dtype=np.float64)
        if self.model == "pinhole" and not np.any(self.dist):
            return target.copy()
        xy = target.copy()
        h = 1e-7
        for _ in range(iterations):
            f = self.distort_normalized(xy) - target
            fx = (self.distort_normalized(xy + [h, 0.0]) - self.distort_normalized(xy - [h, 0.0])) / (2 * h)
            fy = (self.distort_normalized(xy + [0.0, h]) - self.distort_normalized(xy - [0.0, h])) / (2 * h)
            a, c = fx[..., 0], fx[..., 1]
            b, d = fy[..., 0], fy[..., 1]
            det = a * d - b * c
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (d * f[..., 0] - b * f[..., 1]) / det
            dy = (-c * f[..., 0] + a * f[..., 1]) / det
            xy = xy - np.stack([dx, dy], axis=-1)
            if np.nanmax(np.abs(f)) < 1e-15:
                break
        return xy

    def rays(self, uv: ArrayLike) -> Array:
        """Unit-free viewing rays ``(x, y, 1)`` (..., 3) in the camera frame for pixels (..., 2)."""
        xy = self.undistort_normalized(self.pixels_to_normalized_distorted(uv))
        return np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (K as nested lists, dist as a list)."""
        return {
            "model": self.model,
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        """Inverse of :meth:`to_dict`."""
        return cls(
            K=np.asarray(d["K"], dtype=float),
            dist=np.asarray(d.get("dist", []), dtype=float),
            width=int(d.get("width", 0)),
            height=int(d.get("height", 0)),
            model=d.get("model", "pinhole"),
        )
