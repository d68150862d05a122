"""Runs with rotors ([quadrotor.rotors]): every kind of run takes them, the file holds their keys, and the
records obey the rotor model of the specification, checked here from the records alone (an independent mixer,
the lag's rate, the rotors' range); the inputs they refuse.

Kinds of check: *contract* (the keys, their sizes, the one-line refusals) and *independent reference* (the
demand B^-1 [f; M] and the shortfall recomputed from the file's u and p with the geometry written out here, the
time constant estimated from the recorded thrusts and commands) and *regression* (the realistic team holds in
the crosswind, examples/scenarios/realistic_crosswind.toml).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import tomlkit

from cablesus import cli
from cablesus.output.events import DATA_KEYS, EventKind, runs
from cablesus.output.outputs import run_arrays
from cablesus.run import simulate
from cablesus.run.rotors import SATURATION_TOL
from cablesus.scenario import config

N = 3
ROTORS = {"arm": 0.17, "thrust_min": 0.0, "thrust_max": 5.0, "yaw_coefficient": 0.016, "time_constant": 0.03}
"""The realistic vehicle's rotors (examples/scenarios/realistic_*.toml)."""
VEHICLE = {"mass": 0.755, "inertia": [[0.0079, 0.0, 0.0], [0.0, 0.0079, 0.0], [0.0, 0.0, 0.0123]]}
GAINS = {"kR": 1.0, "kW": 0.16, "eps": 1.0, "k7": 36.0, "k8": 12.0}
DELTA = 1e-4  # N: the generated allocation's smoothing of every min, max and clamp (the specification)


def _rotation(axis: int, deg: float) -> list[list[float]]:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    j, k = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[j, j] = R[k, k] = c
    R[j, k], R[k, j] = -s, s
    return R.tolist()


def team(n: int = N, **rotors) -> dict:
    """The realistic team from a level plate at rest, the ball 8 cm out, the cables along their commands;
    quadrotor 0 rolled 20 degrees off its command and quadrotor 1 yawed 30 degrees off (their rotors saturate
    while they turn back, for about 0.1 s and 0.2 s), the others on theirs."""
    init = {"R_p": np.eye(3).tolist(), "W_p": [0.0, 0.0, 0.0], "r_b": [0.08, -0.05], "v_b": [0.0, 0.0],
            **{f"q_{i}": "commanded" for i in range(n)}, "R_0": _rotation(0, 20.0), "R_1": _rotation(2, 30.0)}
    return {"quadrotor": [{**VEHICLE, "rotors": {**ROTORS, **rotors}} for _ in range(n)], "gains": dict(GAINS),
            "initial": init, "simulation": {"t_final": 0.6, "record_dt": 1e-3}}


@pytest.fixture(scope="module")
def rigid():
    sc = config.from_document(team())
    traj = simulate.run(sc)
    return sc, traj, run_arrays(traj, simulate.signals(traj, sc), sc)


def _demand(u: np.ndarray, p: np.ndarray, sc) -> np.ndarray:
    """B^-1 [f_i; M_i] per quadrotor, from the specification's geometry (rotor j at arm (cos, sin)(pi/4 + j pi/2),
    spins +1, -1, +1, -1), read from p by the contract's names: (n, 4N)."""
    ps = sc.layouts.p.unpack(p)
    out = np.empty((len(u), 4 * sc.n))
    for i in range(sc.n):
        a, c = ps[f"rotor_arm_{i}"][0], ps[f"yaw_coefficient_{i}"][0]
        ang = math.pi / 4 + np.arange(4) * math.pi / 2
        B = np.vstack([np.ones(4), a * np.sin(ang), -a * np.cos(ang), c * np.array([1, -1, 1, -1])])
        out[:, 4 * i:4 * i + 4] = np.linalg.solve(B, u[:, 4 * i:4 * i + 4].T).T
    return out


def test_the_run_holds_the_rotor_keys(rigid):
    sc, traj, run = rigid
    n = len(run["t"])
    assert traj.complete and sc.rotors
    assert run["rotor_thrust"].shape == run["rotor_command"].shape == (n, 4 * N)
    assert run["saturated"].shape == (n, N) and run["saturated"].dtype == bool
    assert np.array_equal(run["rotor_thrust"][0], run["rotor_command"][0])  # the motors start as asked
    kinds = run["event_kind"].tolist()
    assert "saturated" in kinds
    for kind, data in zip(kinds, run["event_data"].tolist()):
        if kind == "saturated":
            assert tuple(json.loads(data)) == DATA_KEYS[EventKind.SATURATED]


