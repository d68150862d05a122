"""The rotor stage of the generated family (derive/rotors.py, docs/derivation.md "The rotor stage").

Kinds of check: *independent rule* (the generated, smoothed ``rotor_allocation`` against the specification's
exact rule (v3), written here in NumPy from the specification: far from the rule's switches to 1e-6, near
them within the smoothing's bound); *property* (a demand that fits passes untouched, v1's counterexample among
them; the commands' wrench is the demand's when nothing saturates; the priority: roll and pitch first, kept
whole by moving the collective while they fit, then the collective, then yaw);
*limit* (no saturation, tau -> 0: the rotor closed loop approaches the ideal one); *balance* (d/dt (T + U) is
the power of the applied wrench, rigid and slack) and *structure* (the lag's rate; every rotor closed loop is
its plant under the applied wrench, with the thrusts' rate and the command filter's).
"""

from __future__ import annotations

import numpy as np
import pytest

from cablesus.layout import K, layouts, rotor_state, slack_state
from cablesus.model import loader

N = 3
LAY = layouts(N)
NX, NR = LAY.x.size, 4 * N
DELTA = 1e-4  # N: the specification's smoothing of every min, max and clamp
E3 = np.array([0.0, 0.0, 1.0])

# -- the specification's rule, exactly, in NumPy ----------------------------------------------------------

ANGLES = np.pi / 4 + np.arange(4) * np.pi / 2
SPIN = np.array([1.0, -1.0, 1.0, -1.0])


def mixer(arm: float, c: float) -> np.ndarray:
    """B: [f; M] = B [f_0..f_3], rotor j at arm (cos, sin)(pi/4 + j pi/2), spin s_j."""
    return np.vstack([np.ones(4), arm * np.sin(ANGLES), -arm * np.cos(ANGLES), c * SPIN])


