"""Range-scan cleaning and the wavelet appearance signature Θ(z) of thesis §3.3.1 (eq 3.7).

Θ is the level-3 Haar/db1 approximation `pywt.wavedec(z, 'db1', level=3)[0]` (length ≈ d/8): it keeps
the low-frequency structure of a scan and drops local distracters. Segmentation compares Θ of
consecutive frames; it has no recognition role (that is the eigenspace's, §3.4).
"""

from __future__ import annotations

import numpy as np
import pywt


def clean_ranges(ranges_m: np.ndarray, max_range_m: float) -> tuple[np.ndarray, int]:
    """Return (cleaned (d,) float64 ranges in [0, max_range_m], number of beams changed).

    NaN, +inf and ranges beyond `max_range_m` become `max_range_m` (no return = open space);
    negative ranges and -inf become 0. Finite in-range beams pass unchanged.
    """
    z = np.asarray(ranges_m, dtype=np.float64)
    lo, hi = float(z.min()), float(z.max())
    if lo >= 0.0 and hi <= max_range_m:  # NaN fails both comparisons, so this is the all-valid path
        return z.copy(), 0
    bad_high = ~np.isfinite(z) & ~np.isneginf(z) | (z > max_range_m)
    bad_low = np.isneginf(z) | (z < 0.0)
    n_bad = int(np.count_nonzero(bad_high | bad_low))
    if n_bad == 0:
        return z.copy(), 0
    out = z.copy()
    out[bad_high] = max_range_m
    out[bad_low] = 0.0
    return out, n_bad


def wavelet_signature(ranges_m: np.ndarray, level: int = 3) -> np.ndarray:
    """Θ(z): (≈ d / 2**level,) float64 db1 approximation coefficients of a cleaned (d,) scan (metres).

    The level is capped at what `d` supports so that short scans still work.
    """
    z = np.asarray(ranges_m, dtype=np.float64)
    max_level = pywt.dwt_max_level(z.shape[0], pywt.Wavelet("db1").dec_len)
    return pywt.wavedec(z, "db1", level=max(1, min(level, max_level)))[0]


def appearance_change(sig_prev: np.ndarray, sig_now: np.ndarray, n_beams: int) -> float:
    """δ_app (eq 3.7) normalised to be comparable across beam counts: ‖ΔΘ‖ / sqrt(d) in metres.

    db1 approximation coefficients at level 3 are 2^(3/2) × the local mean, so ‖ΔΘ‖ grows like
    sqrt(d); dividing by sqrt(d) makes one threshold (in metres RMS) work for 180 and 361 beams.
    """
    return float(np.linalg.norm(sig_now - sig_prev) / np.sqrt(max(n_beams, 1)))