def test_the_thrust_lags_its_command_by_the_time_constant(rigid):
    """df/dt = (command - f) / tau, read off the records: the least-squares tau of the recorded thrusts'
    differences against the midpoint rule of (command - f) is the scenario's."""
    _, _, run = rigid
    t, f, c = run["t"], run["rotor_thrust"], run["rotor_command"]
    df = np.diff(f, axis=0)
    gap = (c[1:] + c[:-1] - f[1:] - f[:-1]) / 2 * np.diff(t)[:, None]  # integral of (c - f) dt, midpoint rule
    tau = float((gap * gap).sum() / (gap * df).sum())
    assert tau == pytest.approx(ROTORS["time_constant"], rel=2e-3)
    assert np.abs(c - f).max() > 1.0 and np.ptp(f) > 2.0  # they move, and lag by newtons: a test of something


def test_without_a_lag_the_thrust_is_the_command():
    sc = config.from_document(team(time_constant=0.0), t_final=0.2)
    traj = simulate.run(sc)
    sig = simulate.signals(traj, sc)
    assert traj.complete and np.abs(sig["rotor_thrust"] - sig["rotor_command"]).max() == 0.0
    assert np.ptp(sig["rotor_command"], axis=0).max() > 0.1


def test_saturated_is_where_the_command_misses_the_demand(rigid):
    """The shortfall max_j |command_j - demand_j|, the demand recomputed from u and p by hand, against the
    file's saturated and its saturated events."""
    sc, _, run = rigid
    shortfall = np.abs(run["rotor_command"] - _demand(run["u"], run["p"], sc)).reshape(len(run["t"]), N, 4).max(2)
    clear = np.abs(shortfall - SATURATION_TOL) > 1e-6  # rounding decides within a hair of the threshold
    assert np.array_equal(run["saturated"][clear], (shortfall > SATURATION_TOL)[clear])
    assert run["saturated"].any() and not run["saturated"].all()  # both happen in this run
    intervals = sorted((json.loads(d)["quadrotor"], t0, json.loads(d)["t_end"])
                       for k, t0, d in zip(run["event_kind"], run["event_t"], run["event_data"]) if k == "saturated")
    t = run["t"]
    assert intervals == sorted((i, t[a], t[b]) for i in range(N) for a, b in runs(run["saturated"][:, i]))


def test_every_thrust_is_inside_the_rotors_range(rigid):
    sc, _, run = rigid
    lo, hi = ROTORS["thrust_min"], ROTORS["thrust_max"]
    for key in ("rotor_thrust", "rotor_command"):
        assert run[key].min() >= lo - DELTA and run[key].max() <= hi + DELTA, key
    demand = _demand(run["u"], run["p"], sc)
    assert demand.max() > hi + 0.1 or demand.min() < lo - 0.1  # the range is what holds them


@pytest.mark.parametrize("case", ["slack", "mpc", "mpc slack", "dop853", "rkmk4-fixed"])
def test_every_kind_of_run_takes_rotors(case):
    """The hybrid run, the predictive controller (rigid and slack) and the other integrators, each on the
    rotor closed loops: the rotor keys, the start at the command; SciPy's DOP853 and RK4 agree with the
    default integrator."""
    doc = team()
    if "slack" in case:
        doc["simulation"]["cable_model"] = "slack"
    if "mpc" in case:
        doc.update(controller={"kind": "mpc"}, reference={"position": [0.0, 0.0, 0.0]})
    if case in ("dop853", "rkmk4-fixed"):
        doc["simulation"]["integrator"] = case  # RK4 at the default dt = 1e-4 s
    sc = config.from_document(doc, t_final=0.15)
    traj = simulate.run(sc)
    sig = simulate.signals(traj, sc)
    assert traj.complete and traj.rotor_thrust.shape == (len(traj.t), 4 * N)
    assert sig["saturated"].shape == (len(traj.t), N)
    assert np.abs(sig["rotor_thrust"][0] - sig["rotor_command"][0]).max() < 1e-12
    if case in ("dop853", "rkmk4-fixed"):
        ref = simulate.run(config.from_document(team(), t_final=0.15))
        assert np.abs(traj.rotor_thrust[-1] - ref.rotor_thrust[-1]).max() < 1e-4
        assert np.abs(traj.x[-1] - ref.x[-1]).max() < 1e-5


