"""Contract: one short sweep run per documented status, each built to have that outcome, classified exactly."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import tomlkit

from cablesus import sweep
from cablesus.scenario import config

# The paper's scenario, and the hover equilibrium (plate level at z_d = 0, ball centred, cables
# vertical: for the default's symmetric attachment triangle the equilibrium tensions are vertical).
HOVER = {"o_p": [0.0, 0.0, 0.0], "v_p": [0.0, 0.0, 0.0], "R_p": np.eye(3).tolist(), "W_p": [0.0, 0.0, 0.0],
         "r_b": [0.0, 0.0], "v_b": [0.0, 0.0], **{f"q_{i}": [0.0, 0.0, 1.0] for i in range(3)},
         **{f"w_{i}": [0.0, 0.0, 0.0] for i in range(3)}}
BUDGET = 5e4  # simulation.max_steps_per_second of every run but the stalled one: no run can hang


def _singular_ball_position() -> list[float]:
    """The ball position at which cable 0 carries no vertical load at hover.

    Level plate at rest, ball at (-d, 0), attachments on a circle of radius a with x_0 = (a, 0, 0):
    the cables' vertical forces f_i balance the weight (f_0 + 2 f_1 = (m_p + m_b) g) and the ball's
    moment about the plate's y axis (a f_0 - a f_1 = -m_b g d), so f_0 = 0 at
    d = (m_p + m_b) a / (2 m_b).  The horizontal part of mu_0 is the share of the plate's commanded
    acceleration k4 r_b, made negligible with a small k4: |mu_0| vanishes to O(k4).
    """
    doc = config.default_document()
    att = np.array([q["attachment"] for q in doc["quadrotor"]])
    a = np.linalg.norm(att[0])
    assert np.allclose(att[:, 2], 0) and np.allclose(att[0], [a, 0, 0])
    assert np.allclose(np.linalg.norm(att, axis=1), a) and np.allclose(att.sum(axis=0), 0, atol=1e-12)
    m_p, m_b = doc["plate"]["mass"], doc["ball"]["mass"]
    return [-(m_p + m_b) * a / (2 * m_b), 0.0]


# name: (base scenario document, sweep section additions, the swept axis, t_final)
CASES = {
    # near hover, every error already inside the tolerances, cables taut: stays there
    "converged": ({"initial": {**HOVER, "r_b": [0.003, 0.0], "o_p": [0.0, 0.0, 0.005]}}, {},
                  {"key": "gains.k1", "values": [4.0]}, 0.2),
    # the paper's initial state makes some cable push at once (min tension about -3.7 N in the first
    # 0.2 s) while the sweep's tolerances are wide enough to count the run as converged
    "pushing": ({}, {"tolerances": {"attitude_deg": 179.0, "r_b": 10.0, "height": 10.0}},
              {"key": "gains.k1", "values": [4.0]}, 0.2),
    # the paper's scenario after 0.2 s: the ball is still metres from the centre, the plate ~100 deg off
    "not_converged": ({}, {}, {"key": "gains.k1", "values": [4.0]}, 0.2),
    # the cable loop without its time-scale margin (k7 = 100 instead of 900): the state blows up
    # within about 0.4 s
    "diverged": ({}, {}, {"key": "gains.k7", "values": [100.0]}, 1.0),
    # the ball where cable 0 would carry nothing: |mu_0| under the (physical) 1 mN threshold
    "singular": ({"initial": {**HOVER, "r_b": _singular_ball_position()}, "gains": {"k4": 1e-3},
                  "simulation": {"min_tension_command": 1e-3}}, {},
                 {"key": "gains.k1", "values": [4.0]}, 0.2),
    # a budget of 10 steps per simulated second: the first window of 2000 attempts (the paper's
    # scenario takes them in its first ~3.5 s) should have covered 200 s, so the run stalls
    "stalled": ({"simulation": {"max_steps_per_second": 10.0}}, {},
                {"key": "gains.k1", "values": [4.0]}, 5.0),
    # a sample that fails validation: a negative quadrotor mass
    "invalid": ({}, {}, {"key": "quadrotor[1].mass", "values": [-0.5]}, 0.2),
}


def _run(tmp_path: Path, name: str) -> dict:
    base, extra, axis, t_final = CASES[name]
    base = {k: dict(v) for k, v in base.items()}
    sim = base.setdefault("simulation", {})
    if "max_steps_per_second" in config.default_document()["simulation"]:
        sim.setdefault("max_steps_per_second", BUDGET)
    (tmp_path / "base.toml").write_text(tomlkit.dumps(base))
    section = {"method": "grid", "t_final": t_final, "batch": 1, **extra, "vary": [axis]}
    (tmp_path / "sweep.toml").write_text(tomlkit.dumps({"scenario": "base.toml", "sweep": section}))
    spec = sweep.load_spec(tmp_path / "sweep.toml")
    sweep.run_sweep(spec, tmp_path / "out", progress=False, threads=1)
    rows = pq.read_table(tmp_path / "out" / "runs").to_pylist()
    assert len(rows) == 1
    return rows[0]


def test_every_documented_status_has_a_case():
    documented = set(re.findall(r"^- ``(\w+)``", sweep.__doc__, re.M))
    assert documented and documented <= set(CASES), documented - set(CASES)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", list(CASES))
def test_run_is_classified_exactly(name, tmp_path):
    row = _run(tmp_path, name)
    _, _, axis, t_final = CASES[name]
    assert row["status"] == name, (row["status"], row["message"])
    if name == "invalid":
        assert row["message"].startswith(f"{axis['key']}: "), row["message"]
        return
    if name in ("diverged", "singular", "stalled"):  # stopped early, and says why
        assert row["message"].startswith(name) and row["t_end"] < t_final, row
    else:
        assert row["message"] == "" and row["t_end"] == pytest.approx(t_final), row
    assert row["converged"] == (name in ("converged", "pushing"))
    assert row["pushing"] == (row["min_tension"] < 0)
    if name == "converged":
        assert row["min_tension"] > 0 and math.isfinite(row["settle_time"])
    if name == "pushing":
        assert row["min_tension"] < -1.0
    if name == "singular":
        assert row["min_mu"] < 1e-3


def test_the_singular_case_has_a_vanishing_desired_tension():
    """The hand computation of _singular_ball_position against the controller: |mu_0| < 1 mN at x0."""
    from cablesus.model import loader

    sc = config.from_document(CASES["singular"][0])
    mu = np.asarray(loader.load("controller")(sc.x0, sc.p, sc.k)[2]).reshape(3, 3)
    norms = np.linalg.norm(mu, axis=1)
    assert norms[0] < 1e-3 < 1.0 < norms[1:].min(), norms


def test_every_status_has_its_own_colour():
    """The convergence map draws every status (a stalled run used to vanish from it)."""
    colours = [s.colour for s in sweep.RunStatus]
    assert len(set(colours)) == len(colours)
    documented = set(re.findall(r"^- ``(\w+)``", sweep.__doc__, re.M))
    assert documented <= {s.value for s in sweep.RunStatus}
