"""The one way static adjacency is built here: entries grouped by key, in a stable order."""

import numpy as np


def group_by_key(keys: np.ndarray, n_keys: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR of entries by key: ``order`` (entry ids, keys ascending, ties in entry order) and
    ``start`` (n_keys + 1,), so key k owns order[start[k]:start[k + 1]]. Negative keys are left out.

    The stable order fixes the summation order of every gather built on it, which is what makes
    results identical run to run.
    """
    keys = np.asarray(keys)
    valid = np.flatnonzero(keys >= 0)
    order = valid[np.argsort(keys[valid], kind="stable")]
    return order, np.searchsorted(keys[order], np.arange(n_keys + 1))
