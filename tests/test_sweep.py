"""Contract and regression: sweep sampling, batching, Dask against in-process, resume, mismatch, errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import samples

from cablesus import cli, sweep
from cablesus.model import loader

SMALL = """
[sweep]
method = "sobol"
samples = 4
seed = 3
t_final = 0.3
batch = 2
[[sweep.vary]]
key = "initial.r_b[0]"
low = -1.0
high = 1.0
[[sweep.mismatch]]
key = "ball.mass"
low = 0.08
high = 0.12
"""


def _file(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _same(a: dict[int, dict], b: dict[int, dict]) -> bool:
    """Equal run by run (NaN equal to NaN; the wall time is allowed to differ)."""
    if sorted(a) != sorted(b):
        return False
    for rid in a:
        for key, val in a[rid].items():
            other = b[rid][key]
            if key == "wall_s" or other == val:
                continue
            if not (isinstance(val, float) and isinstance(other, float) and np.isnan(val) and np.isnan(other)):
                return False
    return True


def _rows(folder: Path) -> dict[int, dict]:
    t = pq.read_table(folder / "runs").to_pylist()
    return {r["run_id"]: r for r in t}


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    spec = sweep.load_spec(_file(tmp, SMALL))
    info = sweep.run_sweep(spec, tmp / "out", progress=False, threads=2)
    return tmp, spec, info


def test_sweep_streams_one_row_per_run(in_process):
    tmp, spec, info = in_process
    rows = _rows(tmp / "out")
    assert info["runs"] == 4 and sorted(rows) == [0, 1, 2, 3]
    table = sweep.sample_table(spec)
    for rid, row in rows.items():
        assert row["initial.r_b[0]"] == table[rid, 0] and row["plant.ball.mass"] == table[rid, 1]
        # 0.3 s into the paper's transient (plate 90 deg off, ball about 1 m out) no run can have
        # settled.  The one sample with r_b[0] < -0.9 (-0.934, plant ball 16 % heavier than the
        # controller's) blows up at t = 0.2266 s: scipy's DOP853 on closed_loop_mismatch at 1e-9
        # stops there too.  Each outcome on its own: test_sweep_classification.py
        if row["initial.r_b[0]"] < -0.9:
            assert row["status"] == "diverged" and row["message"].startswith("diverged"), row
            assert 0.2 < row["t_end"] < 0.2275, row
            continue
        assert row["status"] == "not_converged", (row["status"], row["message"])
        assert row["t_end"] == pytest.approx(0.3) and row["message"] == ""
        assert not row["converged"] and row["final_r_b"] > 0.1
        assert np.isfinite(row["min_tension"]) and row["max_tension"] >= row["min_tension"]
    assert sum(row["initial.r_b[0]"] < -0.9 for row in rows.values()) == 1
    assert len(list((tmp / "out" / "runs").glob("part-*.parquet"))) == 2  # one part per batch


def test_local_dask_cluster_matches_in_process_run_by_run(in_process, tmp_path):
    _, spec, _ = in_process
    sweep.run_sweep(spec, tmp_path / "dask", local_workers=2, progress=False)
    assert _same(_rows(in_process[0] / "out"), _rows(tmp_path / "dask"))


def test_interrupted_sweep_resumes_without_redoing_runs(in_process, tmp_path):
    tmp, spec, _ = in_process
    shutil.copytree(tmp / "out", tmp_path / "out")
    parts = sorted((tmp_path / "out" / "runs").glob("part-*.parquet"))
    parts[-1].unlink()  # as if interrupted during the last batch
    info = sweep.run_sweep(spec, tmp_path / "out", progress=False)
    assert info["new"] == 2
    assert _same(_rows(tmp / "out"), _rows(tmp_path / "out"))
    assert sweep.run_sweep(spec, tmp_path / "out", progress=False)["new"] == 0


def test_mismatch_function():
    x, _, p = samples.problem(4)
    from helpers import gains

    k = gains(np.random.default_rng(4))
    same = np.asarray(loader.load("closed_loop_mismatch")(x, p, p, k))
    assert np.array_equal(same, np.asarray(loader.load("closed_loop")(x, p, k)))
    p2 = p.copy()
    p2[1] *= 1.5  # the plant's ball is heavier than the controller thinks
    u = np.asarray(loader.load("controller")(x, p, k)[0]).ravel()
    other = np.asarray(loader.load("closed_loop_mismatch")(x, p2, p, k)).ravel()
    assert np.allclose(other, np.asarray(loader.load("full_dynamics")(x, u, p2)).ravel(), rtol=1e-12, atol=1e-12)
    assert not np.allclose(other, same.ravel())


def test_a_row_is_validated_once_unless_the_plant_differs(tmp_path, monkeypatch):
    """prepare validates the controller's scenario, and the plant's only when a [[sweep.mismatch]] makes it
    another one."""
    from cablesus.scenario import config

    real, calls = config.from_document, []
    monkeypatch.setattr(config, "from_document", lambda doc, *a, **kw: calls.append(doc) or real(doc, *a, **kw))
    vary_only = sweep.load_spec(_file(tmp_path, SMALL.split("[[sweep.mismatch]]")[0], "vary.toml"))
    calls.clear()
    sc, p_plant = sweep.prepare(vary_only, np.array([0.5]))
    assert len(calls) == 1 and p_plant is sc.p
    mismatched = sweep.load_spec(_file(tmp_path, SMALL))
    calls.clear()
    sc, p_plant = sweep.prepare(mismatched, np.array([0.5, 0.11]))
    assert len(calls) == 2 and not np.array_equal(p_plant, sc.p)


def test_singular_runs_are_classified(tmp_path):
    _file(tmp_path, "[simulation]\nmin_tension_command = 1000.0\n", "base.toml")
    path = _file(tmp_path, 'scenario = "base.toml"\n' + SMALL.replace("samples = 4", "samples = 2"))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--quiet", "--plots",
                     str(tmp_path / "plots")]) == 0
    rows = _rows(tmp_path / "o")
    assert all(r["status"] == "singular" and "singular" in r["message"] for r in rows.values())
    assert (tmp_path / "plots" / "convergence_map.png").exists() and (tmp_path / "plots" / "histograms.png").exists()


BAD = {
    "scenario keys at the top": ("[simulation]\nt_final = 1.0\n", "simulation", "unknown key"),
    "missing sweep": ("", "sweep", "missing [sweep]"),
    "unknown section key": ("[sweep]\nmethdo = \"sobol\"\n", "sweep.methdo", "did you mean 'method'"),
    "bad method": ("[sweep]\nmethod = \"random\"\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n",
                   "sweep.method", "must be one of"),
    "nothing to sweep": ("[sweep]\nmethod = \"sobol\"\n", "sweep.vary", "nothing to sweep"),
    "unknown scenario key": ("[sweep]\n[[sweep.vary]]\nkey = \"gains.k11\"\nlow = 1.0\nhigh = 2.0\n",
                             "gains.k11", "no such scenario key"),
    "array without index": ("[sweep]\n[[sweep.vary]]\nkey = \"initial.r_b\"\nlow = 1.0\nhigh = 2.0\n",
                            "initial.r_b", "add an index"),
    "index out of range": ("[sweep]\n[[sweep.vary]]\nkey = \"initial.r_b[5]\"\nlow = 1.0\nhigh = 2.0\n",
                           "initial.r_b[5]", "out of range"),
    "high below low": ("[sweep]\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 2.0\nhigh = 1.0\n",
                       "sweep.vary[0].high", "must be >= low"),
    "grid without count": ("[sweep]\nmethod = \"grid\"\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n",
                           "gains.k1", "needs values"),
    "samples not positive": ("[sweep]\nsamples = 0\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n",
                             "sweep.samples", "positive integer"),
    "non-finite bound": ("[sweep]\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = nan\nhigh = 2.0\n",
                         "sweep.vary[0].low", "finite"),
    "bad base scenario": ("scenario = \"nope.toml\"\n[sweep]\n", "nope.toml", "no such file"),
    "scenario not a name": ("scenario = 3\n[sweep]\n", "scenario", "must be a file name"),
    "vary not an array": ("[sweep]\nvary = 3\n", "sweep.vary", "array of tables"),
    "single-bracket vary": ("[sweep.vary]\nkey = \"gains.k1\"\n", "sweep.vary", "array of tables"),
    "tolerances not a table": ("[sweep]\ntolerances = 3\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\n"
                               "high = 2.0\n", "sweep.tolerances", "must be a table"),
    "negative seed": ("[sweep]\nseed = -1\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n",
                      "sweep.seed", "non-negative"),
    "duplicate axis": ("[sweep]\n[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n"
                       "[[sweep.vary]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n", "gains.k1", "appears twice"),
    "mismatch of a gain": ("[sweep]\n[[sweep.mismatch]]\nkey = \"gains.k1\"\nlow = 1.0\nhigh = 2.0\n",
                           "sweep.mismatch[0].key", "physical parameters"),
    "mismatch of the initial state": ("[sweep]\n[[sweep.mismatch]]\nkey = \"initial.r_b[0]\"\nlow = 1.0\n"
                                      "high = 2.0\n", "sweep.mismatch[0].key", "physical parameters"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sweep_file(case, tmp_path, capsys):
    text, key, reason = BAD[case]
    path = _file(tmp_path, text)
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and key in err and reason in err, err
    assert not (tmp_path / "o").exists()


def test_resume_refuses_a_different_sweep(in_process, tmp_path, capsys):
    tmp, _, _ = in_process
    shutil.copytree(tmp / "out", tmp_path / "out")
    other = _file(tmp_path, SMALL.replace("seed = 3", "seed = 4"))
    code = cli.main(["sweep", str(other), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "different sweep" in err and len(err.strip().splitlines()) == 1
    assert len(list((tmp_path / "out" / "runs").glob("*.parquet"))) == 2  # untouched


def test_resume_refuses_rows_with_other_columns(in_process, tmp_path, capsys):
    """Rows of another release (the flag once named "slack" is "pushing" now) are not mixed with new ones."""
    tmp, spec, _ = in_process
    shutil.copytree(tmp / "out", tmp_path / "out")
    parts = sorted((tmp_path / "out" / "runs").glob("part-*.parquet"))
    old = pq.read_table(parts[0])
    pq.write_table(old.rename_columns(["slack" if n == "pushing" else n for n in old.column_names]), parts[0])
    parts[-1].unlink()  # a run is left to do: the resume would write new rows
    code = cli.main(["sweep", str(_file(tmp_path, SMALL)), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "other columns (pushing, slack differ" in err
    assert len(list((tmp_path / "out" / "runs").glob("*.parquet"))) == 1  # untouched


def test_sweep_file_that_is_a_folder(tmp_path, capsys):
    code = cli.main(["sweep", str(tmp_path), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "is a folder" in err


def test_a_sweep_runs_with_its_scenarios_integrator(tmp_path):
    """The base scenario's integrator is the sweep's: rkmk4-fixed takes exactly t_final / dt steps."""
    _file(tmp_path, '[simulation]\nintegrator = "rkmk4-fixed"\ndt = 1e-3\n', "fixed.toml")
    text = ('scenario = "fixed.toml"\n[sweep]\nmethod = "grid"\nt_final = 0.05\n[[sweep.vary]]\n'
            'key = "initial.r_b[0]"\nvalues = [0.5]\n')
    spec = sweep.load_spec(_file(tmp_path, text))
    sweep.run_sweep(spec, tmp_path / "out", progress=False, threads=1)
    (row,) = _rows(tmp_path / "out").values()
    assert row["steps"] == 50, row
