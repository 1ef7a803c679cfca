"""Summary statistics of measured values, as the records and benchmarks report them."""
from __future__ import annotations

import numpy as np


def describe(values) -> dict:
    """{"mean", "std", "median", "max", "n"} of the values that are not None (all None when none)."""
    v = np.asarray([x for x in values if x is not None], float)
    if not len(v):
        return {"mean": None, "std": None, "median": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)), "max": float(v.max()),
            "n": int(len(v))}
