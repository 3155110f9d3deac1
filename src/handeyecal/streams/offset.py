"""The offset between the robot's and the camera's clocks.

Convention: an image stamped ``t`` on the camera's clock was taken when the robot's clock read ``t + dt``; ``dt``
(seconds) is *the offset*, and the robot pose of that image is the robot stream interpolated at ``t + dt``.

- :func:`coarse_offset` needs no hand-eye transform: the angular speed magnitude of the flange equals that of the
  camera relative to the target in both setups (the rotations differ by fixed conjugations), so the two speed
  signals, resampled on a common grid, correlate best at the offset. The lag of the peak is refined below the grid
  step by a least-squares parabola over the samples within half a camera period of it.
- :func:`refine_offset` is the maximum-likelihood estimate: the offset is a parameter together with X and Y, the
  robot pose interpolated at ``t_i + dt`` in ``A_i(t_i + dt) X = Y B_i`` (its derivative through the robot
  stream's velocity, by central differences of the interpolant); residuals whitened by rotation and translation
  noise scales estimated from the data, a Huber weight on each image's whitened residual norm, each image weighted
  by its motion-blur weight. Its uncertainty is from the Gauss-Newton normal matrix at the solution.
  With ``rotation_only=True`` (a camera stream known only up to scale: monocular SfM / visual odometry, possibly
  with a slowly drifting scale) the residual is the rotation part alone, ``R_A(t_i + dt) R_X = R_Y R_B_i``, with
  the unknowns ``R_X``, ``R_Y`` and ``dt``: it does not involve the camera's translations, so it is exactly
  invariant to any (even time-varying) scale of them. It gives up the offset information in the translations
  (the rotations carry most of it: the coarse stage uses them alone); the scale itself is estimated afterwards,
  on the paired keyframes, by :func:`handeyecal.calibrate_poses` (``camera_scale=``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import DegenerateDataError
from ..formulation import absolute_form
from ..se3 import invert, se3_exp, so3_log
from .interpolate import PoseInterpolator, TimedPoses

Array = NDArray[np.float64]

__all__ = ["CoarseOffset", "FineOffset", "coarse_offset", "refine_offset"]

#: Images in the fine adjustment at most (evenly spread over time beyond): its cost stays bounded for long
#: streams while the offset's precision, set by the span and the motion, hardly changes.
MAX_FINE_IMAGES = 4000
#: Huber threshold on an image's whitened 6-vector residual norm.
HUBER_C = 3.5

#: The correlation curve is computed on a grid this many times ``step_s`` over the whole range, then at ``step_s``
#: around its peak.
COARSE_FACTOR = 5

#: Largest offset searched by default, seconds.
MAX_OFFSET_S = 1.0


@dataclass(frozen=True)
class CoarseOffset:
    """The cross-correlation estimate of the clock offset.

    Attributes
    ----------
    offset_s : float
        The lag of the correlation peak, seconds (robot clock minus camera clock).
    lags_s, correlation : ndarray, shape (L,)
        The correlation curve (Pearson correlation of the two angular-speed signals) against the lag, seconds.
    peak_correlation : float
        The curve's value at the peak.
    runner_up_s, runner_up_correlation : float
        The highest local maximum further than ``separation_s`` from the peak (NaN when there is none): how close
        the choice of the peak was.
    separation_s : float
        The half width of the peak, seconds (where the curve falls to half of its peak above its median).
    n_camera : int
        Camera speed samples used.
    """

    offset_s: float
    lags_s: Array = field(repr=False)
    correlation: Array = field(repr=False)
    peak_correlation: float
    runner_up_s: float
    runner_up_correlation: float
    separation_s: float
    n_camera: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: milliseconds, and the curve (decimated to at most 801 points)."""
        step = max(1, int(np.ceil(self.lags_s.size / 801)))
        return {
            "offset_ms": 1e3 * self.offset_s,
            "peak_correlation": self.peak_correlation,
            "runner_up_ms": None if not np.isfinite(self.runner_up_s) else 1e3 * self.runner_up_s,
            "runner_up_correlation": None if not np.isfinite(self.runner_up_correlation)
            else self.runner_up_correlation,
            "peak_half_width_ms": 1e3 * self.separation_s,
            "n_camera_samples": self.n_camera,
            "curve_lags_ms": (1e3 * self.lags_s[::step]).tolist(),
            "curve_correlation": self.correlation[::step].tolist(),
        }


