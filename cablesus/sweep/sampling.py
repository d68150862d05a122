"""The sampled values of a sweep: one row per run, in run-id order (grid, or SciPy's Sobol / LHS)."""

from __future__ import annotations

import itertools

import numpy as np

from cablesus.sweep.spec import SweepSpec


def sample_table(spec: SweepSpec) -> np.ndarray:
    """One row of sampled values per run, in run-id order."""
    if spec.method == "grid":
        grids = [ax.values if ax.values is not None else list(np.linspace(ax.low, ax.high, ax.count))
                 for ax in spec.axes]
        return np.array(list(itertools.product(*grids)), dtype=float)
    from scipy.stats import qmc  # lazy: SciPy costs start-up time the CLI does not always need

    d = len(spec.axes)
    if spec.method == "sobol":
        import warnings

        with warnings.catch_warnings():  # a non-power-of-2 count only loses balance, which is the user's call
            warnings.simplefilter("ignore")
            unit = qmc.Sobol(d, scramble=True, seed=spec.seed).random(spec.samples)
    else:
        unit = qmc.LatinHypercube(d, seed=spec.seed).random(spec.samples)
    lo = np.array([a.low for a in spec.axes])
    hi = np.array([a.high for a in spec.axes])
    return lo + unit * (hi - lo)