def exact_rule(fM: np.ndarray, lo: float, hi: float, arm: float, c: float,
               whole: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """(command, demand, margin): the specification's allocation (v3) for one quadrotor, and the distance of
    this demand from the rule's nearest switch that can act (a tie in a min or max, a clamp at its bound,
    |.| at 0), in N.  ``whole=False`` skips the specification's "a demand that fits passes untouched" and runs
    its steps."""
    Binv = np.linalg.inv(mixer(arm, c))
    f, M1, M2, M3 = fM
    demand = Binv @ fM
    d_rp, d_y = Binv @ [0.0, M1, M2, 0.0], Binv @ [0.0, 0.0, 0.0, M3]
    W, col = hi - lo, f / 4
    # 1. roll and pitch, scaled only when their spread cannot fit
    w = d_rp.max() - d_rp.min()
    r = W / max(w, W) * d_rp
    # 2. the collective they leave, and its error
    m_star = min(max(col, lo - r.min()), hi - r.max())
    e = abs(m_star - col)
    # 3. yaw in what is left: P raised, N lowered, each by y = |d_y_j| (the same for all four)
    P, Nn, y = d_y > 0, d_y < 0, np.abs(d_y).max()
    y_kept = min(y, (W - (r[P].max() - r[Nn].min())) / 2, (r[Nn] + col + e - lo).min(),
                 (hi - (col - e) - r[P]).min()) if P.any() else 0.0
    v = r + np.sign(d_y) * y_kept
    # 4. the collective
    low, high = lo - v.min(), hi - v.max()
    m = min(max(col, low), high)
    pre = m + v
    command = np.clip(pre, lo, hi)
    if whole and np.all((demand >= lo) & (demand <= hi)):
        command = demand
    # the switches: the spread filling the range, ties in the mins and maxes (of d_rp, of the pairs of r a
    # positive or a negative yaw compares, of v), the signed yaw g (d_y_j = s_j g) meeting its bounds, the
    # collective at its bounds and the final clamps
    g = d_y[0]
    sides = []  # (bound, its three terms) for g > 0 (P = {0, 2}) and g < 0 (P = {1, 3})
    for hi_p, lo_n in ((max(r[0], r[2]), min(r[1], r[3])), (max(r[1], r[3]), min(r[0], r[2]))):
        terms = [(W - (hi_p - lo_n)) / 2, lo_n + col + e - lo, hi - (col - e) - hi_p]
        sides.append((min(terms), terms))
    (up, up_terms), (down, down_terms) = sides
    gaps = [w - W, r[0] - r[2], r[1] - r[3], g - up, g + down, max(g, -down) - up, col - low,
            max(col, low) - high, *(pre - lo), *(pre - hi)]
    for vec in (d_rp, v):
        gaps += [vec[j] - vec[q] for j in range(4) for q in range(j)]
    # a bound's terms and the collective error e act only where g's clamp at that bound does (within FAR);
    # there e (|.| at 0 whenever c fits) and the collective terms' ties are switches too
    for (bound, (spread, low_n, high_p)), g_side in ((sides[0], g), (sides[1], -g)):
        if g_side - bound > -FAR:
            gaps += [spread - low_n, min(spread, low_n) - high_p]
            if min(low_n, high_p) - spread < FAR:
                gaps += [m_star - col, col - (lo - r.min()), max(col, lo - r.min()) - (hi - r.max())]
    return command, demand, float(min(abs(x) for x in gaps))


BOUND = 34.5 * DELTA
WRENCH_BOUND = 4 * BOUND  # on [f; M] = B command: |B|'s rows have entries of at most 1 (arm and c below 1 m)
"""|smoothed - exact| of any command: each smoothed op is 1-Lipschitz (in the largest of its arguments' errors)
and within DELTA / 2 of the exact one.  Along the rule, in units of DELTA: the spread of d_rp 1.5 + 1.5 = 3 (three
nested ops each way), max(w, W) 3.5, so k_rp errs by at most 3.5 DELTA / W and r_j = k_rp d_rp_j by 3.5
(|d_rp_j| <= max(w, W)); each pair's max or min 4, min r and max r 4.5, m* 5.5, e = |m* - c| 6; the yaw's
terms: the spread left (W - A) / 2 4, the collective ones 4 + 6 = 10, their min up (or down) 11; the yaw clamp
12, v 3.5 + 12 = 15.5, min and max of v 17, the collective clamp 18, m + v 33.5, the final clamp 34.5.  With
every op that acts at least FAR from its switch each errs by at most DELTA^2 / (4 FAR) instead, so the same
69 halves add to 69 DELTA^2 / (4 FAR) < 1e-6 (an op away from the path by FAR passes on its error times
O(DELTA^2 / FAR^2))."""
FAR = 0.18  # N: 0.1725 for the 1e-6 above plus the 34.5 DELTA by which the smoothed arguments may differ


def p_with(rotors: list[dict] | None = None, **common) -> np.ndarray:
    """The paper's p with rotor values per quadrotor (``rotors``) or common to all (``common``)."""
    vals = LAY.p.unpack(LAY.p.defaults())
    for i in range(N):
        for name, v in {**common, **((rotors or [{}] * N)[i])}.items():
            vals[f"{name}_{i}"] = np.array([v])
    return LAY.p.pack(vals)


def rotor_values(p: np.ndarray, i: int) -> tuple[float, ...]:
    vals = LAY.p.unpack(p)
    return tuple(float(vals[f"{name}_{i}"][0]) for name in ("thrust_min", "thrust_max", "rotor_arm", "yaw_coefficient"))


def allocate(u: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.asarray(v).ravel() for v in loader.load("rotor_allocation", "casadi")(u, p))


def random_rotors(rng: np.random.Generator) -> list[dict]:
    out = []
    for _ in range(N):
        lo = rng.choice([0.0, rng.uniform(0.0, 1.0)])
        out.append({"thrust_min": lo, "thrust_max": lo + rng.uniform(1.0, 8.0), "rotor_arm": rng.uniform(0.1, 0.3),
                    "yaw_coefficient": rng.uniform(0.005, 0.03)})
    return out


def random_demand(rng: np.random.Generator, p: np.ndarray) -> np.ndarray:
    """u = [f_i; M_i] in every regime: inside the rotors' range, at its edges and far beyond."""
    u = []
    for i in range(N):
        lo, hi, arm, c = rotor_values(p, i)
        scale = rng.choice([0.1, 0.5, 2.0])
        u += [rng.uniform(4 * lo - 2.0, 4 * hi + 2.0), *(rng.normal(size=2) * scale * arm * (hi - lo)),
              rng.normal() * scale * c * (hi - lo)]
    return np.array(u)


# -- the allocation -------------------------------------------------------------------------------------

def test_the_allocation_is_the_exact_rule_within_the_smoothing():
    rng = np.random.default_rng(24)
    far, near, worst_far, worst = 0, 0, 0.0, 0.0
    for _ in range(1000):  # about 1 in 24 far from every switch (v3 has more of them than v2)
        p = p_with(random_rotors(rng))
        u = random_demand(rng, p)
        command, demand, shortfall = allocate(u, p)
        for i in range(N):
            want, want_demand, margin = exact_rule(u[4 * i:4 * i + 4], *rotor_values(p, i))
            got = command[4 * i:4 * i + 4]
            assert np.abs(demand[4 * i:4 * i + 4] - want_demand).max() <= 1e-12 * max(1.0, np.abs(want_demand).max())
            assert shortfall[i] == pytest.approx(np.abs(got - demand[4 * i:4 * i + 4]).max(), abs=1e-12)
            err = np.abs(got - want).max()
            worst = max(worst, err)
            assert err <= BOUND, (u[4 * i:4 * i + 4], rotor_values(p, i), err)
            if margin >= FAR:
                far += 1
                worst_far = max(worst_far, err)
                assert err <= 1e-6, (u[4 * i:4 * i + 4], rotor_values(p, i), margin, err)
            else:
                near += 1
    # both sides sampled (a saturated rotor sits exactly at its bound, a switch: "far" is the unsaturated)
    assert far >= 100 and near >= 300, (far, near)
    assert worst > 1e-5  # near the switches the smoothing does act (measured: about 1.5 DELTA)
    print(f"allocation: {far} far, max error {worst_far:.1e} N; {near} near, max error {worst:.1e} N")


def test_the_allocation_at_its_switches_stays_within_the_bound():
    """Demands placed exactly on each switch of the rule: the collective at a bound, roll/pitch exactly
    filling the range, the yaw exactly filling the room."""
    lo, hi, arm, c = 0.0, 5.0, 0.17, 0.016
    p = p_with(thrust_min=lo, thrust_max=hi, rotor_arm=arm, yaw_coefficient=c)
    B = mixer(arm, c)
    cases = [np.array([4 * hi, 0.0, 0.0, 0.0]), np.array([4 * lo, 0.0, 0.0, 0.0]),  # collective at a bound
             B @ np.array([5.0, 0.0, 0.0, 5.0]) * [1, 1, 1, 0],  # roll/pitch exactly spanning [lo, hi]
             B @ np.array([2.5, 2.5, 2.5, 2.5]) + [0, 0, 0, c * 4 * 2.5]]  # yaw exactly filling the room
    for fM in cases:
        command = allocate(np.tile(fM, N), p)[0][:4]
        want, _, margin = exact_rule(fM, lo, hi, arm, c)
        assert margin <= 1e-12
        assert np.abs(command - want).max() <= BOUND


def test_the_wrench_of_the_commands_is_the_demand_where_nothing_saturates():
    """Where the rule leaves the demand whole (no clamp, scale or move acts), away from its switches."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(350):
        p = p_with(random_rotors(rng))
        u = random_demand(rng, p)
        command = allocate(u, p)[0]
        for i in range(N):
            lo, hi, arm, c = rotor_values(p, i)
            want, demand, margin = exact_rule(u[4 * i:4 * i + 4], lo, hi, arm, c)
            if margin >= FAR and np.abs(want - demand).max() <= 1e-12:
                checked += 1
                wrench = mixer(arm, c) @ command[4 * i:4 * i + 4]
                assert np.abs(wrench - u[4 * i:4 * i + 4]).max() <= 1e-6
    assert checked >= 50


def test_priority_yaw_is_cut_before_roll_and_pitch_and_the_collective():
    lo, hi, arm, c = 0.0, 5.0, 0.17, 0.016
    B = mixer(arm, c)
    p = p_with(thrust_min=lo, thrust_max=hi, rotor_arm=arm, yaw_coefficient=c)
    fM = np.array([10.0, 0.15, -0.1, 0.2])  # roll/pitch fit (spread 1.04 N around 2.5 N); the yaw (3.1 N) cannot
    command = allocate(np.tile(fM, N), p)[0][:4]
    wrench = B @ command
    # the cut yaw takes a rotor to its bound (the final clamp's switch): within the smoothing's bound
    assert np.abs(wrench[1:3] - fM[1:3]).max() <= WRENCH_BOUND  # roll and pitch whole
    assert wrench[0] == pytest.approx(fM[0], abs=WRENCH_BOUND)  # v3: the collective kept whole (v2: 9.17 N)
    assert 0.55 * fM[3] < wrench[3] < 0.7 * fM[3]  # the yaw cut to what they leave (1.98 of 3.125 N), same sign
    assert command.max() == pytest.approx(hi, abs=BOUND)
    assert np.abs(command - exact_rule(fM, lo, hi, arm, c)[0]).max() <= BOUND
    # the collective at the top of the range leaves no room for yaw: v2 gave (5, 3, 5, 3), 4 N of thrust for it
    d = np.array([6.0, 4.0, 6.0, 4.0])
    command = allocate(np.tile(B @ d, N), p)[0][:4]
    assert np.abs(command - 5.0).max() <= BOUND
    assert np.abs(exact_rule(B @ d, lo, hi, arm, c)[0] - 5.0).max() <= 1e-12


def test_a_demand_that_fits_passes_untouched():
    """The specification's first sentence, with no branch of its own in the derivation: the steps leave a
    demand inside [lo, hi]^4 whole (exactly, in NumPy), and the smoothed rule within its bound (1e-6 far from
    the switches).  Among them v1's counterexample, which v1 changed by up to 0.2 N."""
    rng = np.random.default_rng(240)
    far, worst_far, worst = 0, 0.0, 0.0
    for _ in range(300):
        rotors = random_rotors(rng)
        p = p_with(rotors)
        d = []
        for i in range(N):
            lo, hi = rotors[i]["thrust_min"], rotors[i]["thrust_max"]
            d_i = rng.uniform(lo, hi, 4)
            edge = rng.random(4) < 0.15  # some rotors exactly at a bound
            d_i[edge] = rng.choice([lo, hi], size=edge.sum())
            d.append(d_i)
        u = np.concatenate([mixer(r["rotor_arm"], r["yaw_coefficient"]) @ d_i for r, d_i in zip(rotors, d)])
        command = allocate(u, p)[0]
        for i in range(N):
            lo, hi, arm, c = rotor_values(p, i)
            steps, demand, margin = exact_rule(u[4 * i:4 * i + 4], lo, hi, arm, c, whole=False)
            assert np.abs(demand - d[i]).max() <= 1e-12 * max(1.0, hi)
            assert np.abs(steps - demand).max() <= 1e-12 * max(1.0, hi)  # v3's steps keep it whole
            err = np.abs(command[4 * i:4 * i + 4] - demand).max()
            worst = max(worst, err)
            assert err <= BOUND, (d[i], rotor_values(p, i), err)
            if margin >= FAR:
                far += 1
                worst_far = max(worst_far, err)
                assert err <= 1e-6, (d[i], rotor_values(p, i), margin, err)
    assert far >= 100, far
    print(f"fitting demands: {far} far, max error {worst_far:.1e} N; all {3 * 300}, max error {worst:.1e} N")
    # v1's counterexample: f/4 = 0.6 N, d_rp = (0, 0.8, 0, -0.8) N, y = -0.5 N (v1 gave (0.3, 2.1, 0.3, 0.5) N)
    lo, hi, arm, c = 0.0, 5.0, 0.17, 0.016
    d = np.array([0.1, 1.9, 0.1, 0.3])
    fM = mixer(arm, c) @ d
    assert np.allclose(np.linalg.inv(mixer(arm, c)) @ [0.0, *fM[1:3], 0.0], [0.0, 0.8, 0.0, -0.8])
    p = p_with(thrust_min=lo, thrust_max=hi, rotor_arm=arm, yaw_coefficient=c)
    command, _, shortfall = allocate(np.tile(fM, N), p)
    assert np.abs(exact_rule(fM, lo, hi, arm, c, whole=False)[0] - d).max() <= 1e-12
    assert np.abs(command[:4] - d).max() <= 1e-6 and shortfall[0] <= 1e-6  # 0.1 N from its nearest switch
    print(f"v1's counterexample: |command - demand| {np.abs(command[:4] - d).max():.1e} N")


def test_priority_roll_and_pitch_move_the_collective_while_they_fit():
    lo, hi, arm, c = 0.0, 5.0, 0.17, 0.016
    B = mixer(arm, c)
    p = p_with(thrust_min=lo, thrust_max=hi, rotor_arm=arm, yaw_coefficient=c)
    fM = B @ np.array([4.5 + 1.0, 4.5 + 1.0, 4.5 - 1.0, 4.5 - 1.0])  # f/4 = 4.5: the roll pushes rotors past hi
    command = allocate(np.tile(fM, N), p)[0][:4]
    wrench = B @ command
    assert np.abs(wrench[1:] - fM[1:]).max() <= WRENCH_BOUND  # roll (and zero pitch, yaw) whole
    assert wrench[0] == pytest.approx(4 * (hi - 1.0), abs=WRENCH_BOUND)  # the collective lowered just enough
    assert command.max() == pytest.approx(hi, abs=BOUND)
    # too wide to fit: scaled to span the range exactly, their ratio kept
    fM = np.array([10.0, 1.2, 0.6, 0.0])  # spread 7.5 N
    command = allocate(np.tile(fM, N), p)[0][:4]
    wrench = B @ command
    assert command.max() - command.min() == pytest.approx(hi - lo, abs=2 * BOUND)
    assert wrench[1] / wrench[2] == pytest.approx(2.0, rel=1e-3)  # the direction of the roll/pitch moment kept
    assert np.abs(command - exact_rule(fM, lo, hi, arm, c)[0]).max() <= BOUND


# -- the closed loops -----------------------------------------------------------------------------------

def _fn(name: str):
    return loader.load(name, "casadi")


def _axis(b3: np.ndarray) -> np.ndarray:
    b3 = b3 / np.linalg.norm(b3)
    b2 = np.cross(b3, [1.0, 0.0, 0.0])
    b2 /= np.linalg.norm(b2)
    return np.column_stack([np.cross(b2, b3), b2, b3])


def gentle(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, k): near hover with each cable along its mu_i and each thrust axis along its u_i, under gains whose
    inner loops are slow (eps = 1): demands well inside the default rotors' range."""
    rng = np.random.default_rng(seed)
    kv = K.unpack(K.defaults())
    kv.update(eps=np.array([1.0]), k7=np.array([20.0]), k8=np.array([8.0]))
    k = K.pack(kv)
    vals = {"o_p": rng.normal(scale=0.02, size=3), "v_p": rng.normal(scale=0.02, size=3), "R_p": np.eye(3),
            "W_p": rng.normal(scale=0.02, size=3), "r_b": rng.normal(scale=0.02, size=2),
            "v_b": rng.normal(scale=0.02, size=2)}
    for i in range(N):
        vals.update({f"q_{i}": E3, f"w_{i}": np.zeros(3), f"R_{i}": np.eye(3), f"W_{i}": np.zeros(3)})
    signals, p = _fn("closed_loop_signals"), LAY.p.defaults()
    mu = np.asarray(signals(LAY.x.pack(vals), p, k)[4]).reshape(N, 3)
    for i in range(N):
        vals[f"q_{i}"] = mu[i] / np.linalg.norm(mu[i])
    thrust = np.asarray(signals(LAY.x.pack(vals), p, k)[3]).reshape(N, 3)
    for i in range(N):
        vals[f"R_{i}"] = _axis(thrust[i])
    return LAY.x.pack(vals), k


def at_command(x: np.ndarray, p: np.ndarray, k: np.ndarray) -> np.ndarray:
    """[x; rotor_thrust] with every rotor at its command (the runtime's start)."""
    u = np.asarray(_fn("closed_loop_signals")(x, p, k)[2]).ravel()
    return np.concatenate([x, allocate(u, p)[0]])


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_without_saturation_the_rotor_loop_at_its_command_is_the_ideal_loop(tau):
    p = p_with(time_constant=tau)
    for seed in range(3):
        x, k = gentle(seed)
        xr = at_command(x, p, k)
        out = _fn("closed_loop_rotors_signals")(xr, p, k)
        assert np.asarray(out[6]).max() < 1e-6  # shortfall: nothing saturates
        got = np.asarray(_fn("closed_loop_rotors")(xr, p, k)[0]).ravel()
        want = np.asarray(_fn("closed_loop")(x, p, k)).ravel()
        assert np.abs(got[:NX] - want).max() <= 1e-6 * np.abs(want).max()
        assert np.abs(got[NX:]).max() <= 1e-6  # the thrusts at their commands do not move
        assert np.abs(np.asarray(out[0]).ravel() - got).max() == 0.0  # the signals' xdot is the loop's


def _rk4(f, y: np.ndarray, dt: float, steps: int) -> np.ndarray:
    for _ in range(steps):
        k1 = f(y)
        k2 = f(y + dt / 2 * k1)
        k3 = f(y + dt / 2 * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def test_as_the_lag_vanishes_the_rotor_loop_approaches_the_ideal_one():
    """Unsaturated, from the rotors at their commands: after 30 ms the state differs from the ideal loop's by
    O(tau) (the thrusts trail their commands by about tau times the commands' rate)."""
    x, k = gentle(1)
    dt, steps = 1e-4, 300
    ideal = _rk4(lambda y: np.asarray(_fn("closed_loop")(y, LAY.p.defaults(), k)).ravel(), x, dt, steps)
    errors = []
    loop = _fn("closed_loop_rotors")
    for tau in (4e-3, 2e-3, 1e-3):
        p = p_with(time_constant=tau)
        end = _rk4(lambda y, p=p: np.asarray(loop(y, p, k)[0]).ravel(), at_command(x, p, k), dt, steps)
        assert np.asarray(_fn("closed_loop_rotors_signals")(end, p, k)[6]).max() < 1e-6  # still unsaturated
        errors.append(np.abs(end[:NX] - ideal).max())
    print("tau 4, 2, 1 ms: max |x - x_ideal| after 30 ms", errors)
    assert errors[0] > 1e-9  # the lag is felt
    assert 1.6 < errors[0] / errors[1] < 2.4 and 1.6 < errors[1] / errors[2] < 2.4  # first order in tau


def test_the_lag_moves_each_thrust_toward_its_command():
    rng = np.random.default_rng(3)
    x, k = gentle(2)
    taus = [0.02, 0.0, 0.05]  # quadrotor 1 without lag
    p = p_with([{"time_constant": t} for t in taus])
    thrusts = rng.uniform(0.5, 4.5, NR)
    out = _fn("closed_loop_rotors_signals")(np.concatenate([x, thrusts]), p, k)
    xdot, command, applied, u_applied = (np.asarray(out[j]).ravel() for j in (0, 3, 4, 5))
    u = np.asarray(out[2]).ravel()
    assert np.array_equal(command, allocate(u, p)[0])
    for i, tau in enumerate(taus):
        s = slice(4 * i, 4 * i + 4)
        if tau > 0:
            assert np.allclose(xdot[NX:][s], (command[s] - thrusts[s]) / tau, rtol=1e-12, atol=1e-12)
            assert np.array_equal(applied[s], thrusts[s])
        else:
            assert np.array_equal(xdot[NX:][s], np.zeros(4)) and np.array_equal(applied[s], command[s])
        assert np.allclose(u_applied[s], mixer(0.17, 0.016) @ applied[s], rtol=1e-12, atol=1e-12)
    plant = np.asarray(_fn("full_dynamics")(x, u_applied, p)).ravel()
    assert np.abs(xdot[:NX] - plant).max() <= 1e-12 * np.abs(plant).max()  # the plant gets the applied wrench
    tension = np.asarray(_fn("cable_tension")(x, u_applied, p)).ravel()
    assert np.allclose(np.asarray(out[10]).ravel(), tension, rtol=1e-12, atol=1e-12)


def _ddt(fn, y: np.ndarray, ydot: np.ndarray, h: float = 1e-6) -> float:
    return (fn(y + h * ydot) - fn(y - h * ydot)) / (2 * h)


def _power(x: np.ndarray, u: np.ndarray, p: np.ndarray, rho_dot=None, rho=None) -> float:
    """The power of the thrusts f_i R_i e3 at each quadrotor's velocity and of the moments M_i at W_i."""
    s, ps = LAY.x.unpack(x), LAY.p.unpack(p)
    total = 0.0
    for i in range(N):
        length = ps[f"l_{i}"][0] if rho is None else rho[i]
        v = s["v_p"] + s["R_p"] @ np.cross(s["W_p"], ps[f"x_{i}"]) + length * np.cross(s[f"w_{i}"], s[f"q_{i}"])
        if rho_dot is not None:
            v = v + rho_dot[i] * s[f"q_{i}"]
        total += u[4 * i] * (s[f"R_{i}"] @ E3) @ v + u[4 * i + 1:4 * i + 4] @ s[f"W_{i}"]
    return total


@pytest.mark.parametrize("seed", range(3))
def test_energy_rate_is_the_power_of_the_applied_wrench(seed):
    """Saturated or not, lagging or not: the plant's d/dt (T + U) (the generated ``energy``) is the power of the
    rotors' wrench, not of the controller's."""
    rng = np.random.default_rng(50 + seed)
    x, k = gentle(seed)
    p = p_with(random_rotors(rng), time_constant=0.03)
    xr = np.concatenate([x, rng.uniform(0.0, 6.0, NR)])  # thrusts away from their commands
    out = _fn("closed_loop_rotors_signals")(xr, p, k)
    xdot, u, u_applied = (np.asarray(out[j]).ravel() for j in (0, 2, 5))
    energy = _fn("energy")

    def total(y):
        return float(sum(np.asarray(v).item() for v in energy(y, p)))

    rate, power = _ddt(total, x, xdot[:NX]), _power(x, u_applied, p)
    assert rate == pytest.approx(power, rel=1e-6, abs=1e-6)
    assert abs(_power(x, u, p) - power) > 1e-3  # the controller's own wrench would not balance it


@pytest.mark.parametrize("seed", range(2))
def test_slack_rotor_loop_energy_and_its_taut_mode(seed):
    rng = np.random.default_rng(70 + seed)
    x, k = gentle(seed)
    p = p_with(random_rotors(rng), time_constant=0.03)
    lengths = np.array([LAY.p.unpack(p)[f"l_{i}"][0] for i in range(N)])
    thrusts = rng.uniform(0.0, 6.0, NR)
    slack_loop = _fn("closed_loop_slack_rotors")
    # all taut at rho = l: the rigid rotor loop
    xs = np.concatenate([x, lengths, np.zeros(N), thrusts])
    got = np.asarray(slack_loop(xs, p, k, np.ones(N))[0]).ravel()
    want = np.asarray(_fn("closed_loop_rotors")(np.concatenate([x, thrusts]), p, k)[0]).ravel()
    ns = slack_state(N).size
    assert np.abs(got[:NX] - want[:NX]).max() <= 1e-9 * np.abs(want).max()
    assert np.abs(got[NX:ns]).max() <= 1e-9 and np.array_equal(got[ns:], want[NX:])
    # cable 0 slack, moving: the energy's rate is still the power of the applied wrench
    taut = np.array([0.0, 1.0, 1.0])
    rho, rho_dot = lengths * [0.8, 1.0, 1.0], np.array([0.3, 0.0, 0.0])
    xs = np.concatenate([x, rho, rho_dot, thrusts])
    xdot = np.asarray(slack_loop(xs, p, k, taut)[0]).ravel()
    u_applied = np.asarray(_fn("closed_loop_rotors_signals")(np.concatenate([x, thrusts]), p, k)[5]).ravel()
    energy = _fn("slack_energy")

    def total(y):
        return float(sum(np.asarray(v).item() for v in energy(y, p)))

    rate = _ddt(total, xs[:ns], xdot[:ns])
    assert rate == pytest.approx(_power(x, u_applied, p, rho_dot, rho), rel=1e-6, abs=1e-6)
    assert np.array_equal(xdot[ns:], want[NX:])  # the thrusts' rate does not depend on the cables


def test_the_predictive_rotor_loops_are_their_plants_under_the_applied_wrench():
    rng = np.random.default_rng(11)
    x, k = gentle(0)
    p = p_with(random_rotors(rng), time_constant=0.02)
    signals = _fn("closed_loop_mpc_signals")
    m = signals.size_in("target")[0]
    c = np.concatenate([rng.normal(scale=0.3, size=m), 0.1 * rng.normal(size=signals.size_in("c")[0] - m)])
    target, omega = rng.normal(scale=0.3, size=m), 8.0
    thrusts = rng.uniform(0.0, 6.0, NR)
    xr = np.concatenate([x, thrusts])
    ideal = signals(x, p, k, c, target, omega)
    out = _fn("closed_loop_mpc_rotors_signals")(xr, p, k, c, target, omega)
    u, command, u_applied = (np.asarray(out[j]).ravel() for j in (2, 3, 5))
    assert np.array_equal(u, np.asarray(ideal[2]).ravel())  # the controller is the predictive one's
    assert np.array_equal(command, allocate(u, p)[0])
    rate = (command - thrusts) / 0.02
    c_rate = np.asarray(ideal[-1]).ravel()
    plant = np.asarray(_fn("full_dynamics")(x, u_applied, p)).ravel()
    scale = np.abs(plant).max()
    got = np.asarray(_fn("closed_loop_mpc_rotors")(np.concatenate([xr, c]), p, k, target, omega)[0]).ravel()
    assert rotor_state(LAY.x, N).size + c.size == got.size
    assert np.abs(got[:NX] - plant).max() <= 1e-12 * scale
    assert np.allclose(got[NX:NX + NR], rate, rtol=1e-12, atol=1e-9) and np.array_equal(got[NX + NR:], c_rate)
    assert np.array_equal(np.asarray(out[0]).ravel(), got[:NX + NR]) and np.array_equal(np.asarray(out[-1]).ravel(),
                                                                                         c_rate)
    # slack: cable 2 slack
    ns, taut = slack_state(N).size, np.array([1.0, 1.0, 0.0])
    lengths = np.array([LAY.p.unpack(p)[f"l_{i}"][0] for i in range(N)])
    xs = np.concatenate([x, lengths * [1.0, 1.0, 0.9], [0.0, 0.0, -0.2]])
    got = np.asarray(_fn("closed_loop_slack_mpc_rotors")(np.concatenate([xs, thrusts, c]), p, k, taut, target,
                                                         omega)[0]).ravel()
    want, _ = (np.asarray(v).ravel() for v in _fn("slack_dynamics")(xs, u_applied, p, taut))
    assert np.abs(got[:ns] - want).max() <= 1e-12 * np.abs(want).max()
    assert np.allclose(got[ns:ns + NR], rate, rtol=1e-12, atol=1e-9) and np.array_equal(got[ns + NR:], c_rate)


def test_any_n_rotor_allocation():
    """The family for N = 4 allocates each quadrotor by the same rule (the layout's rotors of quadrotor 3)."""
    from cablesus.model.family import family_dir

    n = 4
    lay = layouts(n)
    fn = loader.load("rotor_allocation", "casadi", family=family_dir(n))
    rng = np.random.default_rng(4)
    vals = lay.p.unpack(lay.p.defaults())
    vals.update(thrust_max_3=np.array([3.0]), rotor_arm_3=np.array([0.25]))
    p = lay.p.pack(vals)
    for _ in range(20):
        u = np.concatenate([[rng.uniform(0, 14)], rng.normal(scale=0.3, size=2), [rng.normal(scale=0.03)]] * n)
        command = np.asarray(fn(u, p)[0]).ravel()
        for i in range(n):
            lo, hi = 0.0, 3.0 if i == 3 else 5.0
            want = exact_rule(u[4 * i:4 * i + 4], lo, hi, 0.25 if i == 3 else 0.17, 0.016)[0]
            assert np.abs(command[4 * i:4 * i + 4] - want).max() <= BOUND
