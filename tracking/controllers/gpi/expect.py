"""GPI's look-ahead expectation, compiled: E[V(e')] for a batch of next-error means.

The online step scores every look-ahead control by ℓ(e, u) + γ·E[V_{t+1}(e')], the
expectation taken exactly under the Gaussian noise of the value interpolated by hat
functions on the grid (:func:`~tracking.controllers.gpi.grid.hat_gauss_band`). In numpy
that is some sixty array operations on arrays of a few dozen numbers, each paying numpy's
call overhead: 1.8 ms a step with the identified model (its 24 best controls scored
again), 0.65 ms with Euler's, measured. Here one C function computes the same weights and
sums for every row: each axis's band weights, the value's band gathered, the mass
beyond the grid. It is compiled once per cache with the project's compiler and flags
(:mod:`tracking.core.codegen`); without a compiler the numpy code runs instead.

The weights follow :func:`~tracking.controllers.gpi.grid.hat_gauss_band` operation by
operation; the C library's ``erfc`` stands for scipy's ``ndtr``, and the sums run in
another order, so values agree to ~1e-15 relative, not to the bit (tested).
"""

from __future__ import annotations

import ctypes
import math
import threading

import numpy as np

from tracking.controllers.gpi.grid import _SIGMA_FLOOR
from tracking.core.codegen import compiled_library

