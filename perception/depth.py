"""Depth refinement of an object's region, and alignment of monocular predictions to the sensor.

Protocol (every backend in :data:`DEPTH`)::

    refine(frame, mask, config) -> (H, W) float32 z-depth in metres, 0 = none

The result holds the refined depth **inside the mask only; every pixel outside it is 0** (the
stages after this one use the object's region, and a zero outside keeps the background from
leaking into them).

Backends
--------
- ``sensor``: the raw depth inside the mask.
- ``filtered`` (default): in this order, on the mask's bounding box:
  1. *flying pixels* — depths that differ from the median of the valid mask pixels in their
     ``window_px`` window by more than ``flying_threshold`` x depth while fewer than
     ``min_agree`` of those pixels lie as close to them, or with fewer than ``min_support`` valid
     neighbours there, are dropped (at depth edges a sensor reports depths between the object
     and what lies behind it);
  2. *holes* — connected regions of the mask without depth of at most ``hole_max_px`` pixels
     are filled from their valid neighbours in the mask, ring by ring (larger ones stay 0);
  3. *edge-preserving smoothing* — a bilateral filter (``smooth_px``, ``smooth_sigma_px``,
     ``smooth_sigma_depth``) over the mask, with the outside set to 0 so that nothing across the
     mask's edge or a depth step weighs in.

- ``depth_anything_v2`` (optional, the ``models`` extra): Depth Anything v2 on the image, aligned
  to the sensor over the mask as below (:mod:`perception.depth_anything`).

Alignment (for monocular predictions, e.g. Depth Anything v2)
-------------------------------------------------------------
- :func:`align_median_ratio` — metric predictions: one scale, the median over the mask of
  ``sensor / prediction`` at pixels where both are valid (the paper's median scale alignment).
- :func:`align_scale_shift_inverse` — relative, disparity-like predictions: scale and shift in
  inverse depth, ``1 / z = s * pred + t``, by iteratively reweighted least squares (Tukey).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from perception.depth_anything import DepthAnythingConfig, refine as refine_depth_anything  # optional: no torch at import
from perception.params import spec as _spec


@dataclass(frozen=True)
class FilteredDepthConfig:
    """Parameters of the ``filtered`` backend."""

    window_px: int = field(default=5, metadata=_spec("px", 3, 15, "odd window of the flying-pixel median"))
    flying_threshold: float = field(default=0.005, metadata=_spec("m at 1 m", 0.0005, 0.5, "drop depths this far from the local median (scales with depth)"))
    min_support: int = field(default=6, metadata=_spec("px", 1, 225, "valid mask pixels a depth needs in its window"))
    min_agree: int = field(default=6, metadata=_spec("px", 1, 225, "window pixels (itself included) within the threshold that keep a depth off the median"))
    hole_max_px: int = field(default=50, metadata=_spec("px", 0, None, "largest hole filled from its neighbours"))
    smooth_px: int = field(default=5, metadata=_spec("px", 0, 15, "bilateral filter diameter (0: no smoothing)"))
    smooth_sigma_px: float = field(default=2.0, metadata=_spec("px", 0.1, 20.0, "bilateral spatial sigma"))
    smooth_sigma_depth: float = field(default=0.006, metadata=_spec("m", 0.0001, 0.1, "bilateral range sigma: depth differences well above it do not mix"))


@dataclass(frozen=True)
class AlignmentConfig:
    """Parameters of the monocular alignment."""

    min_pixels: int = field(default=50, metadata=_spec("px", 3, None, "valid pixels the mask needs to align"))
    iterations: int = field(default=5, metadata=_spec("", 1, 100, "reweighting iterations of the scale-and-shift fit"))


@dataclass(frozen=True)
class DepthConfig:
    """The depth stage's section."""

    backend: Literal["sensor", "filtered", "depth_anything_v2"] = field(default="filtered", metadata=_spec(
        doc="sensor: raw depth; filtered: flying pixels removed, small holes filled, smoothed; "
            "depth_anything_v2: the paper's monocular depth aligned to the sensor (needs the models extra and weights)"))
    filtered: FilteredDepthConfig = FilteredDepthConfig()
    alignment: AlignmentConfig = AlignmentConfig()
    depth_anything_v2: DepthAnythingConfig = DepthAnythingConfig()


BOUNDARY_OFFSET_PX = 0.75  # a window whose valid pixels' centroid is this far off-centre is one-sided


def _check(frame, mask) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(frame.depth, np.float32)
    mask = np.asarray(mask)
    if mask.shape != depth.shape:
        raise ValueError(f"depth refinement: mask {mask.shape} does not match the depth {depth.shape}")
    return depth, mask.astype(bool)


