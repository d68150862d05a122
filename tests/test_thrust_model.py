"""The predictive controller's thrust model (``[mpc] model = "thrust"``, docs/vehicles.md).

Independent: the plan's rates and tensions against tests/reference.py's plant (the quadrotors at an attitude
whose thrust axis is F_i / |F_i|, and at another with the same axis: the rates depend on the thrust vector
alone); the generated attitude loops tracking F against the paper's law (35) written here in NumPy, its
feedforward by central differences along F's ramp.  Property: the plan's step ramps F exactly, its approximate
sensitivities are within what their doc claims of the exact ones, the direction's tangent map stays on S^2 and
inverts to first order.  Closed loop: the realistic team from a tilted, spinning plate with its cables vertical
(a start on which the command model falls) is held inside the rotors' range; bad [mpc] values get one line.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import reference as ref
import samples
from helpers import ROOT, gains

from cablesus.layout import K, P, X
from cablesus.model import loader
from cablesus.mpc import thrust
from cablesus.mpc.ocp import MPCSettings
from cablesus.mpc.rti import tangent_maps
from cablesus.scenario.values import ScenarioError

N = 3
PLAN = thrust.plan_state(N)


def rel(a, b) -> float:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


def hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def vee(S):
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def axis_rotation(b3: np.ndarray, yaw: float) -> np.ndarray:
    """A rotation with third column b3/|b3|, turned by ``yaw`` about it."""
    b3 = b3 / np.linalg.norm(b3)
    c = np.cross(b3, [1.0, 0, 0]) if abs(b3[0]) < 0.9 else np.cross(b3, [0, 1.0, 0])
    c1 = c / np.linalg.norm(c)
    c2 = np.cross(b3, c1)
    return np.column_stack([np.cos(yaw) * c1 + np.sin(yaw) * c2, -np.sin(yaw) * c1 + np.cos(yaw) * c2, b3])


def plan_sample(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(plant x, plan state s, p): a random state, its thrust vectors F_i each within 60 degrees of e3."""
    rng = np.random.default_rng(7000 + seed)
    x, p = samples.state(rng), samples.params(rng)
    F = []
    for _ in range(N):
        d = rng.normal(size=3) * 0.4 + np.r_[0, 0, 1.0]
        F.append(rng.uniform(3.0, 20.0) * d / np.linalg.norm(d))
    return x, thrust.plan_start(N, x, np.concatenate(F)), p


