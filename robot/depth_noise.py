"""A consumer RGB-D camera's depth errors (structured light / active stereo, RealSense- or
Kinect-like), applied to a clean rendered z-depth image.

In order:
1. axial noise: Gaussian with ``sigma(z) = base + quadratic * (z - offset)^2`` (Nguyen et al. 2012);
2. depth edges (a jump above ``edge_threshold`` to a neighbour): each edge pixel is dropped with
   probability ``edge_dropout`` or becomes a *flying pixel* (a depth between both sides) with
   probability ``flying_pixels``;
3. holes: blobs of missing data seeded at ``hole_rate`` per pixel, radius ``hole_radius`` px;
4. quantisation of disparity: the depth step grows as ``quantization * z^2``;
5. no reading beyond ``max_range``.
Seeded through the caller's generator; disabled entirely with ``enabled: false``.
"""
from __future__ import annotations

import cv2
import numpy as np


class DepthNoise:
    """Noise model; ``config`` is an app.config.NoiseConfig-like section."""

    def __init__(self, config, K: np.ndarray):
        self.c = config
        self.K = K

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W) float z-depth in metres (0 = none) -> noisy float32 copy."""
        z = np.asarray(depth, dtype=np.float64).copy()
        if not self.c.enabled:
            return z.astype(np.float32)
        valid = z > 0
        c = self.c
        sigma = c.axial_base + c.axial_quadratic * (z - c.axial_offset) ** 2
        z = np.where(valid, z + rng.standard_normal(z.shape) * sigma, 0.0)

        edge, lo, hi = _depth_edges(np.asarray(depth, dtype=np.float64), c.edge_threshold)
        u = rng.random(z.shape)
        drop = edge & (u < c.edge_dropout)
        fly = edge & ~drop & (u < c.edge_dropout + c.flying_pixels)
        t = rng.random(z.shape)
        z = np.where(fly, lo + t * (hi - lo), z)
        z[drop] = 0.0

        if c.hole_rate > 0 and c.hole_radius > 0:
            seeds = (rng.random(z.shape) < c.hole_rate).astype(np.uint8)
            r = int(np.ceil(c.hole_radius))
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            z[cv2.dilate(seeds, kernel) > 0] = 0.0

        if c.quantization > 0:
            # disparity is quantised uniformly: d = 1 / z in steps of quantization (at z = 1 m)
            d = np.where(z > 0, 1.0 / np.maximum(z, 1e-6), 0.0)
            d = np.round(d / c.quantization) * c.quantization
            z = np.where(d > 0, 1.0 / np.maximum(d, 1e-9), 0.0)
        z[(z > c.max_range) | (z < 0)] = 0.0
        return z.astype(np.float32)


def _depth_edges(z: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels with a 4-neighbour differing by more than ``threshold`` (either side missing counts),
    and the nearest / farthest depth in their 3x3 neighbourhood."""
    big = np.where(z > 0, z, np.inf)
    lo = cv2.erode(big.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.float64)
    far = np.where(z > 0, z, 0.0)
    hi = cv2.dilate(far.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.float64)
    edge = (z > 0) & (hi - lo > threshold)
    lo = np.where(np.isfinite(lo), lo, z)
    return edge, lo, hi
