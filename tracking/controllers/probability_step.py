"""The safe-probability recursion's backward step in C (:mod:`tracking.controllers.
safe_probability`): the same gather, mask and max as its numpy form, row by row.

numpy gathers every control's successor slice into one array and reduces it with a mask
(``max(where=...)``), which it cannot vectorize: on MuJoCo's grid (25 previous-command
nodes × 64 headings × 121 × 121, 25 controls) a step costs about 1.6 s. The C below walks
each control's successor rows in place and keeps the running maximum, a loop the compiler
vectorizes. It computes the same 16-bit maxima and the same float32 products as numpy, to
the bit (tested); where no compiler is found the numpy step runs instead
(:func:`tracking.core.codegen.compiled_library`).
"""

from __future__ import annotations

import ctypes

import numpy as np
from scipy.ndimage import gaussian_filter1d

from tracking.core.codegen import EXACT, compiled_library

_C = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Wp = floor(W * levels) as 16-bit integers (W in [0, 1], float arithmetic as numpy's),
   W (planes, nx, ny) placed inside a border of pad zeros in x and y */
void quantize_pad(const float* W, uint16_t* Wp, int64_t planes, int64_t nx, int64_t ny,
                  int64_t pad, float levels) {
  const int64_t nxp = nx + 2 * pad, nyp = ny + 2 * pad;
  memset(Wp, 0, (size_t)(planes * nxp * nyp) * sizeof(uint16_t));
  for (int64_t q = 0; q < planes; ++q)
    for (int64_t i = 0; i < nx; ++i) {
      const float* src = W + (q * nx + i) * ny;
      uint16_t* dst = Wp + (q * nxp + pad + i) * nyp + pad;
      for (int64_t j = 0; j < ny; ++j) dst[j] = (uint16_t)floorf(src[j] * levels);
    }
}

/* one pass of a symmetric filter w[0..r] along the middle axis of in (outer, n, inner):
   0 beyond the ends, or periodic (wrap); each sum in double, farthest pair first, as
   scipy.ndimage.correlate1d sums it (the same bits), stored as float. acc: inner doubles */
void blur_axis(const float* in, float* out, int64_t outer, int64_t n, int64_t inner,
               const double* w, int64_t r, int64_t wrap, double* acc) {
  for (int64_t o = 0; o < outer; ++o) {
    for (int64_t i = 0; i < n; ++i) {
      const float* c = in + (o * n + i) * inner;
      for (int64_t k = 0; k < inner; ++k) acc[k] = (double)c[k] * w[0];
      for (int64_t jj = r; jj >= 1; --jj) {
        int64_t a = i - jj, b = i + jj;
        if (wrap) { a = (a % n + n) % n; b = b % n; }
        const float* A = (a >= 0) ? in + (o * n + a) * inner : 0;
        const float* B = (b < n) ? in + (o * n + b) * inner : 0;
        const double wj = w[jj];
        if (A && B)
          for (int64_t k = 0; k < inner; ++k) acc[k] += ((double)A[k] + (double)B[k]) * wj;
        else if (A)
          for (int64_t k = 0; k < inner; ++k) acc[k] += (double)A[k] * wj;
        else if (B)
          for (int64_t k = 0; k < inner; ++k) acc[k] += (double)B[k] * wj;
      }
      float* d = out + (o * n + i) * inner;
      for (int64_t k = 0; k < inner; ++k) d[k] = (float)acc[k];
    }
  }
}

/* the same along the last axis of in (rows, n), 0 beyond the ends. line: n + 2r doubles,
   acc: n doubles */
void blur_last(const float* in, float* out, int64_t rows, int64_t n, const double* w,
               int64_t r, double* line, double* acc) {
  for (int64_t k = 0; k < r; ++k) { line[k] = 0.0; line[r + n + k] = 0.0; }
  for (int64_t o = 0; o < rows; ++o) {
    const float* c = in + o * n;
    for (int64_t j = 0; j < n; ++j) line[r + j] = (double)c[j];
    for (int64_t j = 0; j < n; ++j) acc[j] = line[r + j] * w[0];
    for (int64_t jj = r; jj >= 1; --jj) {
      const double wj = w[jj];
      for (int64_t j = 0; j < n; ++j) acc[j] += (line[r + j - jj] + line[r + j + jj]) * wj;
    }
    float* d = out + o * n;
    for (int64_t j = 0; j < n; ++j) d[j] = (float)acc[j];
  }
}

/* out[p, t] = scaled * max over controls u of Wp[next_prev[u], t + shift_t, window at
   (pad + shift_x, pad + shift_y)], a successor counting where its swept path keeps clear
   (bit j of the row's mask bytes, most significant first; masks may be 0: all clear) */
void probability_backup(const uint16_t* Wp, const int32_t* shift, const int32_t* next_prev,
                        const uint8_t* masks, const float* scaled, float* out,
                        uint16_t* best, int64_t npv, int64_t nt, int64_t nu, int64_t nx,
                        int64_t ny, int64_t pad) {
  const int64_t nxp = nx + 2 * pad, nyp = ny + 2 * pad, nyb = (ny + 7) / 8;
  uint16_t lut[256][8], keep[8 * ((ny + 7) / 8)];
  for (int c = 0; c < 256; ++c)
    for (int k = 0; k < 8; ++k) lut[c][k] = (uint16_t)(0u - ((c >> (7 - k)) & 1u));
  for (int64_t p = 0; p < npv; ++p) {
    for (int64_t t = 0; t < nt; ++t) {
      const int32_t* sh = shift + (t * npv + p) * nu * 3;
      memset(best, 0, (size_t)(nx * ny) * sizeof(uint16_t));
      for (int64_t u = 0; u < nu; ++u) {
        const int64_t tt = ((t + sh[3 * u + 2]) % nt + nt) % nt;
        const uint16_t* src = Wp + ((next_prev[u] * nt + tt) * nxp + pad + sh[3 * u]) * nyp
                              + pad + sh[3 * u + 1];
        const uint8_t* m = masks ? masks + ((t * npv + p) * nu + u) * nx * nyb : 0;
        for (int64_t i = 0; i < nx; ++i) {
          const uint16_t* r = src + i * nyp;
          uint16_t* b = best + i * ny;
          if (m) {
            const uint8_t* mr = m + i * nyb;
            for (int64_t jb = 0; jb < nyb; ++jb) memcpy(keep + 8 * jb, lut[mr[jb]], 16);
            for (int64_t j = 0; j < ny; ++j) {
              const uint16_t v = r[j] & keep[j];
              b[j] = v > b[j] ? v : b[j];
            }
          } else {
            for (int64_t j = 0; j < ny; ++j) b[j] = r[j] > b[j] ? r[j] : b[j];
          }
        }
      }
      float* o = out + (p * nt + t) * nx * ny;
      for (int64_t k = 0; k < nx * ny; ++k) o[k] = (float)best[k] * scaled[k];
    }
  }
}
"""
# -O3 vectorizes the row loops (-O1 does not); no fused multiply-add (EXACT)
FLAGS = ("-O3", *EXACT)


def _library() -> ctypes.CDLL | None:
    return compiled_library(_C, "safety", "probability_step",
                            "the safe-probability step", FLAGS)


_P, _L = ctypes.c_void_p, ctypes.c_int64


def _ptr(a: np.ndarray | None) -> ctypes.c_void_p:
    return _P(None if a is None else a.ctypes.data)


def _weights(sd: float, r: int) -> np.ndarray:
    """scipy's Gaussian weights w[0..r] (centre first), read off its filter's response to
    a unit impulse (exact: every other term is a zero)."""
    impulse = np.zeros(2 * r + 1)
    impulse[r] = 1.0
    return np.ascontiguousarray(
        gaussian_filter1d(impulse, sd, mode="constant", cval=0.0, truncate=3.0)[r:])


class CompiledSteps:
    """The backward step of one construction, compiled: :meth:`blur` (scipy's
    ``gaussian_filter1d`` on the set's axes, truncated at 3σ) and :meth:`backup` (each
    node's masked best successor value times K₀'s scaled indicator)."""

    def __init__(self, lib: ctypes.CDLL, shift: np.ndarray, next_prev: np.ndarray,
                 masks: np.ndarray | None, scaled: np.ndarray, pad: int):
        self._lib = lib
        for name in ("probability_backup", "blur_axis", "blur_last", "quantize_pad"):
            getattr(lib, name).restype = None
        self.shift = np.ascontiguousarray(shift, dtype=np.int32)
        self.next_prev = np.ascontiguousarray(next_prev, dtype=np.int32)
        self.masks = None if masks is None else np.ascontiguousarray(masks, dtype=np.uint8)
        self.scaled = np.ascontiguousarray(scaled, dtype=np.float32)
        self.nt, self.npv, self.nu = self.shift.shape[:3]
        self.nx, self.ny = self.scaled.shape
        self.pad = int(pad)
        # the C indexes by these without checking: checked here once
        if self.shift.ndim != 4 or self.shift.shape[3] != 3:
            raise ValueError(f"successor shifts of shape {self.shift.shape}")
        if int(np.max(np.abs(self.shift[..., :2]))) > self.pad:
            raise ValueError(f"successor shifts beyond the padding of {self.pad} cells")
        if self.next_prev.shape != (self.nu,) or not (
                (self.next_prev >= 0) & (self.next_prev < self.npv)).all():
            raise ValueError(f"previous-command cells {self.next_prev} for {self.npv} nodes "
                             f"and {self.nu} controls")
        mask_shape = (self.nt, self.npv, self.nu, self.nx, (self.ny + 7) // 8)
        if self.masks is not None and self.masks.shape != mask_shape:
            raise ValueError(f"path masks of shape {self.masks.shape}, expected {mask_shape}")
        self.best = np.empty((self.nx, self.ny), dtype=np.uint16)

    def _check(self, a: np.ndarray, shape: tuple[int, ...], dtype, what: str) -> None:
        if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
            raise ValueError(f"{what} of shape {a.shape} ({a.dtype}), expected {shape} "
                             f"{np.dtype(dtype).name}, contiguous")

    def padded(self, W: np.ndarray, levels: int) -> np.ndarray:
        """``floor(W * levels)`` as 16-bit integers inside a border of ``pad`` zeros in x
        and y (numpy's float32 arithmetic, the same bits)."""
        npv, nt, nx, ny = W.shape
        self._check(W, (self.npv, self.nt, self.nx, self.ny), np.float32, "values")
        Wp = np.empty((npv, nt, nx + 2 * self.pad, ny + 2 * self.pad), dtype=np.uint16)
        self._lib.quantize_pad(_ptr(W), _ptr(Wp), _L(npv * nt), _L(nx), _L(ny), _L(self.pad),
                               ctypes.c_float(levels))
        return Wp

    def backup(self, Wp: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``Wp``: the padded 16-bit values (np, nθ, nx + 2·pad, ny + 2·pad); the result
        in ``out`` (np, nθ, nx, ny), float32."""
        shape = (self.npv, self.nt, self.nx, self.ny)
        self._check(Wp, (self.npv, self.nt, self.nx + 2 * self.pad, self.ny + 2 * self.pad),
                    np.uint16, "padded values")
        self._check(out, shape, np.float32, "output")
        self._lib.probability_backup(
            _ptr(Wp), _ptr(self.shift), _ptr(self.next_prev), _ptr(self.masks),
            _ptr(self.scaled), _ptr(out), _ptr(self.best), _L(self.npv), _L(self.nt),
            _L(self.nu), _L(self.nx), _L(self.ny), _L(self.pad))
        return out

    def blur(self, V: np.ndarray, sig: tuple[float, ...]) -> np.ndarray:
        """V (np, nθ, nx, ny) float32 blurred by the Gaussian of ``sig`` cells (x, y: 0
        off the grid; θ periodic), as :func:`scipy.ndimage.gaussian_filter1d` does it
        with ``truncate=3``, in its order (x, y, θ), to the bit."""
        self._check(V, (self.npv, self.nt, self.nx, self.ny), np.float32, "values")
        npv, nt, nx, ny = V.shape
        W = V
        for axis, sd in ((2, sig[0]), (3, sig[1]), (1, sig[2])):
            if sd <= 1e-3:
                continue
            r = int(3.0 * sd + 0.5)  # scipy's radius at truncate=3
            w = _weights(sd, r)
            out = np.empty_like(W)
            if axis == 3:
                line, acc = np.empty(ny + 2 * r), np.empty(ny)
                self._lib.blur_last(_ptr(W), _ptr(out), _L(npv * nt * nx), _L(ny), _ptr(w),
                                    _L(r), _ptr(line), _ptr(acc))
            else:
                outer, n, inner = (npv * nt, nx, ny) if axis == 2 else (npv, nt, nx * ny)
                acc = np.empty(inner)
                self._lib.blur_axis(_ptr(W), _ptr(out), _L(outer), _L(n), _L(inner), _ptr(w),
                                    _L(r), _L(axis == 1), _ptr(acc))
            W = out
        return W.copy() if W is V else W


def compiled_steps(shift, next_prev, masks, scaled, pad) -> CompiledSteps | None:
    """:class:`CompiledSteps` for one construction, or None where compiling is off, no
    compiler is found or the compile fails (the caller steps in numpy)."""
    lib = _library()
    return None if lib is None else CompiledSteps(lib, shift, next_prev, masks, scaled, pad)


__all__ = ["CompiledSteps", "compiled_steps"]