def plant_at(x: np.ndarray, F: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """The plant's state and input with each quadrotor's thrust axis along F_i (turned by yaw about it)."""
    v = X.unpack(x)
    u = []
    for i in range(N):
        Fi = F[3 * i:3 * i + 3]
        v[f"R_{i}"] = axis_rotation(Fi, yaw * (i + 1))
        u += [np.linalg.norm(Fi), 0.0, 0.0, 0.0]
    return X.pack(v), np.array(u)


@pytest.mark.parametrize("seed", range(8))
def test_the_plan_rates_are_the_reference_plant_under_the_thrust_vectors(seed):
    """The plan's rates and tensions are tests/reference.py's full dynamics and cable tensions with each
    quadrotor's thrust |F_i| along F_i, at two attitudes of the same thrust axis (yaw 0.3 and 2.1 about it)."""
    x, s, p = plan_sample(seed)
    F = s[PLAN.slice("F")]
    rate, tension = (np.asarray(v).ravel() for v in thrust.model_rates(N)(s, p))
    front = [f.name for f in PLAN if f.name != "F"]
    for yaw in (0.3, 2.1):
        xq, u = plant_at(x, F, yaw)
        xd = X.unpack(ref.full_dynamics(xq, u, p))
        assert rel(rate, np.concatenate([np.ravel(xd[name]) for name in front])) <= 1e-10
        assert rel(tension, ref.cable_tension(xq, u, p)) <= 1e-10


def test_the_plan_step_ramps_the_thrust_exactly_and_integrates_the_rest():
    """F(dt) = F + d exactly; the rest agrees with a fine RK4 of the reference rates under the same ramp."""
    x, s, p = plan_sample(0)
    d = np.random.default_rng(3).normal(size=3 * N)
    dt = 0.01  # (random states move fast: RK4's own error at 0.05 s is 2e-6 here)
    s1 = np.asarray(thrust.plan_step(N, dt)(s, d, p)).ravel()
    assert np.array_equal(s1[PLAN.slice("F")], s[PLAN.slice("F")] + d)
    rates = thrust.model_rates(N)

    def f(state):
        return np.r_[np.asarray(rates(state, p)[0]).ravel(), d / dt]

    fine, h = s.copy(), dt / 200
    for _ in range(200):
        k1 = f(fine)
        k2 = f(fine + h / 2 * k1)
        k3 = f(fine + h / 2 * k2)
        k4 = f(fine + h * k3)
        fine = fine + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert rel(s1, fine) <= 1e-8


def test_the_approximate_sensitivities_are_near_the_exact_ones():
    """The QP's (A, B) of the thrust model (``thrust.step_jacobian``: the model's Jacobian frozen at the node's
    midpoint) against the exact derivatives of the RK4 step on 40 random states, as its doc states them:
    max |A - A_exact| / max |A| a median of at most 8 % and at most 22 %, for B 1.5 % and 4 % (the Jacobian
    frozen at the node's start, or a sign slip, gives tens of percent)."""
    sc_p = np.asarray(P.defaults(), float)
    ocp = thrust.build_ocp(N, MPCSettings(model="thrust"), sc_p)
    xs, ws = ca.SX.sym("x", ocp.nx), ca.SX.sym("w", ocp.nw)
    step = ocp.step(xs, ws, sc_p)
    exact = ca.Function("j", [xs, ws], [ca.jacobian(step, xs), ca.jacobian(step, ws)])
    ea, eb = [], []
    for seed in range(40):
        rng = np.random.default_rng(500 + seed)
        s = thrust.plan_start(N, samples.state(rng), thrust.hover_thrust(N, sc_p))
        s[PLAN.slice("o_p")] = 0.0
        s[PLAN.slice("v_p")] = rng.normal(size=3) * 0.5
        for i in range(N):
            q = np.r_[0, 0, 1.0] + rng.normal(size=3) * 0.2
            q /= np.linalg.norm(q)
            s[PLAN.slice(f"q_{i}")], s[PLAN.slice(f"w_{i}")] = q, np.cross(q, rng.normal(size=3) * 0.5)
        s[PLAN.slice("W_p")] = rng.normal(size=3)
        w = np.r_[rng.normal(size=3 * N), np.zeros(ocp.nw - 3 * N)]
        A, B = (np.array(m) for m in exact(s, w))
        Aa, Ba = (np.array(m) for m in ocp.step_jacobian(s, w, sc_p))
        ea.append(np.abs(Aa - A).max() / np.abs(A).max())
        eb.append(np.abs(Ba - B).max() / np.abs(B).max())
    assert np.median(ea) <= 0.08 and max(ea) <= 0.22
    assert np.median(eb) <= 0.015 and max(eb) <= 0.04


def test_the_direction_tangent_map_stays_on_the_sphere_and_inverts():
    plus, minus, basis = tangent_maps(PLAN)
    _, s, _ = plan_sample(1)
    rng = np.random.default_rng(11)
    d = rng.normal(size=PLAN.tangent_size) * 1e-3
    moved = np.asarray(plus(s, d)).ravel()
    sl = PLAN.slice("q_0")
    assert abs(np.linalg.norm(moved[sl]) - 1.0) <= 1e-14
    back = np.asarray(minus(moved, s)).ravel()
    q = s[sl]
    off = sum(f.tangent_size for f in PLAN.fields[:PLAN.names.index("q_0")])  # q_0's tangent coordinates
    dq = d[off:off + 3]
    # its part across q, to first order: the rest is O(|d|^2)
    assert np.abs(back[off:off + 3] - (dq - q * q.dot(dq))).max() <= np.linalg.norm(dq) ** 2
    E = np.asarray(basis(s))
    assert np.abs(E @ d - (moved - s)).max() <= 1e-5


@pytest.mark.parametrize("seed", range(6))
def test_the_thrust_loop_is_the_attitude_law_tracking_the_ramp(seed):
    """closed_loop_thrust_signals: u from (35) written here, R_d(F) the paper's, W_d and dW_d by central
    differences of R_d along F + t F_rate; xdot the reference plant under that u; c_rate = F_rate."""
    rng = np.random.default_rng(900 + seed)
    x, p, k = samples.state(rng), samples.params(rng), gains(rng)
    F = np.concatenate([rng.uniform(3, 15) * (np.r_[0, 0, 1.0] + 0.3 * rng.normal(size=3)) for _ in range(N)])
    dF = rng.normal(size=3 * N) * 4.0
    out = loader.load("closed_loop_thrust_signals").call({"x": x, "p": p, "k": k, "c": F, "F_rate": dF})
    kv, pv, xv = K.unpack(k), P.unpack(p), X.unpack(x)
    kR, kW, eps = (float(kv[name][0]) for name in ("kR", "kW", "eps"))
    h = 1e-5
    u = []
    for i in range(N):
        Fi, dFi = F[3 * i:3 * i + 3], dF[3 * i:3 * i + 3]

        def Rd(t, Fi=Fi, dFi=dFi):
            v = Fi + t * dFi
            return ref.desired_attitude(v / np.linalg.norm(v))

        def Wd(t):
            return vee(Rd(t).T @ (Rd(t + h) - Rd(t - h)) / (2 * h))

        R_d, W_d, dW_d = Rd(0.0), Wd(0.0), (Wd(1e-4) - Wd(-1e-4)) / 2e-4
        R, W, J = xv[f"R_{i}"], xv[f"W_{i}"], pv[f"J_{i}"].reshape(3, 3)
        e_R = 0.5 * vee(R_d.T @ R - R.T @ R_d)
        e_W = W - R.T @ R_d @ W_d
        M = (-kR / eps ** 2 * e_R - kW / eps * e_W + np.cross(W, J @ W)
             - J @ (hat(W) @ R.T @ R_d @ W_d - R.T @ R_d @ dW_d))
        u += [np.linalg.norm(Fi), *M]
    assert rel(out["u"], u) <= 1e-6
    assert rel(out["xdot"], ref.full_dynamics(x, np.array(u), p)) <= 1e-6
    assert np.array_equal(np.asarray(out["c_rate"]).ravel(), dF)
    assert float(out["min_mu"]) == pytest.approx(min(np.linalg.norm(F.reshape(N, 3), axis=1)), rel=1e-12)


def _realistic(seed: int, t_final: float, **mpc):
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    import mpc_starts

    from cablesus.scenario.config import from_document
    from cablesus.scenario.values import read_toml

    base = read_toml(ROOT / "examples" / "scenarios" / "realistic_hold.toml")
    base["mpc"] = {**base["mpc"], "model": "thrust", **mpc}
    initial, _ = mpc_starts.random_start("practical", seed, N)
    return mpc_starts, from_document(mpc_starts.document(base, initial, "slack", t_final))


def test_the_thrust_model_holds_the_realistic_team_from_a_tilted_spinning_plate():
    """tools/mpc_starts.py's practical start 5 (plate 12.5 degrees, 0.59 rad/s, the team level with its cables
    vertical) on the realistic team (5 N rotors, 30 ms lag, slack cables), where the command model falls
    (docs/vehicles.md): held at 4 s, no quadrotor saturated after 1 s, every rotor inside its range, every
    cable taut after 1 s, and the plan's thrust vectors inside the rotors' collective range."""
    from cablesus.run import simulate

    starts, sc = _realistic(5, 4.0)
    traj = simulate.run(sc)
    ok, figures = starts.held(traj, sc)
    assert ok, figures
    assert starts.saturated_after(traj, sc) == 0.0
    sig = simulate.signals(traj, sc)
    pv = P.unpack(sc.p)
    assert sig["rotor_command"].min() >= float(pv["thrust_min_0"][0]) - 1e-3
    assert sig["rotor_command"].max() <= float(pv["thrust_max_0"][0]) + 1e-3
    assert sig["cable_tension"][traj.t > 1.0].min() > 0.5
    assert (traj.mpc.status == 0).all()
    F = traj.mpc.command.reshape(len(traj.mpc.t), N, 3)
    assert np.linalg.norm(F, axis=2).max() <= 4 * float(pv["thrust_max_0"][0])


@pytest.mark.parametrize("key, value, says", [
    ("model", "bogus", "mpc.model"), ("thrust_headroom", 0.6, "mpc.thrust_headroom"),
    ("tilt_max", 95.0, "mpc.tilt_max"), ("solver", "ipopt", "mpc.solver")])
def test_bad_thrust_settings_get_one_line(key, value, says):
    from cablesus.scenario.config import from_document

    doc = {"controller": {"kind": "mpc"}, "reference": {"position": [0.0, 0.0, 0.0]},
           "mpc": {"model": "thrust", key: value}}
    with pytest.raises(ScenarioError) as err:
        from_document(doc)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_a_thrust_run_writes_the_trajectory_file(tmp_path):
    """``cablesus simulate`` on examples/scenarios/realistic_recover.toml (the thrust model), 0.3 s: the file holds
    every key the viewer needs; its ``tension`` (the plan model's t_i q_i under the F in force) is the actual
    tension along each cable at t = 0, where every quadrotor flies its F exactly (level, F_i along e3)."""
    from cablesus import cli
    from cablesus.output.view import REQUIRED

    out = tmp_path / "run.npz"
    assert cli.main(["simulate", str(ROOT / "examples" / "scenarios" / "realistic_recover.toml"), "--t-final", "0.3",
                     "--out", str(out)]) == 0
    run = np.load(out)
    assert set(REQUIRED) <= set(run.files)
    n_rec = len(run["t"])
    assert run["tension"].shape == (n_rec, 3 * N) and run["mpc_status"].size == 15
    x0 = X.unpack(run["x"][0][:X.size])
    actual = np.concatenate([run["cable_tension"][0][i] * x0[f"q_{i}"] for i in range(N)])
    assert rel(run["tension"][0], actual) <= 1e-6


def test_a_plan_without_an_upper_thrust_bound_solves():
    """Ideal actuators: |F_i| has no upper bound (its rows' lower bound is -inf).  The QP takes such a row as
    unbounded (-BIG), so the first real-time iteration from the paper's start succeeds; with the -inf passed on,
    HPIPM returned NaN at every sample and the plan was never applied (measured before the mend)."""
    from cablesus.mpc import planner
    from cablesus.mpc.thrust_loop import initial_thrust
    from cablesus.scenario.config import from_document

    sc = from_document({"controller": {"kind": "mpc"}, "reference": {"position": [0.0, 0.0, 0.0]},
                        "mpc": {"model": "thrust"}})
    rti = planner.solver(sc)[0]
    assert np.isinf(rti.ocp.lh).any()
    s0 = thrust.plan_start(N, sc.x0, initial_thrust(sc, sc.x0))
    X, W = rti.initial_guess(s0)
    r = rti.step(s0, sc.p, np.zeros((9, rti.ocp.settings.nodes + 1)), X, W)
    assert r.success and np.isfinite(r.w0).all() and np.isfinite(r.X).all()


def test_the_cost_is_about_the_rest_state_in_the_known_wind():
    """``thrust.equilibrium``: in still air the hover share with vertical cables, exactly; in
    realistic_crosswind.toml's 5 m/s wind the plan's model at that rest state (plate level, ball centred) has every
    acceleration 0 to 1e-8, each quadrotor upwind of its attachment (the plate's drag pulls on the cables) and each
    thrust leaning into the wind."""
    from cablesus.scenario.config import load

    still = load(ROOT / "examples" / "scenarios" / "realistic_hold.toml")
    F, q = thrust.equilibrium(N, still.p)
    assert np.array_equal(F, thrust.hover_thrust(N, still.p)) and np.array_equal(q, np.tile([0.0, 0, 1], N))
    sc = load(ROOT / "examples" / "scenarios" / "realistic_crosswind.toml")
    F, q = thrust.equilibrium(N, sc.p)
    s = thrust.plan_start(N, sc.x0, F)
    rest = {"o_p": np.zeros(3), "v_p": np.zeros(3), "R_p": np.eye(3).ravel(), "W_p": np.zeros(3), "r_b": np.zeros(2),
            "v_b": np.zeros(2)}
    for name, value in rest.items():
        s[PLAN.slice(name)] = value
    for i in range(N):
        s[PLAN.slice(f"q_{i}")], s[PLAN.slice(f"w_{i}")] = q[3 * i:3 * i + 3], 0.0
    rate = np.asarray(thrust.model_rates(N)(s, sc.p)[0]).ravel()
    assert np.abs(rate).max() <= 1e-8
    wind = P.unpack(sc.p)["wind"]
    assert all(np.dot(q[3 * i:3 * i + 3], wind) < 0 < np.dot(-F[3 * i:3 * i + 3], wind) for i in range(N))
