"""The taut/slack hybrid run (cablesus/run/hybrid.py, docs/slack.md).

Kinds of check: *independent reference* (a run whose cables stay taut equals
the rigid model's run), *property* (taut means distance = l and tension >= 0,
slack means distance <= l and tension 0; impacts lose energy) and *contract*
(outputs, one-line errors).  The plant itself is checked in test_slack.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import EXAMPLES

from cablesus import cli
from cablesus.run import simulate
from cablesus.scenario import config, values


def _slack(doc: dict) -> dict:
    return {**doc, "simulation": {**doc.get("simulation", {}), "cable_model": "slack"}}


def test_cables_that_stay_taut_give_the_rigid_trajectory():
    doc = values.read_toml(EXAMPLES / "clearance.toml")
    # both integrated tightly, so that what remains is the models' difference, not two step sequences'
    # (the slack state's extra rho, rho' change the error norm, hence the steps: 2.4e-8 apart at 1e-8)
    doc["simulation"].update(t_final=5.0, rtol=1e-10, atol=1e-10)
    rigid = simulate.run(config.from_document(doc))
    sc = config.from_document(_slack(doc))
    hybrid = simulate.run(sc)
    assert rigid.complete and hybrid.complete and hybrid.cables["cable_taut"].all()
    assert not [e for e in hybrid.events if e.kind in ("slack", "impact")]
    assert np.array_equal(hybrid.t, rigid.t)
    err = np.abs(hybrid.x - rigid.x) / np.maximum(1.0, np.abs(rigid.x))
    assert err.max() <= 1e-8, err.max()


@pytest.fixture(scope="module")
def paper_slack():
    sc = config.from_document(_slack({"simulation": {"t_final": 1.0}}))
    return sc, simulate.run(sc)


def test_paper_scenario_with_real_cables_reports_its_events(paper_slack):
    sc, traj = paper_slack
    kinds = [e.kind for e in traj.events]
    assert "slack" in kinds and "impact" in kinds
    impacts = [e for e in traj.events if e.kind == "impact"]
    for e in impacts:  # the numbers of the line are its data
        d = e.data
        assert f"kinetic energy lost {d['energy_lost']:.4g} J of {d['energy_before']:.4g} J" in e.message
        assert f"cable {d['cable']} snapped taut" in e.message and f"impact on cables {d['cables']}" in e.message
        assert len(d["impulses"]) == len(d["cables"]) and min(d["impulses"]) >= -1e-12
        # inelastic: never a gain, beyond the rounding of the energies involved (a near-zero impact loses
        # +-3e-11 J from one build to another: a fixed -1e-12 J bound sat inside that noise)
        assert d["energy_lost"] >= -1e-10 * d["energy_before"], d
    assert traj.complete or traj.stop_reason.startswith(("diverged", "singular", "chattering"))


def test_taut_and_slack_phases_obey_the_cable(paper_slack):
    sc, traj = paper_slack
    taut, dist, T = (traj.cables[k] for k in ("cable_taut", "distance", "cable_tension"))
    lengths = np.array([sc.layouts.p.unpack(sc.p)[f"l_{i}"][0] for i in range(sc.n)])
    assert (~taut).any() and taut.any()
    assert np.abs(dist[taut] - np.broadcast_to(lengths, dist.shape)[taut]).max() <= 1e-9
    assert T[taut].min() >= -1e-9 and np.all(T[~taut] == 0)
    assert (dist <= lengths + 1e-9).all()
    sig = simulate.signals(traj, sc)
    assert np.array_equal(sig["cable_tension"], T)


def test_trajectory_file_carries_the_cable_state(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[simulation]\ncable_model = "slack"\nt_final = 0.1\n')
    out = tmp_path / "s.npz"
    assert cli.main(["simulate", str(path), "--out", str(out), "--quiet"]) in (0, 1)
    data = np.load(out)
    assert data["cable_taut"].shape == data["distance"].shape == (len(data["t"]), 3)
    assert data["x"].shape[1] == 76  # x keeps its layout


@pytest.mark.parametrize("text, key, reason", [
    ('[simulation]\ncable_model = "rope"\n', "simulation.cable_model", "one of"),
    ('[simulation]\ncable_model = "slack"\n[initial]\ndistance = [1.2, 1.0, 1.0]\n', "initial.distance",
     "longer than its length"),
    ('[simulation]\ncable_model = "slack"\nintegrator = "rkmk4-fixed"\n', "simulation.integrator", "lie-dop853"),
])
def test_bad_cable_input_gets_one_line(tmp_path, capsys, text, key, reason):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert cli.main(["simulate", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and key in err and reason in err, err


def test_tension_only_springs_converge_to_the_hybrid_run():
    """The independent reference (tests/spring_reference.py): stiff tension-only springs under SciPy's Radau,
    over the paper's first 0.04 s (cable 1 slack throughout, cable 2 slack, an impact on cables 0 and 2 at
    0.029 s, cable 2 slack again).  The gap to the hybrid run falls as the springs stiffen (measured: 0.061,
    0.030, 0.012 for k = 1e4, 1e5, 1e6 N/m; the overdamped contact relaxes in 3 sqrt(m/k), so slowly)."""
    import spring_reference as sr
    from scipy.integrate import solve_ivp

    from cablesus.model import loader

    t_end = 0.04
    sc = config.from_document(_slack({"simulation": {"t_final": t_end, "rtol": 1e-10, "atol": 1e-10,
                                                     "record_dt": t_end}}))
    traj = simulate.run(sc)
    assert traj.complete and any(e.kind == "impact" for e in traj.events)
    n = sc.n
    hybrid_end = sr.pack(np.concatenate([traj.x[-1], traj.cables["distance"][-1], np.zeros(n)]), sc.p)
    compared = list(range(22)) + [22 + 18 * i + j for i in range(n) for j in range(3)]  # plate, ball, quad positions
    ctrl = loader.load("controller")
    y0 = sr.pack(np.concatenate([sc.x0, sc.distance0, np.zeros(n)]), sc.p)
    errors = []
    for k_spring in (1e4, 1e5, 1e6):
        def f(t, y, k_spring=k_spring):
            x, _ = sr.rigid_view(y, sc.p)
            return sr.rhs(y, sc.p, np.asarray(ctrl(x, sc.p, sc.k)[0]).ravel(), k_spring)

        sol = solve_ivp(f, (0, t_end), y0, method="Radau", rtol=1e-9, atol=1e-9)
        assert sol.status == 0
        errors.append(float(np.abs(sol.y[compared, -1] - hybrid_end[compared]).max()))
    assert errors[0] > 1.5 * errors[1] > 2.25 * errors[2], errors
    assert errors[2] < 0.3 * errors[0]
