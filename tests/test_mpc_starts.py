"""The predictive controller from starts it used to refuse (issue 24; docs/vehicles.md, "The planner from anywhere").

Kinds of check: *regression* (starts whose step size collapsed below 1e-9 s at t = 0: the team hovering with its
cables vertical and still under a tilted, spinning plate, rigid and slack cables; the paper's printed start,
its cables 80 degrees off their commands) and *property* (the first command is the one along the actual
cables, the plan's first move leads the command filter by at most [mpc] first_move, the filter starts bumpless
and as the planner predicts it, the planned commands are finite and inside their bounds).  Short runs: a few
seconds each.
"""

from __future__ import annotations

import numpy as np
import pytest

from cablesus.layout import command_size
from cablesus.mpc import planner
from cablesus.run import simulate
from cablesus.scenario import config


def _rotation(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


PRACTICAL = {"R_p": (_rotation([1.0, 0.4, 0.0], np.radians(35.0)) @ _rotation([0, 0, 1], 0.7)).tolist(),
             "W_p": [0.6, -0.9, 0.5], "r_b": [0.08, -0.06], "v_b": [0.0, 0.0],
             **{f"q_{i}": [0.0, 0.0, 1.0] for i in range(3)}, **{f"w_{i}": [0.0, 0.0, 0.0] for i in range(3)}}
"""One of issue 24's practical starts: the plate tilted 35 degrees and spinning at 1.2 rad/s, the ball 0.1 m out,
the team hovering with its cables vertical and still (each quadrotor along its command)."""


def _run(initial: dict, model: str, t_final: float = 0.3):
    doc = {"controller": {"kind": "mpc"}, "reference": {"position": [0.0, 0.0, 0.0]}, "initial": initial,
           "simulation": {"t_final": t_final, "cable_model": model}}
    sc = config.from_document(doc)
    return sc, simulate.run(sc)


def _first_move(traj, sc) -> float:
    """How far the second sample's target (the plan's first move) lies from the filter's output then (the
    driver's, at that sample's record)."""
    nv = command_size(sc.n)
    j = int(np.flatnonzero(np.isclose(traj.t, traj.mpc.t[1], rtol=0, atol=1e-12))[-1])
    return float(np.linalg.norm(traj.mpc.command[1] - traj.mpc.filter[j, :nv]))


@pytest.mark.parametrize("model", ["rigid", "slack"])
def test_vertical_still_cables_start_along_the_actual_cables(model):
    sc, traj = _run(PRACTICAL, model)
    assert traj.complete, traj.stop_reason
    log, nv = traj.mpc, command_size(sc.n)
    assert (log.status == 0).all()
    assert np.isfinite(log.command).all() and np.isfinite(traj.x).all()
    # the first target is the command whose desired tensions lie along the actual (vertical) cables: the
    # filter starts at rest on it, so the inner loops are asked for no cable error at t = 0
    _, v0 = planner.initial_command(sc, sc.x0, log.command[0])
    assert np.abs(log.command[0] - v0).max() <= 1e-8 * (1 + np.abs(v0).max())
    assert np.abs(log.filter[0, :nv] - v0).max() <= 1e-12 * (1 + np.abs(v0).max())
    C = log.filter[0].reshape(-1, nv)
    assert not C[1].any() and not C[4:].any()  # only the second and third derivatives move (bumpless_start)
    # the quadrotors start along their commands: no tilt to take back, so no second derivative
    assert np.abs(C[2]).max() <= 1e-9 * log.omega ** 2 * (1 + np.abs(v0).max())
    from cablesus.model import loader

    signals = loader.load("closed_loop_mpc_signals", family=sc.family)
    mu = np.asarray(signals.call({"x": sc.x0, "p": sc.p, "k": sc.k, "c": log.filter[0], "target": log.command[0],
                                  "omega": log.omega})["tension"]).reshape(sc.n, 3)
    assert np.abs(mu[:, :2]).max() <= 1e-9 * np.abs(mu).max() and (mu[:, 2] >= sc.control.mpc.tension_min - 1e-9).all()
    # the first sample holds it; the next leads the filter's output by at most [mpc] first_move
    assert _first_move(traj, sc) <= sc.control.mpc.first_move + 1e-6
    # every planned command inside the plan's bounds
    o = planner.solver(sc)[0].ocp
    U = log.command[:, :6]
    assert (np.abs(U[:, :3]) <= o.settings.U1_max + 1e-6).all() and (np.abs(U[:, 3:]) <= o.settings.U2_max + 1e-6).all()


@pytest.mark.parametrize("model", ["rigid", "slack"])
def test_the_papers_printed_start_runs(model):
    """The paper's start as printed (cables q_1 = q_2, 80 degrees off their commands; the plate vertical and
    spinning at 2.4 rad/s; the ball 1.41 m out): it used to stop at t = 0."""
    sc, traj = _run({}, model)
    assert traj.complete, traj.stop_reason
    assert (traj.mpc.status == 0).all() and np.isfinite(traj.mpc.command).all()
    assert _first_move(traj, sc) <= sc.control.mpc.first_move + 1e-6


def test_a_free_first_command_starts_within_first_accel_of_rest():
    """With every cable "commanded" the plan chooses its first command; [mpc] first_accel bounds that command's
    plate accelerations about rest (the paper's vertical, spinning plate: unbounded, the plan starts at several
    m/s^2 and rad/s^2), and the cables start along its tensions."""
    doc = {"controller": {"kind": "mpc"}, "reference": {"position": [0.0, 0.0, 0.0]},
           "initial": {f"q_{i}": "commanded" for i in range(3)}, "simulation": {"t_final": 0.1}}
    free = simulate.run(config.from_document(doc))
    bound = 0.25
    sc = config.from_document({**doc, "mpc": {"first_accel": bound}})
    traj = simulate.run(sc)
    assert free.complete and traj.complete, (free.stop_reason, traj.stop_reason)
    assert np.abs(free.mpc.command[0, :6]).max() > 4 * bound  # the bound binds here
    U0 = traj.mpc.command[0, :6]
    # inside the bound (HPIPM's interior point stops within 1e-5 of it), and on it: the bound is what binds
    assert bound * (1 - 1e-4) <= np.abs(U0).max() <= bound + 1e-9
    from cablesus.model import loader

    signals = loader.load("closed_loop_mpc_signals", family=sc.family)
    x0 = traj.x[0, :sc.layouts.x.size]  # the start as run: its cables set along the first command
    mu = np.asarray(signals.call({"x": x0, "p": sc.p, "k": sc.k, "c": traj.mpc.filter[0],
                                  "target": traj.mpc.command[0], "omega": traj.mpc.omega})["tension"]).reshape(3, 3)
    q = sc.layouts.x.unpack(x0)
    for i in range(3):  # each cable along its desired tension: no cable error at t = 0
        assert np.linalg.norm(np.cross(q[f"q_{i}"], mu[i] / np.linalg.norm(mu[i]))) <= 1e-9


def test_the_filter_model_is_the_generated_filter():
    """The planner's one-sample transition of the command filter (CommandFilter) against the generated closed
    loop's filter integrated by the compiled driver, from a state in motion."""
    from cablesus.driver_contract import Status
    from cablesus.layout import commanded_state
    from cablesus.run import integrate

    sc = config.from_document({"controller": {"kind": "mpc"}, "simulation": {"t_final": 0.02}})
    f = planner.CommandFilter(sc)
    rng = np.random.default_rng(3)
    nv, order = f.nv, f.order
    scale = (order / f.delay) ** np.arange(order)
    c = (0.1 * rng.normal(size=(order, nv)) * scale[:, None]).ravel()
    target = rng.normal(size=nv)
    x, _ = planner.initial_command(sc, sc.x0, np.zeros(nv))
    lay = commanded_state(sc.layouts.x, sc.n, order)
    res = integrate.integrate("closed_loop_mpc", [None, sc.p, sc.k, target, sc.control.mpc.command_bandwidth],
                              np.concatenate([x, c]), lay, method_name="lie-dop853", family=sc.family,
                              **{**sc.settings.driver(), "t_final": 1.0 / sc.control.mpc.rate, "rtol": 1e-12,
                                 "atol": 1e-12})
    assert res.status is Status.DONE
    got = f.ahead(c, target).reshape(order, nv) / scale[:, None]
    want = res.x[-1, sc.layouts.x.size:].reshape(order, nv) / scale[:, None]
    assert np.abs(got - want).max() <= 1e-8 * (1 + np.abs(want).max())


@pytest.mark.parametrize("steps", [1, 4])
def test_the_filter_target_is_held_or_ramped_over_each_sample(steps):
    """``[mpc] target_steps``: with 1 each sample's target is held over the sample (the default); with m > 1 the
    driver holds m steps ramping from the last sample's target to this one's, ending on it; and in both the
    planner's prediction of the filter one sample ahead (CommandFilter.ahead with the ramp) is the compiled
    driver's filter state at the next sample."""
    doc = {"controller": {"kind": "mpc"}, "reference": {"position": [0.0, 0.0, 0.0]},
           "mpc": {"target_steps": steps}, "simulation": {"t_final": 0.12, "record_dt": 7e-4}}
    sc = config.from_document(doc)
    traj = simulate.run(sc)
    assert traj.complete, traj.stop_reason
    log, f = traj.mpc, planner.CommandFilter(sc)
    ts = 1.0 / sc.control.mpc.rate
    for j in range(2, len(log.t) - 1):
        phase = (traj.t - log.t[j]) / (ts / steps)  # records on a step's boundary end one step, start the next
        inside = (traj.t > log.t[j]) & (traj.t < log.t[j + 1]) & (np.abs(phase - np.round(phase)) > 1e-6)
        want = f.ramp(log.command[j - 1], log.command[j])
        step = np.floor(phase[inside]).astype(int)
        assert np.abs(log.target[inside] - want[step]).max() <= 1e-12 * (1 + np.abs(want).max())
        if steps > 1:
            assert len({tuple(r) for r in log.target[inside]}) == steps  # each step its own target
        # the filter at the next sample as the planner predicts it from this one's
        at = np.flatnonzero(np.isclose(traj.t, log.t[j]))[0]
        nxt = np.flatnonzero(np.isclose(traj.t, log.t[j + 1]))[0]
        scale = np.repeat((f.order / f.delay) ** np.arange(f.order), f.nv)
        predicted = f.ahead(log.filter[at], log.command[j], log.command[j - 1] if steps > 1 else None)
        assert np.abs((predicted - log.filter[nxt]) / scale).max() <= 1e-6 * (1 + np.abs(log.filter[nxt] / scale).max())


def test_the_mpc_keys_reach_the_plan():
    """Each [mpc] key for real vehicles lands on its OCP setting, and none on another's (distinct values)."""
    sc = config.from_document({"controller": {"kind": "mpc"},
                               "mpc": {"accel_rate": 3.5, "angular_accel_rate": 7.25, "tension_rate": 11.5,
                                       "spin_weight": 0.85, "cable_rate": 0.65, "first_move": 0.0125,
                                       "target_steps": 3, "first_accel": 0.375}})
    s = planner.solver_settings(sc)
    assert (s.U1_rate_max, s.U2_rate_max, s.z_rate_max, s.w_W, s.cable_rate, s.first_accel) == \
        (3.5, 7.25, 11.5, 0.85, 0.65, 0.375)
    assert planner.solver_settings(config.from_document({"controller": {"kind": "mpc"}})).first_accel == np.inf
    f = planner.CommandFilter(sc)
    assert (f.first_move, f.steps) == (0.0125, 3)


def _starts_tool():
    """tools/mpc_starts.py, loaded by path (tools/ is not a package)."""
    import importlib.util

    from helpers import ROOT

    spec = importlib.util.spec_from_file_location("mpc_starts", ROOT / "tools" / "mpc_starts.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_starts_hover_level_unless_told_to_start_along_the_commands():
    """tools/mpc_starts.py's team hovers: each quadrotor level and at rest by default, "commanded" only when
    asked; an unknown choice is refused."""
    tool = _starts_tool()
    level, _ = tool.random_start("practical", 3, 3)
    commanded, _ = tool.random_start("practical", 3, 3, quads="commanded")
    for i in range(3):
        assert level[f"R_{i}"] == np.eye(3).tolist() and level[f"W_{i}"] == [0.0, 0.0, 0.0]
        assert f"R_{i}" not in commanded and f"W_{i}" not in commanded
        assert level[f"q_{i}"] == commanded[f"q_{i}"] == [0.0, 0.0, 1.0]
    assert level["R_p"] == commanded["R_p"] and level["W_p"] == commanded["W_p"]
    with pytest.raises(ValueError, match="quads"):
        tool.random_start("practical", 3, 3, quads="tilted")


def test_a_level_hovering_team_starts_bumpless():
    """The practical start with the team level and at rest (R_i = I, W_i = 0), not along its commands: a filter at
    rest would ask every quadrotor to tilt and turn at once; ``bumpless_start``'s derivatives put each thrust
    command along its quadrotor's axis (e_R = 0) and cut the attitude-rate error, within the size its weight
    allows; the run takes every sample."""
    from cablesus.model import loader

    initial = {**PRACTICAL, **{f"R_{i}": np.eye(3).tolist() for i in range(3)},
               **{f"W_{i}": [0.0, 0.0, 0.0] for i in range(3)}}
    sc, traj = _run(initial, "slack", 0.5)
    assert traj.complete, traj.stop_reason
    assert (traj.mpc.status == 0).all() and np.isfinite(traj.x).all()
    x0 = sc.x0
    assert all(np.array_equal(sc.layouts.x.unpack(x0)[f"R_{i}"], np.eye(3)) for i in range(3))
    nv, omega = command_size(sc.n), traj.mpc.omega
    C = traj.mpc.filter[0].reshape(-1, nv)
    v0 = C[0]
    signals = loader.load("closed_loop_mpc_signals", family=sc.family)

    def at(c):
        out = signals.call({"x": x0, "p": sc.p, "k": sc.k, "c": c.ravel(), "target": v0, "omega": omega})
        return (np.asarray(out["thrust"]).reshape(sc.n, 3), np.abs(np.asarray(out["e_R"])).max(),
                np.abs(np.asarray(out["e_W"])).max())

    rest = np.zeros_like(C)
    rest[0] = v0
    _, e_R_rest, e_W_rest = at(rest)
    u, e_R, e_W = at(C)
    assert e_R_rest > 0.05 and e_W_rest > 1.0  # at rest the filter asks a jump of these vehicles
    assert np.abs(u[:, :2]).max() <= 1e-9 * np.abs(u).max() and e_R <= 1e-9  # thrust along each (level) axis
    assert e_W < 0.5 * e_W_rest
    assert not C[1].any() and not C[4:].any()
    # the third derivative minimizes |e_W|^2 + (weight |v'''| / omega^3)^2 given the second: no step along any
    # direction lowers that cost (with no weight, or another, the minimizer moves and some step does)

    def cost(third):
        D = C.copy()
        D[3] = third
        out = signals.call({"x": x0, "p": sc.p, "k": sc.k, "c": D.ravel(), "target": v0, "omega": omega})
        return float(np.sum(np.asarray(out["e_W"]) ** 2) + np.sum((planner.BUMPLESS_WEIGHT * third / omega ** 3) ** 2))

    def gradient(third):  # the cost is quadratic in the third derivative: central differences are exact
        h = 1e-3 * omega ** 3
        return np.array([(cost(third + h * e) - cost(third - h * e)) / (2 * h) for e in np.eye(nv)])

    assert cost(C[3]) < cost(np.zeros(nv))
    assert np.abs(gradient(C[3])).max() <= 1e-6 * np.abs(gradient(np.zeros(nv))).max()
    # the driver starts from exactly that state, and the planner predicts the next sample from it
    assert np.array_equal(planner.bumpless_start(sc, x0, v0, C.shape[0]), C.ravel())
    _assert_predicted_first_sample(sc, traj)


def _assert_predicted_first_sample(sc, traj) -> None:
    """The planner's prediction of the filter one sample after the bumpless start (``Planner.begin``: its
    target held, or ramped over ``target_steps``) against the driver's filter at the second sample."""
    nv = command_size(sc.n)
    f = planner.CommandFilter(sc)
    j = int(np.flatnonzero(np.isclose(traj.t, traj.mpc.t[1], rtol=0, atol=1e-12))[-1])
    predicted = f.ahead(traj.mpc.filter[0], traj.mpc.command[0]).reshape(-1, nv)
    driven = traj.mpc.filter[j].reshape(-1, nv)
    scale = traj.mpc.omega ** np.arange(predicted.shape[0])[:, None] * (1 + np.abs(predicted[0]).max())
    assert np.abs((predicted - driven) / scale).max() <= 1e-7


def test_a_free_start_with_a_ramped_target_is_predicted():
    """Every cable "commanded" (the plan chooses the first command, as on the ball grid) with the filter's target
    ramped in four steps a sample: the first sample holds the command in force, so the driver's filter one sample
    on is the planner's prediction from the bumpless start."""
    initial = {**{f"q_{i}": "commanded" for i in range(3)}, "R_p": np.eye(3).tolist(), "W_p": [0.3, -0.2, 0.4],
               "r_b": [0.2, -0.1], "v_b": [0.0, 0.0]}
    doc = {"controller": {"kind": "mpc"}, "reference": {"position": [0.0, 0.0, 0.0]}, "initial": initial,
           "mpc": {"target_steps": 4}, "simulation": {"t_final": 0.1, "cable_model": "rigid"}}
    sc = config.from_document(doc)
    traj = simulate.run(sc)
    assert traj.complete, traj.stop_reason
    assert (traj.mpc.status == 0).all()
    _assert_predicted_first_sample(sc, traj)
