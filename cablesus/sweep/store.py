"""A sweep's results folder: ``sweep.json`` (the spec it holds), ``runs/`` (one Parquet part per batch).

Each part is written atomically, so an interrupted sweep resumes by skipping
the run ids already on disk; a folder that holds a different sweep is refused.
pyarrow is imported only here, and only when a folder is read or written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cablesus.scenario.values import ScenarioError
from cablesus.sweep.spec import SweepSpec

SCHEMA_FIXED = [("run_id", "int64"), ("status", "string"), ("converged", "bool"), ("pushing", "bool"),
                ("t_end", "float64"), ("final_attitude_deg", "float64"), ("final_r_b", "float64"),
                ("final_height_error", "float64"), ("final_vx", "float64"), ("final_vy", "float64"),
                ("settle_time", "float64"), ("min_tension", "float64"), ("max_tension", "float64"),
                ("min_mu", "float64"), ("steps", "int64"), ("wall_s", "float64"), ("message", "string"),
                ("slack_time", "float64"), ("impacts", "int64"), ("final_position_error", "float64"),
                ("saturated_time", "float64")]


def schema(spec: SweepSpec) -> Any:
    """The Parquet schema of a sweep's rows (a pyarrow.Schema): its swept columns, then the fixed ones."""
    import pyarrow as pa

    fields = [pa.field(a.column, pa.float64()) for a in spec.axes]
    types = {"int64": pa.int64(), "string": pa.string(), "bool": pa.bool_(), "float64": pa.float64()}
    fields += [pa.field(n, types[t]) for n, t in SCHEMA_FIXED]
    return pa.schema(fields)


def open_results(out: Path, spec: SweepSpec) -> Path:
    """Record ``spec`` in the results folder ``out`` and return its parts folder.

    Refuses a folder that holds the results of a different sweep, or rows with other columns: resuming it
    would mix two sweeps' rows, or two layouts of a row.
    """
    from cablesus.output.outputs import atomic_write_bytes

    out = Path(out)
    record = json.dumps(spec.to_dict(), sort_keys=True, indent=1)
    if (out / "sweep.json").exists() and (out / "sweep.json").read_text() != record:
        raise ScenarioError(str(out), "holds the results of a different sweep (its sweep.json differs): "
                                      "use another --out, or delete it to start over")
    parts = out / "runs"
    written = sorted(parts.glob("part-*.parquet")) if parts.is_dir() else []
    if written:  # rows of another release (a renamed column) would silently mix with the new ones
        import pyarrow.parquet as pq

        have, want = pq.read_schema(written[0]).names, schema(spec).names
        if have != want:
            odd = sorted(set(have) ^ set(want)) or ["their order"]
            raise ScenarioError(str(out), f"holds rows with other columns ({', '.join(odd)} differ: written by "
                                          "another cablesus release): use another --out, or delete it to start over")
    parts.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "sweep.json", record.encode())
    return parts


def write_part(folder: Path, rows: list[dict[str, Any]], spec: SweepSpec) -> None:
    """Write one batch's rows as one Parquet part of ``folder``, atomically (named for its first run id)."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    from cablesus.output.outputs import atomic_write_bytes

    sch = schema(spec)
    cols = {f.name: [row.get(f.name) for row in rows] for f in sch}
    for name in ("converged", "pushing"):
        cols[name] = [bool(v) if v is not None else False for v in cols[name]]
    table = pa.table(cols, schema=sch)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    first = min(row["run_id"] for row in rows)
    atomic_write_bytes(folder / f"part-{first:07d}-{len(rows):04d}.parquet", buf.getvalue())


def done_ids(folder: Path) -> set[int]:
    """The run ids the parts of ``folder`` already hold."""
    import pyarrow.parquet as pq

    ids: set[int] = set()
    for part in sorted(folder.glob("part-*.parquet")):
        ids.update(pq.read_table(part, columns=["run_id"]).column("run_id").to_pylist())
    return ids


def read_results(out: Path) -> dict[str, list[Any]]:
    """Every row of the results folder ``out``, column by column (column name -> one value per run)."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(out) / "runs").to_pydict()
