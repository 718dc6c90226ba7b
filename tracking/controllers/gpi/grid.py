"""The grid of the discretised problem and the Gaussian spread of a next error over it.

A value function on the grid is read between nodes by multilinear interpolation (a tensor
product of 1-D "hat" functions). The expected interpolated value under the additive noise
N(0, diag(σ)²) is then exact and separable: ``E[V(μ + w)] = Σ_abc Wx_a Wy_b Wθ_c V_abc``
with ``W_i = E[φ_i(μ_d + σ_d z)]`` per axis, in closed form with the normal CDF/PDF. The
weights are kept on a band of ``± noise_band·σ`` around the mean (renormalised), and the
mass that falls beyond the first or last position node is the probability of leaving the
grid: it goes to an explicit absorbing "far" state, never clipped back onto the edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

_SQRT_2PI = math.sqrt(2.0 * math.pi)
_SIGMA_FLOOR = 1e-12  # noise off: the weights become plain linear interpolation


def _pdf(z: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * z * z) / _SQRT_2PI


def stretched_axis(half_width: float, n: int, center_spacing: float) -> np.ndarray:
    """``n`` symmetric nodes on [-half_width, half_width], ``center_spacing`` apart at zero
    and growing smoothly outwards: z(s) = L·sinh(c·s)/sinh(c), s uniform in [-1, 1]."""
    s = np.linspace(-1.0, 1.0, n)
    ds = 2.0 / (n - 1)
    c = _stretch(center_spacing / (half_width * ds))
    z = s * half_width if c == 0.0 else half_width * np.sinh(c * s) / math.sinh(c)
    z[n // 2] = 0.0 if n % 2 == 1 else z[n // 2]
    return z


def periodic_axis(n: int, center_spacing: float) -> np.ndarray:
    """``n`` heading nodes on [-π, π), fine near zero: θ(s) = π·sinh(c·s)/sinh(c), s on
    the uniform grid of [-1, 1) (so the wrap spacing matches the first one)."""
    s = -1.0 + 2.0 * np.arange(n) / n
    c = _stretch(center_spacing / (math.pi * 2.0 / n))
    z = s * math.pi if c == 0.0 else math.pi * np.sinh(c * s) / math.sinh(c)
    z[0] = -math.pi
    if n % 2 == 0:
        z[n // 2] = 0.0
    return z


def _stretch(ratio: float) -> float:
    """The c with c/sinh(c) = ratio (ratio ≤ 1; 0 means a uniform axis)."""
    if ratio >= 1.0 - 1e-12:
        return 0.0
    lo, hi = 1e-9, 60.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid / math.sinh(mid) > ratio:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def band_width(nodes: np.ndarray, sigma: float, noise_band: float, periodic: bool = False) -> int:
    """Nodes a band needs to hold every hat function that meets [μ - kσ, μ + kσ]."""
    gaps = np.diff(nodes)
    if periodic:
        gaps = np.append(gaps, nodes[0] + 2.0 * math.pi - nodes[-1])
    b = int(math.ceil(2.0 * noise_band * sigma / gaps.min())) + 2
    return min(b, len(nodes))


def hat_gauss_band(
    nodes: np.ndarray, mu: np.ndarray, sigma: float, band: int, noise_band: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Expected hat-function weights of N(μ, σ²) on a non-periodic axis, on a band.

    Returns ``start`` (int, shape of ``mu``): first node of the band; ``w`` (``mu.shape +
    (band,)``): the weights of nodes ``start .. start+band-1``; ``out``: the probability
    of falling beyond the first or last node. ``w.sum(-1) + out == 1`` exactly (the tail
    beyond ``noise_band`` σ inside the grid is renormalised onto the band).
    """
    n = len(nodes)
    mu = np.asarray(mu, dtype=float)
    sig = max(float(sigma), _SIGMA_FLOOR)
    lo = np.searchsorted(nodes, mu - noise_band * sig, side="right") - 1
    start = np.clip(lo, 0, n - band).astype(np.int64)
    # Node i's hat rises on [z_{i-1}, z_i] and falls on [z_i, z_{i+1}]: the band's b
    # nodes need the normal CDF and PDF at b + 2 nodes, each taken once. An end node's
    # missing neighbour is itself: an interval of zero width, zero mass, weight 0.
    ext = nodes[np.clip(start[..., None] + np.arange(-1, band + 1), 0, n - 1)]  # (..., b+2)
    m = mu[..., None]
    a = (ext - m) / sig
    cdf, pdf = ndtr(a), _pdf(a)
    p = cdf[..., 1:] - cdf[..., :-1]  # E[1; X in interval j] for the b + 1 intervals
    d = sig * (pdf[..., :-1] - pdf[..., 1:])  # E[X - μ; X in interval j]
    lo, hi = ext[..., :-1], ext[..., 1:]
    width = hi - lo
    width[width <= 0.0] = 1.0
    rise = np.maximum((m - lo) * p + d, 0.0) / width  # E[(X - lo)/(hi - lo); in j]
    fall = np.maximum((hi - m) * p - d, 0.0) / width  # E[(hi - X)/(hi - lo); in j]
    w = rise[..., :-1] + fall[..., 1:]
    out = ndtr((nodes[0] - mu) / sig) + ndtr((mu - nodes[-1]) / sig)
    out = np.clip(out, 0.0, 1.0)
    total = w.sum(-1)
    inside = 1.0 - out
    scale = np.divide(inside, total, out=np.zeros_like(total), where=total > 1e-300)
    w *= scale[..., None]
    out = np.where(total > 1e-300, out, 1.0)
    return start, w, out