def refine_sensor(frame, mask: np.ndarray, config=None) -> np.ndarray:
    """The raw sensor depth inside ``mask`` (H, W) bool, 0 outside; (H, W) float32, m."""
    depth, mask = _check(frame, mask)
    return np.where(mask, depth, np.float32(0.0))


def _filtered_config(config) -> FilteredDepthConfig:
    if config is None:
        return FilteredDepthConfig()
    if isinstance(config, FilteredDepthConfig):
        return config
    sub = getattr(config, "filtered", None)
    if isinstance(sub, FilteredDepthConfig):
        return sub
    raise TypeError(f"filtered depth needs a FilteredDepthConfig or a section with .filtered, got {config!r}")


def _windows(d: np.ndarray, ok: np.ndarray, k: int) -> np.ndarray:
    """(h, w, k*k) float32 view of each pixel's k x k window, invalid (not ``ok``) as +inf."""
    r = k // 2
    vals = np.pad(np.where(ok, d, np.inf).astype(np.float32), r, constant_values=np.inf)
    return np.lib.stride_tricks.sliding_window_view(vals, (k, k)).reshape(d.shape + (k * k,))


def _lower_median(win: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower median of each window's finite values (an actual sample, never a value between two
    surfaces at a step), 0 where none; and their count."""
    srt = np.sort(win, axis=-1)
    count = np.isfinite(srt).sum(-1)
    med = np.take_along_axis(srt, np.maximum((count - 1) // 2, 0)[..., None], -1)[..., 0]
    return np.where(count > 0, med, 0.0).astype(np.float32), count


def _local_plane(d: np.ndarray, w: np.ndarray, k: int, where: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted least-squares plane ``z = a + b du + c dv`` over each k x k window, at its centre.

    d : (h, w) float depth; w : (h, w) weights (0 = not used); where : (h, w) bool, the pixels
    to solve at (all by default).
    Returns (fit a at ``where``, else 0; its RMS residual there (inf elsewhere); the weight sum;
    the offset (px) of the window's weighted centroid from its centre: large on the mask's
    boundary, where a mean would be biased). Under-determined windows (fewer than 3 points or
    collinear) get the weighted mean.
    """
    r = k // 2
    du, dv = np.meshgrid(np.arange(-r, r + 1, dtype=np.float32), np.arange(-r, r + 1, dtype=np.float32))
    w = w.astype(np.float32)
    wz = w * d.astype(np.float32)

    def corr(img, ker):
        return cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_CONSTANT)

    one = np.ones((k, k), np.float32)
    S0, Su, Sv = corr(w, one), corr(w, du), corr(w, dv)
    offset = np.hypot(Su, Sv) / np.maximum(S0, 1e-6)
    fit = np.zeros(d.shape, np.float32)
    rms = np.full(d.shape, np.inf, np.float32)
    sel = (S0 > 0) if where is None else (where & (S0 > 0))
    if not sel.any():
        return fit, rms, S0, offset
    g = lambda img: img[sel].astype(np.float64)  # noqa: E731
    n, a, b = g(S0), g(Su), g(Sv)
    aa, ab, bb = g(corr(w, du * du)), g(corr(w, du * dv)), g(corr(w, dv * dv))
    z, az, bz, zz = g(corr(wz, one)), g(corr(wz, du)), g(corr(wz, dv)), g(corr(wz * d, one))
    # Cramer's rule for [[n, a, b], [a, aa, ab], [b, ab, bb]] x = [z, az, bz]
    c00, c01, c02 = aa * bb - ab * ab, a * bb - ab * b, a * ab - aa * b
    det = n * c00 - a * c01 + b * c02
    good = (n >= 3) & (np.abs(det) > 1e-3 * n ** 3)
    det = np.where(good, det, 1.0)
    x0 = (z * c00 - a * (az * bb - ab * bz) + b * (az * ab - aa * bz)) / det
    x1 = (n * (az * bb - ab * bz) - z * c01 + b * (a * bz - az * b)) / det
    x2 = (n * (aa * bz - ab * az) - a * (a * bz - az * b) + z * c02) / det
    mean = z / n
    fit[sel] = np.where(good, x0, mean)
    sse = np.where(good, zz - (x0 * z + x1 * az + x2 * bz), zz - mean * z)
    rms[sel] = np.sqrt(np.maximum(sse, 0.0) / n)
    return fit, rms, S0, offset