_C = r"""
#include <math.h>

static double ndtr(double a) { return 0.5 * erfc(-a * M_SQRT1_2); }
static double npdf(double a) { return exp(-0.5 * a * a) / sqrt(2.0 * M_PI); }

/* hat_gauss_band: the band's first node, its weights w[0..b-1] and the mass beyond the
   grid's ends (*out) of N(mu, sig^2) on the n nodes */
static long band(const double* nodes, long n, double mu, double sig, long b, double k,
                 double* w, double* out) {
  double x = mu - k * sig;
  long lo = 0, hi = n;  /* nodes <= x */
  while (lo < hi) { long m = (lo + hi) / 2; if (nodes[m] <= x) lo = m + 1; else hi = m; }
  long start = lo - 1;
  if (start > n - b) start = n - b;
  if (start < 0) start = 0;
  double ext[b + 2], cdf[b + 2], pdf[b + 2], rise[b + 1], fall[b + 1];
  for (long j = 0; j < b + 2; ++j) {
    long i = start - 1 + j;
    i = i < 0 ? 0 : (i > n - 1 ? n - 1 : i);
    ext[j] = nodes[i];
    double a = (ext[j] - mu) / sig;
    cdf[j] = ndtr(a);
    pdf[j] = npdf(a);
  }
  for (long j = 0; j < b + 1; ++j) {
    double p = cdf[j + 1] - cdf[j], d = sig * (pdf[j] - pdf[j + 1]);
    double l = ext[j], h = ext[j + 1], width = h - l;
    if (width <= 0.0) width = 1.0;
    double r = (mu - l) * p + d, f = (h - mu) * p - d;
    rise[j] = (r > 0.0 ? r : 0.0) / width;
    fall[j] = (f > 0.0 ? f : 0.0) / width;
  }
  double total = 0.0;
  for (long j = 0; j < b; ++j) { w[j] = rise[j] + fall[j + 1]; total += w[j]; }
  double o = ndtr((nodes[0] - mu) / sig) + ndtr((mu - nodes[n - 1]) / sig);
  o = o < 0.0 ? 0.0 : (o > 1.0 ? 1.0 : o);
  double scale = total > 1e-300 ? (1.0 - o) / total : 0.0;
  for (long j = 0; j < b; ++j) w[j] *= scale;
  *out = total > 1e-300 ? o : 1.0;
  return start;
}

/* The heading axis's band (periodic): weights wt summing to 1 on the node indices it
   (already wrapped); text is the axis extended by reps nodes on each side. */
static void theta_band(const double* text, long nte, long reps, long nt, double mu,
                       double sig, long bt, double k, double* wt, long* it) {
  double ot, tt = 0.0;
  double tw = fmod(mu - text[reps], 2.0 * M_PI);
  if (tw < 0.0) tw += 2.0 * M_PI;
  long st = band(text, nte, tw + text[reps], sig, bt, k, wt, &ot);
  for (long c = 0; c < bt; ++c) {
    tt += wt[c];
    long i = (st + c - reps) % nt;
    it[c] = i < 0 ? i + nt : i;
  }
  double inv = tt > 0.0 ? tt : 1.0;
  for (long c = 0; c < bt; ++c) wt[c] /= inv;
}

/* For each of the P rows of mu (x, y, theta): ev = E[V] over the hat-interpolated values
   V (nx, ny, nt) inside the grid, plus (1 - stay) * vfar; stay = the mass inside. The
   heading axis is periodic: text (nte nodes) is the heading axis extended by reps nodes
   on each side. */
void gpi_expect(const double* V, long nx, long ny, long nt,
                const double* gx, const double* gy, const double* text, long nte, long reps,
                const double* mu, long P, const double* sigma, long bx, long by, long bt,
                double k, double vfar, double* ev, double* stay) {
  double wx[bx], wy[by], wt[bt];
  long it[bt];
  for (long p = 0; p < P; ++p) {
    double ox, oy;
    long sx = band(gx, nx, mu[3 * p], sigma[0], bx, k, wx, &ox);
    long sy = band(gy, ny, mu[3 * p + 1], sigma[1], by, k, wy, &oy);
    theta_band(text, nte, reps, nt, mu[3 * p + 2], sigma[2], bt, k, wt, it);
    double sum = 0.0;
    for (long a = 0; a < bx; ++a) {
      const double* Va = V + (sx + a) * ny * nt;
      for (long b = 0; b < by; ++b) {
        const double* Vab = Va + (sy + b) * nt;
        double s = 0.0;
        for (long c = 0; c < bt; ++c) s += wt[c] * Vab[it[c]];
        sum += wx[a] * wy[b] * s;
      }
    }
    double in = (1.0 - ox) * (1.0 - oy);
    stay[p] = in;
    ev[p] = sum + (1.0 - in) * vfar;
  }
}

/* The same for the nv x nw look-ahead controls of Euler's step, factored by axis: the
   next error's x and y depend on v only (mux, muy: nv), its heading on omega only (muth:
   nw). ev (nv x nw), stay (nv). */
void gpi_expect_factored(const double* V, long nx, long ny, long nt,
                         const double* gx, const double* gy, const double* text, long nte,
                         long reps, const double* mux, const double* muy, long nv,
                         const double* muth, long nw, const double* sigma, long bx, long by,
                         long bt, double k, double vfar, double* ev, double* stay) {
  double wx[bx], wy[by], H[nt], wt[nw * bt];
  long it[nw * bt];
  for (long w = 0; w < nw; ++w)
    theta_band(text, nte, reps, nt, muth[w], sigma[2], bt, k, wt + w * bt, it + w * bt);
  for (long v = 0; v < nv; ++v) {
    double ox, oy;
    long sx = band(gx, nx, mux[v], sigma[0], bx, k, wx, &ox);
    long sy = band(gy, ny, muy[v], sigma[1], by, k, wy, &oy);
    for (long c = 0; c < nt; ++c) H[c] = 0.0;
    for (long a = 0; a < bx; ++a)
      for (long b = 0; b < by; ++b) {
        const double* Vab = V + ((sx + a) * ny + (sy + b)) * nt;
        double f = wx[a] * wy[b];
        for (long c = 0; c < nt; ++c) H[c] += f * Vab[c];
      }
    double in = (1.0 - ox) * (1.0 - oy);
    stay[v] = in;
    for (long w = 0; w < nw; ++w) {
      double s = 0.0;
      for (long c = 0; c < bt; ++c) s += wt[w * bt + c] * H[it[w * bt + c]];
      ev[v * nw + w] = s + (1.0 - in) * vfar;
    }
  }
}
"""


