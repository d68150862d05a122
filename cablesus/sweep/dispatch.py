"""Running a whole sweep: its pending runs in batches, in-process on threads or as Dask tasks.

Whichever runs a batch, its rows are the same (cablesus.sweep.runner), and
each finished batch becomes one Parquet part (cablesus.sweep.store), so no
process holds more than one batch of states.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from cablesus.sweep.runner import run_batch
from cablesus.sweep.sampling import sample_table
from cablesus.sweep.spec import SweepSpec
from cablesus.sweep.store import done_ids, open_results, write_part


def run_sweep(spec: SweepSpec, out: Path, scheduler: str | None = None, local_workers: int = 0,
              progress: bool = True, threads: int | None = None) -> dict[str, Any]:
    """In-process on ``threads`` threads (default: every core), or one thread per Dask worker."""
    n_runs = len(sample_table(spec))
    parts = open_results(Path(out), spec)
    done = done_ids(parts)
    todo = [i for i in range(n_runs) if i not in done]
    batches = [todo[i:i + spec.batch] for i in range(0, len(todo), spec.batch)]
    spec_dict = spec.to_dict()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_runs, initial=n_runs - len(todo), unit="run", file=sys.stderr, smoothing=0.1)
    t0 = time.perf_counter()
    if scheduler or local_workers:
        from dask.distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            futures = [client.submit(run_batch, spec_dict, b, pure=False) for b in batches]
            for fut in as_completed(futures):
                rows = fut.result()
                write_part(parts, rows, spec)
                if bar is not None:
                    bar.update(len(rows))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    else:
        threads = threads or os.cpu_count() or 1
        for b in batches:
            rows = run_batch(spec_dict, b, threads)
            write_part(parts, rows, spec)
            if bar is not None:
                bar.update(len(rows))
    if bar is not None:
        bar.close()
    return {"runs": n_runs, "new": len(todo), "wall_s": time.perf_counter() - t0}
