"""Sweeps: many runs of one scenario with sampled keys, batched, streamed to Parquet.

A sweep file names a base scenario and the keys to vary::

    scenario = "base.toml"          # optional: the default scenario otherwise
    [sweep]
    method = "sobol"                # "sobol", "lhs" (scipy.stats.qmc) or "grid"
    samples = 64                    # sobol / lhs
    seed = 1
    t_final = 10.0                  # optional override
    batch = 8                       # runs per batch (one Parquet part; its runs share the threads)
    [[sweep.vary]]                  # controller and plant both see it
    key = "initial.r_b[0]"
    low = -1.0
    high = 1.0                      # grid: values = [...] or low/high/count
    [[sweep.mismatch]]              # the plant only: the controller keeps the nominal value
    key = "ball.mass"
    low = 0.05
    high = 0.2

Every run is classified by the first of these that applies:
- ``diverged``: the state became non-finite, passed a divergence bound
  (simulation.max_speed / max_rate), or the step size collapsed;
- ``stalled``: the integration stopped advancing (simulation.max_steps_per_second);
- ``singular``: some |mu_i| fell under simulation.min_tension_command;
- ``not_converged``: the final errors are above the tolerances;
- ``pushing``: the run converged, but on the way some rigid cable pushed (its
  actual tension went negative, which a real cable cannot do);
- ``converged``.

The row of a run also holds its sampled values, its final errors, its settle
time (the last time any error was above tolerance), and its min/max actual
tension and min |mu_i|.

Each run is integrated by the simulator's driver (cablesus.run.integrate), on
``closed_loop_signals``, or on ``closed_loop_mismatch_signals`` when its plant
differs from the controller's model; the runs of a batch share the batch's
threads, and each keeps its own steps, so a run's result does not depend on
which batch or thread it is in: a sweep on Dask
workers gives the same rows as in-process. Each finished batch is written as
its own Parquet part (atomically). An interrupted sweep therefore resumes by
skipping the run ids already on disk, and no process holds more than one
batch of states.

The modules: ``spec`` (the sweep file), ``keys`` (scenario keys),
``sampling`` (the sampled values), ``status`` (the classification above),
``runner`` (running and summarizing a batch), ``store`` (the Parquet parts,
resume, reading the results back) and ``dispatch`` (threads or Dask).  The
sweep's figures are in cablesus.output.plots.
"""

from __future__ import annotations

from cablesus.sweep.dispatch import run_sweep
from cablesus.sweep.keys import set_key
from cablesus.sweep.runner import prepare, run_batch, run_one
from cablesus.sweep.sampling import sample_table
from cablesus.sweep.spec import METHODS, TOLERANCES, Axis, SweepSpec, load_spec
from cablesus.sweep.status import RunStatus
from cablesus.sweep.store import SCHEMA_FIXED, done_ids, open_results, read_results

__all__ = ["METHODS", "SCHEMA_FIXED", "TOLERANCES", "Axis", "RunStatus", "SweepSpec", "done_ids", "load_spec",
           "open_results", "prepare", "read_results", "run_batch", "run_one", "run_sweep", "sample_table",
           "set_key"]
