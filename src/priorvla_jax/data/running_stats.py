"""Streaming, vectorised statistics over [N, D] chunks: mean/std (exact) and q01/q99 (histogram).

Two passes over the data: the first accumulates count, mean and M2 (Chan et al.'s parallel update in
float64, so the std is accurate even when |mean| >> std) and the min/max; the second fills a histogram of
`num_bins` bins on [min, max] per dimension. A quantile is read off the histogram by rank, interpolated
within its bin, so it is within one bin width, (max - min) / num_bins, of numpy's exact (linear)
quantile. openpi uses 5000 bins and takes the bin edge; with the default 50_000 we are 10x tighter.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from priorvla_jax.data.normalize import NormStats

DEFAULT_NUM_BINS = 50_000


@dataclasses.dataclass
class _Moments:
    count: int = 0
    mean: np.ndarray | None = None
    m2: np.ndarray | None = None
    minimum: np.ndarray | None = None
    maximum: np.ndarray | None = None


class RunningStats:
    """Usage: for x in pass1: s.update_moments(x); for x in pass2: s.update_histogram(x); s.finish()."""

    def __init__(self, num_bins: int = DEFAULT_NUM_BINS) -> None:
        self.num_bins = num_bins
        self._m = _Moments()
        self._hist: np.ndarray | None = None
        self._hist_count = 0

    @property
    def count(self) -> int:
        return self._m.count

    def update_moments(self, x: np.ndarray) -> None:
        """x: [N, D] (any leading shape is flattened to rows)."""
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(-1, x.shape[-1])
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(axis=0)
        batch_m2 = ((x - batch_mean) ** 2).sum(axis=0)
        m = self._m
        if m.count == 0:
            m.mean, m.m2 = batch_mean, batch_m2
            m.minimum, m.maximum = x.min(axis=0), x.max(axis=0)
        else:
            if x.shape[1] != m.mean.shape[0]:
                raise ValueError(f"running stats: got dimension {x.shape[1]}, earlier chunks had {m.mean.shape[0]}")
            total = m.count + n
            delta = batch_mean - m.mean
            m.mean = m.mean + delta * (n / total)
            m.m2 = m.m2 + batch_m2 + delta**2 * (m.count * n / total)
            m.minimum = np.minimum(m.minimum, x.min(axis=0))
            m.maximum = np.maximum(m.maximum, x.max(axis=0))
        m.count += n

    def _bin_width(self) -> np.ndarray:
        return (self._m.maximum - self._m.minimum) / self.num_bins

    def update_histogram(self, x: np.ndarray) -> None:
        if self._m.count == 0:
            raise RuntimeError("running stats: update_histogram before any update_moments (two passes needed)")
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(-1, x.shape[-1])
        d = x.shape[1]
        if self._hist is None:
            self._hist = np.zeros(d * self.num_bins, dtype=np.int64)
        width = self._bin_width()
        safe = np.where(width > 0, width, 1.0)
        idx = np.floor((x - self._m.minimum) / safe).astype(np.int64)
        idx = np.clip(idx, 0, self.num_bins - 1)
        # One bincount over all dims at once: dim j owns bins [j * num_bins, (j + 1) * num_bins).
        flat = (idx + np.arange(d) * self.num_bins).ravel()
        self._hist += np.bincount(flat, minlength=d * self.num_bins)
        self._hist_count += x.shape[0]

    def _order_statistic(self, hist: np.ndarray, cum: np.ndarray, rank: int) -> np.ndarray:
        """Estimate of the rank-th smallest value (0-based) per dim, inside the bin that holds it."""
        d = hist.shape[0]
        rows = np.arange(d)
        k = np.clip(np.array([np.searchsorted(cum[j], rank, side="right") for j in range(d)]), 0, self.num_bins - 1)
        before = np.where(k > 0, cum[rows, np.maximum(k - 1, 0)], 0)
        frac = (rank - before + 0.5) / np.maximum(hist[rows, k], 1)
        return self._m.minimum + (k + np.clip(frac, 0.0, 1.0)) * self._bin_width()

    def quantiles(self, q: float) -> np.ndarray:
        """numpy's linear quantile: interpolates the order statistics at floor/ceil of q * (n - 1); each is
        estimated within its bin, so the result is within one bin width of the exact value."""
        if self._hist_count != self._m.count:
            raise RuntimeError(
                f"running stats: histogram pass saw {self._hist_count} rows, moment pass {self._m.count}; "
                "both passes must see the same data"
            )
        d = self._m.mean.shape[0]
        hist = self._hist.reshape(d, self.num_bins)
        cum = np.cumsum(hist, axis=1)
        rank = q * (self._m.count - 1)
        lo, hi = int(np.floor(rank)), int(np.ceil(rank))
        v_lo = self._order_statistic(hist, cum, lo)
        v_hi = self._order_statistic(hist, cum, hi) if hi != lo else v_lo
        value = v_lo + (rank - lo) * (v_hi - v_lo)
        return np.clip(value, self._m.minimum, self._m.maximum)

    def finish(self, source: str = "<computed>") -> NormStats:
        if self._m.count == 0:
            raise ValueError("running stats: no data was seen")
        std = np.sqrt(np.maximum(self._m.m2 / self._m.count, 0.0))
        return NormStats(
            mean=self._m.mean.copy(), std=std, q01=self.quantiles(0.01), q99=self.quantiles(0.99), source=source
        )