def refine_filtered(frame, mask: np.ndarray, config=None) -> np.ndarray:
    """Flying pixels removed, small holes filled, edge-preserving smoothing, inside ``mask``.

    A depth is a flying pixel when it is farther than ``flying_threshold`` x depth from the
    (lower) median of its window *and* fewer than ``min_agree`` window pixels lie that close to it
    (so each side of a step inside the mask keeps its own depths). Near the mask's boundary a
    window sees the object on one side only, where a median or a mean is biased on a slanted
    surface: there (weighted centroid of the window more than :data:`BOUNDARY_OFFSET_PX` from its
    centre) a local least-squares plane replaces them, where it fits (RMS residual below half the
    threshold).

    Parameters
    ----------
    frame : perception.frame.Frame (its ``depth``, (H, W) float32 m, 0 = none)
    mask : (H, W) bool, the object's pixels
    config : DepthConfig or FilteredDepthConfig (None: defaults)

    Returns
    -------
    (H, W) float32 z-depth, m; 0 outside the mask and where no depth could be given
    """
    cfg = _filtered_config(config)
    depth, mask = _check(frame, mask)
    out = np.zeros_like(depth)
    if not mask.any():
        return out
    k = cfg.window_px | 1
    pad = k + int(np.ceil(np.sqrt(max(cfg.hole_max_px, 1)))) + cfg.smooth_px
    v, u = np.nonzero(mask)
    H, W = depth.shape
    box = np.s_[max(v.min() - pad, 0):min(v.max() + pad + 1, H), max(u.min() - pad, 0):min(u.max() + pad + 1, W)]
    d, m = depth[box].copy(), mask[box]
    ok = m & (d > 0)
    thr = np.float32(cfg.flying_threshold) * d

    # 1. flying pixels: far from the median (or the plane, at the boundary) and agreeing with few
    win = _windows(d, ok, k)
    med, count = _lower_median(win)
    agree = (np.abs(win - d[..., None]) <= thr[..., None]).sum(-1)
    _, _, _, offset = _local_plane(d, ok, k, where=np.zeros_like(ok))
    boundary = ok & (offset > BOUNDARY_OFFSET_PX)
    plane, rms, _, _ = _local_plane(d, ok, k, where=boundary)
    ref = np.where(boundary & (rms < 0.5 * thr), plane, med)
    fly = ok & (np.abs(d - ref) > thr) & (agree < cfg.min_agree)
    ok &= ~fly & (count >= cfg.min_support)
    d[~ok] = 0.0

    # 2. small holes, ring by ring: the local plane of the valid neighbours where it fits,
    #    else their lower median (never a depth between the two sides of a step)
    if cfg.hole_max_px > 0:
        n, cc, stats, _ = cv2.connectedComponentsWithStats((m & ~ok).view(np.uint8), connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] <= cfg.hole_max_px
        small[0] = False
        # not the mask's outermost pixels: there a fill would extrapolate a grazing surface
        todo = small[cc] & cv2.erode(m.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
        while todo.any():
            fit, rms, support, _ = _local_plane(d, ok, k, where=todo)
            ring = todo & (support >= 3)
            if not ring.any():
                break
            near, _ = _lower_median(_windows(d, ok, 3))
            ref = np.where(near > 0, near, fit)
            value = np.where((rms < 0.5 * cfg.flying_threshold * ref) & (fit > 0), fit, ref)
            ring &= value > 0
            if not ring.any():
                break
            d[ring] = value[ring]
            ok |= ring
            todo &= ~ring

    # 3. smoothing: bilateral inside (the outside, at 0, gets no weight), local plane at the boundary
    if cfg.smooth_px > 0:
        src = np.where(ok, d, 0.0).astype(np.float32)
        sm = cv2.bilateralFilter(src, cfg.smooth_px, cfg.smooth_sigma_depth, cfg.smooth_sigma_px)
        ks = cfg.smooth_px | 1
        _, _, _, offset = _local_plane(src, ok, ks, where=np.zeros_like(ok))
        edge = ok & (offset > BOUNDARY_OFFSET_PX)
        plane, rms, _, _ = _local_plane(src, ok, ks, where=edge)
        lim = cfg.flying_threshold * src
        edge &= (np.abs(plane - src) < lim) & (rms < 0.5 * lim)
        d = np.where(edge, plane, sm)
    out[box] = np.where(ok, d, 0.0)
    return out


DEPTH = {"sensor": refine_sensor, "filtered": refine_filtered, "depth_anything_v2": refine_depth_anything}


# --------------------------------------------------------------------------- alignment
def _alignment_pixels(pred: np.ndarray, sensor: np.ndarray, mask: np.ndarray, min_pixels: int,
                      what: str) -> np.ndarray:
    pred, sensor, mask = np.asarray(pred, float), np.asarray(sensor, float), np.asarray(mask, bool)
    if not (pred.shape == sensor.shape == mask.shape):
        raise ValueError(f"{what}: prediction {pred.shape}, sensor {sensor.shape} and mask {mask.shape} differ in shape")
    ok = mask & np.isfinite(pred) & np.isfinite(sensor) & (sensor > 0) & (pred > 0)
    n = int(ok.sum())
    if n < min_pixels:
        raise ValueError(f"{what}: only {n} mask pixels have both a valid sensor depth and a positive "
                         f"prediction (mask has {int(mask.sum())} pixels); need at least {min_pixels}")
    return ok


def align_median_ratio(pred: np.ndarray, sensor: np.ndarray, mask: np.ndarray,
                       min_pixels: int = AlignmentConfig.min_pixels) -> tuple[np.ndarray, float]:
    """Scale a metric depth prediction to the sensor: ``s = median(sensor / pred)`` over the mask.

    Parameters
    ----------
    pred : (H, W) float, predicted z-depth (any unit; > 0 where predicted)
    sensor : (H, W) float, sensor z-depth, m, 0 = none
    mask : (H, W) bool, the object's pixels
    min_pixels : pixels where both are valid needed inside the mask

    Returns
    -------
    aligned : (H, W) float32, ``s * pred`` (m) where pred > 0, else 0
    scale : float

    Raises
    ------
    ValueError when fewer than ``min_pixels`` mask pixels are valid in both.
    """
    ok = _alignment_pixels(pred, sensor, mask, min_pixels, "align_median_ratio")
    pred = np.asarray(pred, float)
    scale = float(np.median(np.asarray(sensor, float)[ok] / pred[ok]))
    aligned = np.where(np.isfinite(pred) & (pred > 0), scale * np.where(np.isfinite(pred), pred, 0.0), 0.0)
    return aligned.astype(np.float32), scale


def align_scale_shift_inverse(pred_disparity: np.ndarray, sensor: np.ndarray, mask: np.ndarray,
                              min_pixels: int = AlignmentConfig.min_pixels,
                              iterations: int = AlignmentConfig.iterations) -> tuple[np.ndarray, float, float]:
    """Fit ``1 / sensor = s * pred + t`` over the mask and turn the prediction into metric depth.

    A robust least-squares fit in inverse depth: ordinary least squares, then ``iterations``
    rounds reweighted by Tukey's biweight on the residuals (scale 4.685 x 1.4826 x their median
    absolute deviation), so that flying pixels and outliers of the prediction do not pull it.

    Parameters
    ----------
    pred_disparity : (H, W) float, a relative, disparity-like prediction (larger is nearer)
    sensor : (H, W) float, sensor z-depth, m, 0 = none
    mask : (H, W) bool
    min_pixels, iterations : see :class:`AlignmentConfig`

    Returns
    -------
    aligned : (H, W) float32, ``1 / (s * pred + t)`` (m) where that is positive and finite, else 0
    scale, shift : float, in 1/m per prediction unit and 1/m

    Raises
    ------
    ValueError when too few mask pixels are valid, or the prediction is constant over them.
    """
    pred = np.asarray(pred_disparity, float)
    sensor = np.asarray(sensor, float)
    mask = np.asarray(mask, bool)
    if not (pred.shape == sensor.shape == mask.shape):
        raise ValueError(f"align_scale_shift_inverse: prediction {pred.shape}, sensor {sensor.shape} and "
                         f"mask {mask.shape} differ in shape")
    ok = mask & np.isfinite(pred) & np.isfinite(sensor) & (sensor > 0)
    n = int(ok.sum())
    if n < min_pixels:
        raise ValueError(f"align_scale_shift_inverse: only {n} mask pixels have both a valid sensor depth and a "
                         f"finite prediction (mask has {int(mask.sum())} pixels); need at least {min_pixels}")
    x, y = pred[ok], 1.0 / sensor[ok]
    if np.ptp(x) <= 1e-12 * max(1.0, np.abs(x).max()):
        raise ValueError("align_scale_shift_inverse: the prediction is constant over the mask; "
                         "scale and shift cannot both be fitted")
    A = np.stack([x, np.ones_like(x)], 1)
    w = np.ones_like(x)
    for _ in range(iterations + 1):
        sw = np.sqrt(w)
        (s, t), *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
        r = y - (s * x + t)
        mad = 1.4826 * np.median(np.abs(r - np.median(r)))
        c = 4.685 * max(mad, 1e-12 * max(1.0, np.abs(y).max()))
        w = np.clip(1.0 - (r / c) ** 2, 0.0, None) ** 2
        if w.sum() < 3:
            w = np.ones_like(x)
            break
    inv = s * np.where(np.isfinite(pred), pred, 0.0) + t
    good = np.isfinite(pred) & (inv > 1e-9)
    aligned = np.zeros(pred.shape, float)
    aligned[good] = 1.0 / inv[good]
    return aligned.astype(np.float32), float(s), float(t)
