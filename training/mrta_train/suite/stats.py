"""The suite's one statistical test."""

from __future__ import annotations

import numpy as np


def paired_p(a: list[float], b: list[float]) -> float | None:
    """Two-sided paired t-test p-value; 1.0 when the two never differ."""
    import warnings

    from scipy import stats

    d = np.asarray(a) - np.asarray(b)
    if len(d) < 2:
        return None
    if np.allclose(d, 0):
        return 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # near-identical samples
        return float(stats.ttest_rel(a, b).pvalue)
