"""Time-stamped pose streams and their interpolation at other times.

A robot stream (100-1000 Hz) is interpolated at the camera's times: rotation by SLERP between neighbouring samples
(:class:`scipy.spatial.transform.Slerp`), translation by a cubic spline (:class:`scipy.interpolate.CubicSpline`)
or linearly. A query outside the stream or inside a gap (two samples further apart than ``max_gap_s``) is
refused, never extrapolated, and the refusal names the gap. Conventions: ``docs/conventions.md`` (``T_a_b`` is
the pose of b in a; metres, radians, seconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import DataError
from ..se3 import as_transforms, so3_log

Array = NDArray[np.float64]

__all__ = ["INTERPOLATIONS", "PoseInterpolator", "TimedPoses", "angular_speed"]

#: Translation interpolation methods (rotation is always SLERP).
INTERPOLATIONS = ("cubic", "linear")

#: Default largest tolerated spacing of robot samples, as a multiple of their median spacing.
GAP_FACTOR = 5.0


@dataclass(frozen=True)
class TimedPoses:
    """A stream of time-stamped poses.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times, seconds on the stream's own clock, strictly increasing.
    T : ndarray, shape (N, 4, 4)
        The poses (``T_base_ee`` for a robot stream, ``T_cam_target`` for a camera / tracker stream), metres.
    name : str
        Where the stream came from, for messages (``"robot.csv"``, ``"bag.db3 topic /tf base->tool0"``).
    sources : tuple of str
        Per sample, its origin (``"robot.csv:12"``, ``"bag topic /pose #7"``); empty when not known.
    """

    t: Array
    T: Array
    name: str = "stream"
    sources: tuple[str, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64).ravel()
        T = as_transforms(self.T, f"{self.name} poses")
        if t.shape[0] != T.shape[0]:
            raise DataError(f"{self.name}: {t.shape[0]} timestamps but {T.shape[0]} poses")
        if not np.all(np.isfinite(t)):
            k = int(np.flatnonzero(~np.isfinite(t))[0])
            raise DataError(f"{self.name}: timestamp of sample {k}{self._at(k)} is not a finite number")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise DataError(f"{self.name}: timestamps must increase strictly; sample {k}{self._at(k)} at "
                            f"{t[k]:.6f} s is not after the previous one at {t[k - 1]:.6f} s")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "T", T)

    def _at(self, k: int) -> str:
        return f" ({self.sources[k]})" if k < len(self.sources) else ""

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def rate_hz(self) -> float:
        """The median sampling rate, Hz."""
        return float(1.0 / np.median(np.diff(self.t))) if len(self) > 1 else float("nan")

    def subset(self, idx: ArrayLike) -> TimedPoses:
        """The samples ``idx`` (indices or a mask), in order."""
        k = np.arange(len(self))[np.asarray(idx)]
        src = tuple(self.sources[i] for i in k) if self.sources else ()
        return TimedPoses(self.t[k], self.T[k], self.name, src)


def angular_speed(t: ArrayLike, R: ArrayLike) -> tuple[Array, Array]:
    """Angular speed magnitude between consecutive rotations, and the midpoint times.

    Parameters
    ----------
    t : array_like, shape (N,)
        Seconds, increasing.
    R : array_like, shape (N, 3, 3)
        Rotations (any frames: the magnitude is the same in the moving and the fixed frame).

    Returns
    -------
    t_mid : ndarray, shape (N-1,)
        Midpoints of consecutive samples, seconds.
    speed : ndarray, shape (N-1,)
        ``|log(R_k^T R_{k+1})| / (t_{k+1} - t_k)``, rad/s.
    """
    t = np.asarray(t, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    ang = np.linalg.norm(so3_log(np.einsum("nji,njk->nik", R[:-1], R[1:])), axis=1)
    return 0.5 * (t[1:] + t[:-1]), ang / np.diff(t)


class PoseInterpolator:
    """Interpolation of a pose stream at arbitrary times, refusing gaps.

    Parameters
    ----------
    stream : TimedPoses
        At least 2 samples.
    method : {"cubic", "linear"}
        Translation interpolation (a not-a-knot cubic spline, or linear); rotation is SLERP.
    max_gap_s : float, optional
        Largest spacing of consecutive samples that may be interpolated across, seconds; default
        ``GAP_FACTOR`` times the median spacing.
    """

    def __init__(self, stream: TimedPoses, method: str = "cubic", max_gap_s: float | None = None) -> None:
        from scipy.interpolate import CubicSpline
        from scipy.spatial.transform import Rotation, Slerp

        if method not in INTERPOLATIONS:
            raise DataError(f"interpolation: expected one of {', '.join(INTERPOLATIONS)}, got {method!r}")
        if len(stream) < 2:
            raise DataError(f"{stream.name}: need at least 2 samples to interpolate, got {len(stream)}")
        self.stream = stream
        self.method = method
        dt = np.diff(stream.t)
        self.max_gap_s = float(GAP_FACTOR * np.median(dt) if max_gap_s is None else max_gap_s)
        self._gaps = np.flatnonzero(dt > self.max_gap_s)
        self._slerp = Slerp(stream.t, Rotation.from_matrix(stream.T[:, :3, :3]))
        p = stream.T[:, :3, 3]
        self._spline = CubicSpline(stream.t, p, axis=0) if method == "cubic" and len(stream) >= 4 else None

    @property
    def gaps(self) -> list[tuple[float, float]]:
        """The gaps of the stream: (start, end) seconds of each spacing above ``max_gap_s``."""
        t = self.stream.t
        return [(float(t[k]), float(t[k + 1])) for k in self._gaps]

    def check(self, tq: ArrayLike) -> list[str]:
        """Per query time, why it cannot be interpolated (empty string: it can).

        The reasons name the stream and the gap: ``"before the start of robot.csv (12.000 s)"``,
        ``"in a gap of robot.csv: no sample from 14.210 to 14.530 s (0.320 s > max_gap_s 0.050 s)"``.
        """
        tq = np.atleast_1d(np.asarray(tq, dtype=np.float64))
        t = self.stream.t
        name = self.stream.name
        out = [""] * tq.size
        k = np.searchsorted(t, tq, side="right") - 1
        for i in np.flatnonzero((tq < t[0]) | (tq > t[-1]) | ~np.isfinite(tq)):
            out[i] = (f"before the start of {name} ({t[0]:.3f} s)" if tq[i] < t[0]
                      else f"after the end of {name} ({t[-1]:.3f} s)")
        inside = (tq >= t[0]) & (tq < t[-1])
        in_gap = np.zeros(tq.size, dtype=bool)
        in_gap[inside] = np.isin(k[inside], self._gaps)
        for i in np.flatnonzero(in_gap):
            a, b = t[k[i]], t[k[i] + 1]
            out[i] = (f"in a gap of {name}: no sample from {a:.3f} to {b:.3f} s ({b - a:.3f} s > max_gap_s "
                      f"{self.max_gap_s:.3f} s)")
        return out

    def ok(self, tq: ArrayLike) -> NDArray[np.bool_]:
        """Mask of the query times that can be interpolated (inside the stream, not in a gap)."""
        tq = np.atleast_1d(np.asarray(tq, dtype=np.float64))
        t = self.stream.t
        k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        return (tq >= t[0]) & (tq <= t[-1]) & ~np.isin(k, self._gaps)

    def __call__(self, tq: ArrayLike) -> Array:
        """The interpolated poses at ``tq`` (M,) seconds -> (M, 4, 4).

        Raises
        ------
        DataError
            A query time outside the stream or in a gap (the first one is named, with the gap).
        """
        tq = np.atleast_1d(np.asarray(tq, dtype=np.float64))
        good = self.ok(tq)
        if not good.all():
            i = int(np.flatnonzero(~good)[0])
            raise DataError(f"cannot interpolate {self.stream.name} at {tq[i]:.6f} s: {self.check(tq[i:i + 1])[0]}")
        return self.poses(tq)

    def poses(self, tq: ArrayLike) -> Array:
        """As ``__call__`` without the checks (times outside the stream are clamped to its ends)."""
        t = self.stream.t
        tq = np.clip(np.atleast_1d(np.asarray(tq, dtype=np.float64)), t[0], t[-1])
        out = np.zeros((tq.size, 4, 4))
        out[:, :3, :3] = self._slerp(tq).as_matrix()
        if self._spline is not None:
            out[:, :3, 3] = self._spline(tq)
        else:
            p = self.stream.T[:, :3, 3]
            out[:, :3, 3] = np.stack([np.interp(tq, t, p[:, j]) for j in range(3)], axis=1)
        out[:, 3, 3] = 1.0
        return out

    def velocity(self, tq: ArrayLike, h: float | None = None) -> tuple[Array, Array]:
        """Spatial angular velocity (rad/s, base frame) and linear velocity (m/s) at ``tq`` by central differences
        of the interpolant over ``h`` seconds (default: one sample spacing), shapes (M, 3) each."""
        tq = np.atleast_1d(np.asarray(tq, dtype=np.float64))
        h = float(np.median(np.diff(self.stream.t))) if h is None else h
        a, b = self.poses(tq - h / 2), self.poses(tq + h / 2)
        w = so3_log(np.einsum("nij,nkj->nik", b[:, :3, :3], a[:, :3, :3])) / h
        return w, (b[:, :3, 3] - a[:, :3, 3]) / h