def test_the_ideal_actuators_have_no_rotor_keys():
    sc = config.from_document({"simulation": {"t_final": 0.05}})
    traj = simulate.run(sc)
    run = run_arrays(traj, simulate.signals(traj, sc), sc)
    assert not sc.rotors and traj.rotor_thrust is None
    assert not {"rotor_thrust", "rotor_command", "saturated"} & set(run)


def test_linearize_refuses_rotors_in_one_line(tmp_path, capsys):
    path = tmp_path / "rotors.toml"
    path.write_text(tomlkit.dumps(team()))
    assert cli.main(["linearize", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "quadrotor[*].rotors: linearize takes the ideal actuators" in err


def test_a_sweep_with_rotors_takes_no_mismatch(tmp_path, capsys):
    (tmp_path / "base.toml").write_text(tomlkit.dumps(team()))
    (tmp_path / "sweep.toml").write_text('scenario = "base.toml"\n[sweep]\nmethod = "grid"\nt_final = 0.05\n'
                                         '[[sweep.mismatch]]\nkey = "ball.mass"\nvalues = [0.12]\n')
    code = cli.main(["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "out"), "--quiet",
                     "--threads", "1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "sweep.mismatch: a team with [quadrotor.rotors] takes no model mismatch yet" in err


def test_a_sweep_row_gives_the_seconds_its_rotors_saturate(rigid, tmp_path):
    """The sweep's ``saturated_time``: the seconds of the run in which some quadrotor saturates, as the run's
    own ``saturated`` records give them (here about 0.2 s: quadrotor 1 turning back 30 degrees); NaN for ideal
    actuators."""
    from cablesus import sweep

    sc, traj, run = rigid
    dt = np.diff(traj.t, append=traj.t[-1])
    want = float(dt[run["saturated"].any(axis=1)].sum())
    assert 0.05 < want < traj.t[-1] - 0.05  # the run saturates for part of the time: the figure can be wrong
    base = team()
    (tmp_path / "base.toml").write_text(tomlkit.dumps(base))
    ideal = {k: v for k, v in base.items()}
    ideal["quadrotor"] = [{key: val for key, val in q.items() if key != "rotors"} for q in base["quadrotor"]]
    (tmp_path / "ideal.toml").write_text(tomlkit.dumps(ideal))
    rows = {}
    for name in ("base", "ideal"):
        (tmp_path / f"{name}_sweep.toml").write_text(
            f'scenario = "{name}.toml"\n[sweep]\nmethod = "grid"\nt_final = {traj.t[-1]}\n'
            '[[sweep.vary]]\nkey = "initial.r_b[0]"\nvalues = [0.08]\n')
        out = tmp_path / f"{name}_out"
        assert cli.main(["sweep", str(tmp_path / f"{name}_sweep.toml"), "--out", str(out), "--quiet",
                         "--threads", "1"]) == 0
        rows[name] = sweep.read_results(out)
    assert rows["base"]["saturated_time"][0] == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert np.isnan(rows["ideal"]["saturated_time"][0])


def test_a_singular_start_with_rotors_keeps_their_keys():
    doc = team()
    doc["simulation"]["min_tension_command"] = 1000.0
    sc = config.from_document(doc)
    traj = simulate.run(sc)
    run = run_arrays(traj, simulate.signals(traj, sc), sc)
    assert not traj.complete and "singular tension command at t = 0 s" in traj.stop_reason
    assert run["rotor_thrust"].shape == (1, 4 * N) and run["saturated"].shape == (1, N)


def test_the_command_line_writes_the_rotors(tmp_path, capsys):
    """simulate --out --csv --plots with rotors: their columns in the CSV, their figure, their summary line."""
    path = tmp_path / "rotors.toml"
    path.write_text(tomlkit.dumps(team()))
    out, csv, plots = tmp_path / "run.npz", tmp_path / "run.csv", tmp_path / "plots"
    code = cli.main(["simulate", str(path), "--t-final", "0.2", "--out", str(out), "--csv", str(csv), "--plots",
                     str(plots), "--quiet"])
    stdout = capsys.readouterr().out
    assert code == 0 and "rotors: saturated" in stdout and "event: quadrotor 1 saturated" in stdout
    header = csv.read_text().splitlines()[0].split(",")
    names = [f"rotor_thrust_{i}[{j}]" for i in range(N) for j in range(4)]
    names += [f"rotor_command_{i}[{j}]" for i in range(N) for j in range(4)] + [f"saturated_{i}" for i in range(N)]
    assert header[-len(names):] == names
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    with np.load(out) as run:
        assert np.array_equal(table[:, -N:], run["saturated"].astype(float))
        assert np.array_equal(table[:, -len(names):-len(names) + 4 * N], run["rotor_thrust"])
    assert (plots / "rotor_thrusts.png").stat().st_size > 10000


REALISTIC = ["realistic_hold", "realistic_transport", "realistic_transport_four", "realistic_crosswind",
             "realistic_paper", "realistic_recover"]


@pytest.mark.parametrize("name", REALISTIC)
def test_the_realistic_examples_fly_the_realistic_vehicle(name):
    """Each realistic example: the vehicle of issue 24 on every quadrotor, with the same gains, and the
    controller it stands for (the paper's PFL for realistic_paper, the predictive one for the rest)."""
    from helpers import EXAMPLES

    sc = config.load(EXAMPLES / f"{name}.toml")
    ps, ks = sc.layouts.p.unpack(sc.p), sc.layouts.k.unpack(sc.k)
    assert sc.rotors and sc.n == (4 if name.endswith("four") else 3)
    for i in sc.layouts.quadrotors():
        assert ps[f"m_{i}"][0] == 0.755 and np.array_equal(ps[f"J_{i}"], np.diag([0.0079, 0.0079, 0.0123]))
        assert [ps[f"{k}_{i}"][0] for k in ("rotor_arm", "thrust_min", "thrust_max", "yaw_coefficient",
                                           "time_constant")] == [0.17, 0.0, 5.0, 0.016, 0.03]
    assert {g: ks[g][0] for g in ("kR", "kW", "eps", "k7", "k8")} == {"kR": 1.0, "kW": 0.2, "eps": 1.0, "k7": 64.0,
                                                                     "k8": 16.0}
    assert sc.control.kind == ("pfl" if name == "realistic_paper" else "mpc")
    if name == "realistic_recover":  # the thrust model from a tilted, spinning plate, the team level and hovering
        assert sc.control.mpc.model == "thrust"
        v = sc.layouts.x.unpack(sc.x0)
        assert all(np.array_equal(v[f"R_{i}"], np.eye(3)) and np.array_equal(v[f"q_{i}"], [0, 0, 1])
                   for i in sc.layouts.quadrotors())
        assert np.degrees(np.arccos(v["R_p"][2, 2])) > 25 and np.linalg.norm(v["W_p"]) > 1.0
    elif sc.control.kind == "mpc":  # the lead and the smooth command (docs/vehicles.md, the realistic gains)
        m = sc.control.mpc
        assert ks["k_lead"][0] == 2.0
        assert (m.command_bandwidth, m.accel_rate, m.angular_accel_rate, m.tension_rate, m.first_move,
                m.spin_weight) == (20.0, 5.0, 5.0, 10.0, 0.02, 1.0)


def test_the_realistic_team_holds_in_the_crosswind():
    """examples/scenarios/realistic_crosswind.toml, 10 s: the realistic team in a 5 m/s crosswind with drag holds
    the plate (issue 24's hold: |r_b| <= 0.01 m, attitude <= 1 degree, |o_p - o_d| <= 0.05 m, |v_p| <= 0.02 m/s)
    with every cable taut and no rotor saturated after the first second.  Its plan chooses the first command
    (the cables "commanded"), within [mpc] first_accel of rest; unbounded, the team fell at 2.9 s (measured)."""
    from helpers import EXAMPLES

    from cablesus.layout import rotation_angle_deg

    sc = config.load(EXAMPLES / "realistic_crosswind.toml")
    assert sc.control.mpc.first_accel == 0.1
    traj = simulate.run(sc)
    assert traj.complete, traj.stop_reason
    end = sc.layouts.x.unpack(traj.x[-1, :sc.layouts.x.size])
    assert np.linalg.norm(end["r_b"]) <= 0.01 and rotation_angle_deg(end["R_p"]) <= 1.0
    assert np.linalg.norm(end["o_p"]) <= 0.05 and np.linalg.norm(end["v_p"]) <= 0.02
    sig = simulate.signals(traj, sc)
    late = traj.t >= 1.0
    assert not sig["saturated"][late].any()
    assert sig["cable_tension"][late].min() >= 1.0