class Expectation:
    """The compiled :func:`gpi_expect` for one policy grid (``x``, ``y``, ``theta``
    nodes), noise ``sigma``, bands and noise band: ``(V, mu, vfar) -> (ev, stay)``."""

    def __init__(self, lib: ctypes.CDLL, grid, sigma: np.ndarray, bands: tuple[int, int, int],
                 noise_band: float):
        self._fn, self._factored = lib.gpi_expect, lib.gpi_expect_factored
        self._fn.restype = self._factored.restype = None
        self.gx = np.ascontiguousarray(grid.x, dtype=float)
        self.gy = np.ascontiguousarray(grid.y, dtype=float)
        theta = np.asarray(grid.theta, dtype=float)
        self.reps = bands[2] + 1
        self.text = np.ascontiguousarray(np.concatenate(
            [theta[-self.reps:] - 2 * math.pi, theta, theta[:self.reps] + 2 * math.pi]))
        self.nt = len(theta)
        self.sigma = np.array([max(float(s), _SIGMA_FLOOR) for s in sigma])
        self.bands = tuple(int(b) for b in bands)
        self.noise_band = float(noise_band)
        self._lock = threading.Lock()

    def __call__(self, V: np.ndarray, mu: np.ndarray, vfar: float
                 ) -> tuple[np.ndarray, np.ndarray]:
        V = self._values(V)
        mu = np.ascontiguousarray(mu, dtype=float).reshape(-1, 3)
        P = len(mu)
        ev, stay = np.empty(P), np.empty(P)
        if not P:
            return ev, stay
        L, D = ctypes.c_long, ctypes.c_double
        nx, ny, nt = V.shape
        with self._lock:
            self._fn(ctypes.c_void_p(V.ctypes.data), L(nx), L(ny), L(nt),
                     ctypes.c_void_p(self.gx.ctypes.data), ctypes.c_void_p(self.gy.ctypes.data),
                     ctypes.c_void_p(self.text.ctypes.data), L(len(self.text)), L(self.reps),
                     ctypes.c_void_p(mu.ctypes.data), L(P),
                     ctypes.c_void_p(self.sigma.ctypes.data), L(self.bands[0]),
                     L(self.bands[1]), L(self.bands[2]), D(self.noise_band), D(vfar),
                     ctypes.c_void_p(ev.ctypes.data), ctypes.c_void_p(stay.ctypes.data))
        return ev, stay


    def factored(self, V: np.ndarray, mux: np.ndarray, muy: np.ndarray, muth: np.ndarray,
                 vfar: float) -> tuple[np.ndarray, np.ndarray]:
        """E[V] of the nv x nw controls of Euler's step, whose next error's x and y are
        ``mux``, ``muy`` (by v) and heading ``muth`` (by ω), and the mass inside (nv)."""
        V = self._values(V)
        mux, muy, muth = (np.ascontiguousarray(m, dtype=float) for m in (mux, muy, muth))
        nv, nw = len(mux), len(muth)
        if len(muy) != nv:
            raise ValueError(f"mux and muy differ in length: {nv} against {len(muy)}")
        ev, stay = np.empty((nv, nw)), np.empty(nv)
        if not nv or not nw:
            return ev, stay
        L, D, P = ctypes.c_long, ctypes.c_double, ctypes.c_void_p
        nx, ny, nt = V.shape
        with self._lock:
            self._factored(
                P(V.ctypes.data), L(nx), L(ny), L(nt), P(self.gx.ctypes.data),
                P(self.gy.ctypes.data), P(self.text.ctypes.data), L(len(self.text)),
                L(self.reps), P(mux.ctypes.data), P(muy.ctypes.data), L(nv),
                P(muth.ctypes.data), L(nw), P(self.sigma.ctypes.data), L(self.bands[0]),
                L(self.bands[1]), L(self.bands[2]), D(self.noise_band), D(vfar),
                P(ev.ctypes.data), P(stay.ctypes.data))
        return ev, stay


    def _values(self, V: np.ndarray) -> np.ndarray:
        """``V`` as the C reads it, checked against the grid (it indexes V by it)."""
        V = np.ascontiguousarray(V, dtype=float)
        if V.shape != (len(self.gx), len(self.gy), self.nt):
            raise ValueError(f"values of shape {V.shape} for a grid of "
                             f"{(len(self.gx), len(self.gy), self.nt)}")
        return V


def compiled_expectation(grid, sigma, bands, noise_band) -> Expectation | None:
    """:class:`Expectation` for this grid, or None where compiling is off, no compiler
    is found or the compile fails (said once on the logger ``tracking``)."""
    lib = _library()
    return None if lib is None else Expectation(lib, grid, sigma, bands, noise_band)


def _library() -> ctypes.CDLL | None:
    return compiled_library(_C, "gpi", "expect", "GPI's look-ahead")


__all__ = ["Expectation", "compiled_expectation"]