def hat_gauss_periodic(
    nodes: np.ndarray, mu: np.ndarray, sigma: float, band: int, noise_band: float
) -> tuple[np.ndarray, np.ndarray]:
    """As :func:`hat_gauss_band` on the periodic heading axis ([-π, π)): returns node
    indices (``mu.shape + (band,)``, already wrapped) and weights summing to 1."""
    n = len(nodes)
    reps = band + 1
    ext = np.concatenate([nodes[-reps:] - 2 * math.pi, nodes, nodes[:reps] + 2 * math.pi])
    mu = np.asarray(mu, dtype=float)
    mu_w = (mu - nodes[0]) % (2.0 * math.pi) + nodes[0]
    start, w, _ = hat_gauss_band(ext, mu_w, sigma, band, noise_band)
    idx = (start[..., None] + np.arange(band) - reps) % n
    total = w.sum(-1, keepdims=True)
    w = w / np.where(total > 0, total, 1.0)
    return idx, w


def dense_from_band(start: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    """Scatter band weights into dense rows of length ``n`` (shape ``start.shape + (n,)``)."""
    out = np.zeros((*start.shape, n))
    idx = start[..., None] + np.arange(w.shape[-1])
    np.put_along_axis(out, idx, w, axis=-1)
    return out


def dense_from_periodic(idx: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    """Scatter-add periodic band weights (indices may repeat on tiny axes) into dense rows."""
    out = np.zeros((*idx.shape[:-1], n))
    flat = out.reshape(-1, n)
    rows = np.repeat(np.arange(flat.shape[0]), idx.shape[-1])
    np.add.at(flat, (rows, idx.reshape(-1)), w.reshape(-1))
    return out


@dataclass(frozen=True, eq=False)
class Grid:
    """Nodes of the (t, ex, ey, eθ) grid and the control set.

    ``period``: time slices; ``periodic``: slice ``period-1`` is followed by slice 0
    (a periodic reference), otherwise by the terminal cost (finite horizon)."""

    x: np.ndarray  # ex nodes [m]
    y: np.ndarray  # ey nodes [m]
    theta: np.ndarray  # eθ nodes [rad], periodic on [-π, π)
    v: np.ndarray  # linear-speed controls [m/s]
    w: np.ndarray  # yaw-rate controls [rad/s]
    period: int
    periodic: bool

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (self.period, len(self.x), len(self.y), len(self.theta))

    @property
    def n_states(self) -> int:
        return int(np.prod(self.shape))

    @property
    def n_controls(self) -> int:
        return len(self.v) * len(self.w)

    def describe(self) -> str:
        T, nx, ny, nth = self.shape
        return (f"{T} x {nx} x {ny} x {nth} = {self.n_states:,} (t, ex, ey, eθ) states, "
                f"{len(self.v)} x {len(self.w)} = {self.n_controls} controls")
