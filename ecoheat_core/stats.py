"""Statistics over trips: the mean with its spread and a seeded 95 % percentile-bootstrap
confidence interval (one method for every figure the project reports)."""

from __future__ import annotations

import math

import numpy as np

N_BOOT = 10_000  # bootstrap resamples


def _bootstrap_means(s: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    """The means of ``n_boot`` resamples of ``s`` (with replacement, seeded); ``s`` itself for
    fewer than two values."""
    if s.size < 2:
        return s
    rng = np.random.default_rng(seed)
    return s[rng.integers(0, s.size, size=(n_boot, s.size))].mean(axis=1)


def _ci95(boot: np.ndarray) -> tuple[float, float]:
    return float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def pair_statistics(savings, *, n_boot: int = N_BOOT, seed: int = 0) -> dict:
    """Mean, spread, 95 % bootstrap confidence interval (percentile, ``n_boot`` resamples of the
    pairs, seeded), median, worst pair and the count of pairs worse than normal."""
    s = np.asarray(savings, float)
    return {"mean": float(s.mean()), "std": float(s.std(ddof=1)) if s.size > 1 else 0.0,
            "ci95": list(_ci95(_bootstrap_means(s, n_boot, seed))),
            "median": float(np.median(s)), "worst": float(s.min()),
            "worse_than_normal": int(np.sum(s < 0.0)), "n": int(s.size)}


def mean_ci(values, *, n_boot: int = N_BOOT, seed: int = 0) -> dict:
    """Mean and 95 % percentile-bootstrap CI of the mean (the method of ``pair_statistics``);
    non-finite values are dropped. ``n`` = 0 gives NaN."""
    s = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if not s.size:
        return {"mean": math.nan, "ci95": (math.nan, math.nan), "n": 0}
    return {"mean": float(s.mean()), "ci95": _ci95(_bootstrap_means(s, n_boot, seed)),
            "n": int(s.size)}