#: Baseline of the camera's angular speed, seconds: the rotation between frames this far apart (0.2 s halved the
#: median coarse error against consecutive frames on simulated 30 Hz streams: 3.3 ms against 7.4 ms, 30 runs).
BASELINE_S = 0.2

def _small_log(R: Array) -> Array:
    """Rotation vectors of rotations (N, 3, 3) below pi (the residual rotations): ``theta / (2 sin theta) vee(R -
    R^T)``, its limit 1/2 at 0; a few times faster than going through quaternions."""
    c = np.clip((np.einsum("nii->n", R) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    s = np.sin(th)
    f = np.where(th < 1e-6, 0.5 + th * th / 12.0, th / (2.0 * np.maximum(s, 1e-300)))
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    return f[:, None] * v


def _soft_clip(x: Array, c: float) -> Array:
    """``c tanh(x / c)``: identity for small values, bounded by c (a smooth clip of outlier spikes)."""
    return c * np.tanh(x / c)


def coarse_offset(robot: TimedPoses | PoseInterpolator, camera: TimedPoses, max_offset_s: float = MAX_OFFSET_S,
                  step_s: float = 1e-3) -> CoarseOffset:
    """Cross-correlation of angular speed magnitudes: the clock offset without the hand-eye transform.

    Parameters
    ----------
    robot : TimedPoses or PoseInterpolator
        The flange poses ``T_base_ee`` on the robot's clock.
    camera : TimedPoses
        The target poses ``T_cam_target`` on the camera's clock (any rate): speeds are taken between samples k
        frames apart (``BASELINE_S``), skipping spans that hold a dropped frame; the robot's speed is taken over
        the same span (the same box filter).
    max_offset_s : float
        The search range, ``[-max_offset_s, max_offset_s]`` seconds.
    step_s : float
        The lag grid step near the peak, seconds (the curve over the whole range has ``COARSE_FACTOR`` times that
        step; the peak is refined below ``step_s``).

    Returns
    -------
    CoarseOffset

    Raises
    ------
    DegenerateDataError
        Fewer than 10 camera speed samples overlap the robot stream at some lag, or the robot does not rotate.
    """
    interp = robot if isinstance(robot, PoseInterpolator) else PoseInterpolator(robot, "linear")
    frame = float(np.median(np.diff(camera.t)))
    k = max(1, int(round(BASELINE_S / frame)))
    period = k * frame  # speeds over k frames: the rotation noise's share falls as 1/k
    R = camera.T[:, :3, :3]
    span = camera.t[k:] - camera.t[:-k]
    keep = span <= period + 0.5 * frame
    ang = np.linalg.norm(so3_log(np.einsum("nji,njk->nik", R[:-k], R[k:])), axis=1)
    tm, sc = (0.5 * (camera.t[k:] + camera.t[:-k]))[keep], (ang / span)[keep]
    # the robot's speed over one camera period (the same box filter the camera's finite differences apply), on a
    # fine grid covering every lag
    t0, t1 = tm[0] - max_offset_s - period, tm[-1] + max_offset_s + period
    grid = np.arange(t0, t1 + step_s, step_s)
    Ra = interp.poses(grid - period / 2)[:, :3, :3]
    Rb = interp.poses(grid + period / 2)[:, :3, :3]
    sr = np.linalg.norm(so3_log(np.einsum("nji,njk->nik", Ra, Rb)), axis=1) / period
    okr = interp.ok(grid - period / 2) & interp.ok(grid + period / 2)
    if not np.any(sr[okr] > 1e-6):
        raise DegenerateDataError(f"{interp.stream.name}: the robot does not rotate; the clock offset cannot be "
                                  "found from the angular speed", quantity="robot_angular_speed", value=0.0)
    c = 2.0 * float(np.percentile(sr[okr], 99))  # physical speeds pass, outlier spikes are bounded
    sc = _soft_clip(sc, c)
    coarse_step = COARSE_FACTOR * step_s
    n_lag = int(round(max_offset_s / coarse_step))
    lags = np.arange(-n_lag, n_lag + 1) * coarse_step
    # robot speed at camera sample m shifted by lag L: linear interpolation on the grid, chunked over lags
    pos = (tm - t0) / step_s
    n_min = 10

    def correlation(lags: Array) -> Array:
        corr = np.full(lags.size, np.nan)
        for a in range(0, lags.size, 64):
            corr[a:a + 64] = _corr_chunk(lags[a:a + 64, None])
        return corr

    def _corr_chunk(L: Array) -> Array:
        p = pos[None, :] + L / step_s
        i = np.clip(np.floor(p).astype(np.intp), 0, grid.size - 2)
        f = p - i
        v = sr[i] * (1 - f) + sr[i + 1] * f
        w = (okr[i] & okr[i + 1]).astype(np.float64)
        nw = w.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mx = (w * v).sum(1) / nw
            my = (w * sc).sum(1) / nw
            dx, dy = v - mx[:, None], sc[None, :] - my[:, None]
            cxy = (w * dx * dy).sum(1)
            r = cxy / np.sqrt((w * dx * dx).sum(1) * (w * dy * dy).sum(1))
        r[nw < n_min] = np.nan
        return r

    corr = correlation(lags)
    if not np.any(np.isfinite(corr)):
        raise DegenerateDataError(f"{camera.name}: fewer than {n_min} camera samples overlap {interp.stream.name} "
                                  f"at any offset within +-{max_offset_s} s", quantity="overlap", value=0.0)
    cz = np.where(np.isfinite(corr), corr, -np.inf)
    k = int(np.argmax(cz))
    # the peak on the fine grid (step_s) within two coarse steps, then a least-squares parabola over half a camera
    # period either side of the best fine lag
    h = max(1, int(round(0.5 * period / step_s)))
    reach = 2 * COARSE_FACTOR + h
    fl = lags[k] + np.arange(-reach, reach + 1) * step_s
    fc = correlation(fl)
    fz = np.where(np.isfinite(fc), fc, -np.inf)
    kf = int(np.argmax(fz))
    sel = np.arange(max(0, kf - h), min(fl.size, kf + h + 1))
    sel = sel[np.isfinite(fc[sel])]
    peak = fl[kf]
    if sel.size >= 3:
        a2, a1, _ = np.polyfit(fl[sel] - fl[kf], fc[sel], 2)
        if a2 < 0:
            peak = fl[kf] + float(np.clip(-a1 / (2 * a2), -h * step_s, h * step_s))
    base = float(np.nanmedian(corr))
    half = base + 0.5 * (corr[k] - base)
    left = k
    while left > 0 and np.isfinite(corr[left - 1]) and corr[left - 1] > half:
        left -= 1
    right = k
    while right < lags.size - 1 and np.isfinite(corr[right + 1]) and corr[right + 1] > half:
        right += 1
    sep = max(lags[k] - lags[left], lags[right] - lags[k], coarse_step)
    # the runner-up: the best local maximum outside the peak
    interior = np.zeros(lags.size, dtype=bool)
    interior[1:-1] = (cz[1:-1] >= cz[:-2]) & (cz[1:-1] >= cz[2:])
    far = interior & (np.abs(lags - lags[k]) > 2 * sep) & np.isfinite(corr)
    if far.any():
        j = int(np.flatnonzero(far)[np.argmax(corr[far])])
        ru, ruc = float(lags[j]), float(corr[j])
    else:
        ru, ruc = float("nan"), float("nan")
    return CoarseOffset(float(peak), lags, corr, float(max(fc[kf], corr[k])), ru, ruc, float(sep), int(tm.size))


@dataclass(frozen=True)
class FineOffset:
    """The maximum-likelihood clock offset, with X and Y.

    Attributes
    ----------
    offset_s, sigma_s : float
        The offset (robot clock minus camera clock) and its standard deviation, seconds.
    X, Y : ndarray, shape (4, 4)
        The hand-eye transform and the other unknown of the setup at the solution (``docs/conventions.md``).
    sigma_rotation_deg, sigma_translation_mm : float
        The estimated residual noise scales (robot and camera together, per component); the translation's NaN
        for a rotation-only adjustment (``None`` in :meth:`to_dict`).
    n_used : int
        Images in the adjustment.
    start_s : float
        The offset the adjustment started from.
    converged : bool
    rotation_only : bool
        Whether the adjustment fitted the rotations alone (a camera stream up to scale).
    cov : ndarray, shape (13, 13)
        The joint covariance of ``(xi_X, xi_Y, dt)`` at the solution (left tangents ``exp(xi) X``, rotation first,
        rad, m; s), the inverse of the Gauss-Newton normal matrix; for a rotation-only adjustment the translation
        rows and columns (not parameters of it) are zero.
    """

    offset_s: float
    sigma_s: float
    X: Array = field(repr=False)
    Y: Array = field(repr=False)
    sigma_rotation_deg: float
    sigma_translation_mm: float
    n_used: int
    start_s: float
    converged: bool
    rotation_only: bool = False
    cov: Array = field(default_factory=lambda: np.zeros((13, 13)), repr=False)

    @property
    def dt_regression(self) -> Array:
        """``K = -cov[xi, dt] / var(dt)``, (12,): the change of the adjustment's ``(xi_X, xi_Y)`` per second of
        offset at fixed data (``H_xixi^-1 H_xi,dt``), the term the offset's error couples into X and Y with."""
        v = float(self.cov[12, 12])
        return -self.cov[:12, 12] / v if v > 0 else np.zeros(12)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, milliseconds."""
        return {"offset_ms": 1e3 * self.offset_s, "sigma_ms": 1e3 * self.sigma_s, "start_ms": 1e3 * self.start_s,
                "sigma_rotation_deg": self.sigma_rotation_deg,
                "sigma_translation_mm": self.sigma_translation_mm if np.isfinite(self.sigma_translation_mm) else None,
                "n_used": self.n_used, "converged": self.converged,
                "rotation_only": self.rotation_only}


def refine_offset(
    interp: PoseInterpolator,
    t_camera: ArrayLike,
    T_cam_target: ArrayLike,
    setup: str,
    X0: ArrayLike,
    Y0: ArrayLike,
    dt0: float,
    weights: ArrayLike | None = None,
    *,
    rotation_only: bool = False,
    max_iter: int = 30,
) -> FineOffset:
    """Maximum-likelihood clock offset with X and Y: ``A_i(t_i + dt) X = Y B_i`` over the images.

    Parameters
    ----------
    interp : PoseInterpolator
        The robot stream (``T_base_ee``, robot clock).
    t_camera : array_like, shape (N,)
        The images' camera-clock times, seconds; they must be interpolable at ``t + dt0`` (use
        :meth:`PoseInterpolator.ok` with a margin).
    T_cam_target : array_like, shape (N, 4, 4)
        The target poses, metres.
    setup : {"eye_in_hand", "eye_to_hand"}
    X0, Y0 : array_like, shape (4, 4)
        Start values (a closed form on the coarsely paired images).
    dt0 : float
        Start offset, seconds (the coarse estimate).
    weights : array_like, shape (N,), optional
        Per-image weights in (0, 1] (the motion-blur weights): image i's residual is whitened by ``sigma /
        sqrt(w_i)``.
    rotation_only : bool
        Fit the rotations alone (the unknowns ``R_X``, ``R_Y``, ``dt``; the translations of X and Y stay those of
        ``X0``, ``Y0``): for target poses whose translations are known only up to a (possibly drifting) scale.
        ``sigma_translation_mm`` is then NaN.
    max_iter : int
        Gauss-Newton iterations at most (the noise scales, the residuals' normalised median absolute deviations,
        are re-estimated after each).

    Returns
    -------
    FineOffset

    Raises
    ------
    DegenerateDataError
        Fewer than 4 images.
    """
    t = np.asarray(t_camera, dtype=np.float64)
    C = np.asarray(T_cam_target, dtype=np.float64)
    n = t.size
    if n < 4:
        raise DegenerateDataError(f"need at least 4 images to refine the clock offset, got {n}", quantity="n_images",
                                  value=float(n))
    w = np.ones(n) if weights is None else np.clip(np.asarray(weights, dtype=np.float64), 1e-6, 1.0)
    if n > MAX_FINE_IMAGES:  # evenly over time: the offset's information grows with the span, not the density
        keep = np.unique(np.linspace(0, n - 1, MAX_FINE_IMAGES).round().astype(np.intp))
        t, C, w, n = t[keep], C[keep], w[keep], keep.size
    X0 = np.asarray(X0, dtype=np.float64)
    Y0 = np.asarray(Y0, dtype=np.float64)

    def flange(dt: float) -> Array:
        return absolute_form(setup, interp.poses(t + dt), C)[0]

    def resid(p: Array, A: Array) -> Array:
        """(rotation vector, translation) of the discrepancy ``D_i = inv(Y B_i) A_i X``, a camera-frame transform
        (as :func:`handeyecal.formulation.view_residuals`), (N, 6)."""
        X = se3_exp(p[:6]) @ X0
        Y = se3_exp(p[6:12]) @ Y0
        D = C @ invert(Y)[None] @ A @ X[None]  # inv(B_i) = T_cam_target_i
        return np.concatenate([_small_log(D[:, :3, :3]), D[:, :3, 3]], axis=1)

    # Gauss-Newton on whitened residuals, image weights w_i times a Huber weight on each image's whitened
    # residual norm (continuous in the residual: no image is cut), the noise scales re-estimated each iteration;
    # rotation only: the rotation rows and the rotation parameters of X and Y (and dt)
    act = np.array([0, 1, 2, 6, 7, 8, 12]) if rotation_only else np.arange(13)
    rows = 3 if rotation_only else 6
    na = act.size

    def res(p: Array, A: Array) -> Array:
        return resid(p, A)[:, :rows]

    p = np.zeros(13)
    A = flange(dt0)
    r = res(p, A)
    sw = np.sqrt(w)[:, None]

    def scales(r: Array) -> Array:  # the sharp-image noise: residuals times the square roots of the blur weights
        rw = r * sw
        sr = [max(1.4826 * float(np.median(np.abs(rw[:, :3]))), 1e-7)] * 3
        st = [] if rotation_only else [max(1.4826 * float(np.median(np.abs(rw[:, 3:]))), 1e-7)] * 3
        return np.array(sr + st)

    s = scales(r)
    h = np.r_[np.full(12, 1e-7), 1e-6]
    converged = False
    lam = 1e-6
    JtWJ = np.eye(na)
    for _ in range(max_iter):
        z = r / s
        u = np.linalg.norm(z, axis=1)
        wi = w * np.minimum(1.0, HUBER_C / np.maximum(u, 1e-12))
        J = np.empty((n, rows, na))
        for c, j in enumerate(act):
            dp = np.zeros(13)
            dp[j] = h[j]
            if j < 12:
                J[:, :, c] = (res(p + dp, A) - r) / h[j] / s
            else:
                J[:, :, c] = (res(p + dp / 2, flange(dt0 + p[12] + h[j] / 2))
                              - res(p - dp / 2, flange(dt0 + p[12] - h[j] / 2))) / h[j] / s
        Jw = J * np.sqrt(wi)[:, None, None]
        zw = z * np.sqrt(wi)[:, None]
        JtWJ = np.einsum("nki,nkj->ij", Jw, Jw)
        g = np.einsum("nki,nk->i", Jw, zw)
        cost = float(np.sum(zw * zw))
        while True:
            step = np.zeros(13)
            step[act] = -np.linalg.solve(JtWJ + lam * np.diag(np.diag(JtWJ)), g)
            A_new = flange(dt0 + p[12] + step[12])
            r_new = res(p + step, A_new)
            zn = r_new / s * np.sqrt(wi)[:, None]
            if float(np.sum(zn * zn)) <= cost or lam > 1e6:
                break
            lam *= 10
        lam = max(lam / 10, 1e-9)
        p, A, r = p + step, A_new, r_new
        s_new = scales(r)
        small = abs(step[12]) < 1e-7 and np.abs(step[:12]).max() < 1e-8
        stable = np.allclose(s_new, s, rtol=1e-3)
        s = s_new
        if small and stable:
            converged = True
            break
    cov = np.zeros((13, 13))
    try:
        cov[np.ix_(act, act)] = np.linalg.inv(JtWJ)
        sig = float(np.sqrt(max(cov[12, 12], 0.0)))
    except np.linalg.LinAlgError:
        sig = float("inf")
    X = se3_exp(p[:6]) @ X0
    Y = se3_exp(p[6:12]) @ Y0
    s_rot, s_tr = s[0], (float("nan") if rotation_only else s[3])
    return FineOffset(float(dt0 + p[12]), sig, X, Y, float(np.rad2deg(s_rot)), 1e3 * s_tr, n, float(dt0), converged,
                      rotation_only, cov)
