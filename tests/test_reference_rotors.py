"""Independent reference: the generated rotor stage (issue 24) against tests/reference.py.

tests/reference.py's mixer, desaturation by priority and motor lag were written from the shared
specification of the rotor model, without reading derive/; it implements the exact (hard) rule, v3 of
the specification (roll/pitch; the collective m* they leave and its error e; yaw into the room left
with a collective within e of f/4; then the collective; a demand that fits passes untouched, and yaw
costs the collective no more than roll/pitch did). The generated rule smooths every min, max and clamp
(delta = 1e-4 N on forces, 1e-4 on the gains), so it is compared

* far from the rule's switches (every gap between the two sides of a min, max or clamp >= FAR,
  ``reference.Allocation.margin`` and ``gain_margin``) to 1e-6 N (a saturated command always has a
  rotor on the guard clamp's switch, so these are demands that fit);
* everywhere, at the switches themselves too, within :func:`smoothing_bound`, a bound derived
  from delta (its docstring);
* every demand that fits, v1's counterexample among them, passed untouched to 1e-6 N; v2's example
  d = (6, 4, 6, 4) N on [0, 5] keeps its thrust, (5, 5, 5, 5) within the bound;
* the demand (linear) and everything downstream of the actual thrusts (the plant, the tensions,
  the wrench) to rounding (1e-12 .. 1e-9 relative), since no smoothing lies on that path.

The closed loops (``closed_loop_rotors(_signals)``, ``closed_loop_slack_rotors``) are compared with
the reference plant driven by the wrench of the reference's thrusts, the controller's u taken from
the generated ``controller`` at the base state (the reference controller has no feedforward); their
rotor rates (command - thrust)/tau within the bound over tau. N = 3 (generated/) and N = 4 (derived
on first use, 10-20 s). Tests skip, with the reason, while a function is not in the manifest.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import reference as ref
import samples
from helpers import gains, yaw_all_or_nothing

from cablesus.layout import command_size, layouts, rotor_state, slack_state
from cablesus.model import artifacts, loader
from cablesus.model.family import family_dir

DELTA = 1e-4      # the specification's smoothing width on forces (N)
DELTA_K = 1e-4    # ... and on the gains k_rp, k_y
FAR = 0.05        # N (forces) and dimensionless (yaw ratios): "far from every switch"
FAR_TOL = 1e-6    # N, the generated rule there (delta^2 / (4 FAR) = 5e-8 per smoothed operation)
SPIN = np.array([1.0, -1.0, 1.0, -1.0])


@pytest.fixture(scope="module", params=[3, 4])
def n(request):
    return request.param


def family(n: int):
    return None if n == 3 else family_dir(n)


def generated(name: str, n: int):
    """The generated ``name`` of the N = n family, or a skip saying why it is not there."""
    if name not in artifacts.manifest(artifacts.family_root(family(3))).get("functions", {}):
        pytest.skip(f"{name} is not generated yet (not in generated/manifest.json)")
    return loader.load(name, family=family(n))


def rel(a, b) -> float:
    a, b = np.ravel(np.asarray(a, float)), np.ravel(np.asarray(b, float))
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1.0))


def col(v) -> np.ndarray:
    return np.asarray(v, dtype=float).ravel()


# ---------------------------------------------------------------------------
# problems
# ---------------------------------------------------------------------------
def random_rotors(rng, tau=None) -> ref.Rotors:
    lo = rng.choice([0.0, rng.uniform(0.0, 1.0)])
    return ref.Rotors(arm=rng.uniform(0.1, 0.3), thrust_min=lo, thrust_max=lo + rng.uniform(1.0, 8.0),
                      yaw_coefficient=rng.uniform(0.005, 0.03),
                      time_constant=rng.choice([0.0, rng.uniform(0.01, 0.1)]) if tau is None else tau)


def with_tables(p: np.ndarray, rots, n: int) -> np.ndarray:
    """The layout's p with quadrotor i's rotor table replaced by rots[i] (set by name)."""
    lay = layouts(n).p
    vals = lay.unpack(p)
    for i, r in enumerate(rots):
        for name, v in zip(ref.ROTOR_FIELDS, r):
            vals[f"{name}_{i}"] = v
    return lay.pack(vals)


def demand_for(rng, rot: ref.Rotors, gentle: bool = False):
    """(f, M) whose per-rotor demand has its collective in [lo - S/3, hi + S/3] (S = hi - lo) and its
    roll/pitch and yaw parts from small (nothing saturates) to twice S; ``gentle``: the collective in
    the middle half of the range and small moments (mostly nothing saturates)."""
    S = rot.thrust_max - rot.thrust_min
    if gentle:
        c = rng.uniform(rot.thrust_min + S / 4, rot.thrust_max - S / 4)
        alpha, beta = 0.05 * S * rng.normal(size=2)
        y = 0.03 * S * rng.normal()
    else:
        c = rng.uniform(rot.thrust_min - S / 3, rot.thrust_max + S / 3)
        alpha, beta = rng.choice([0.05, 0.3, 0.6, 1.0]) * S * rng.normal(size=2)
        y = rng.choice([0.02, 0.2, 0.5, 1.0]) * S * rng.normal()
    w = ref.mixer(rot) @ (c + np.array([alpha, beta, -alpha, -beta]) + y * SPIN)
    return float(w[0]), w[1:4]


def on_a_switch(rng, rot: ref.Rotors, which: int):
    """(f, M) exactly on one of the rule's (v3) switches, where a smoothed min or max is furthest from it,
    the demand d = c + d_rp + y s with d_rp = (alpha, beta, -alpha, -beta) (P = {0, 2} for y > 0, so
    max_P d_rp = |alpha|, min_N d_rp = -|beta|; for y < 0 the other way round):
    0 the collective at its upper bound (the highest rotor at hi), 1 at its lower bound, 2 roll/pitch
    spanning exactly W = hi - lo, 3 the yaw exactly filling the spread beside them (the spread W: the
    collective pinned, L = U), 4 no yaw (the sets' switch), 5 |alpha| = |beta| (two rotors tie for the
    largest roll/pitch demand), 6 roll/pitch spanning more than W and yaw more than the room (every
    stage active, L = U), 7 alpha = 0 (the max over P ties), 8 the yaw exactly at the N term (an N rotor
    at lo with the collective at f/4 + e, e = 0), 9 exactly at the P term (a P rotor at hi, e = 0),
    10 f/4 exactly at m*'s upper bound (r's highest rotor at hi, e = 0: e's kink), 11 roll/pitch raising
    the collective (f/4 below m*, e > 0) and the yaw exactly at the P term, using the window:
    hi - (f/4 - e) - max_P r = y (the final collective f/4 - e)."""
    lo, hi = rot.thrust_min, rot.thrust_max
    S = hi - lo
    B = ref.mixer(rot)
    c = rng.uniform(lo + 0.3 * S, hi - 0.3 * S)
    alpha, beta = 0.1 * S * rng.normal(size=2)
    y = 0.05 * S * rng.normal()
    if which == 2:
        alpha, beta = S / 2, 0.2 * S * rng.uniform(-1, 1)
    elif which == 4:
        y = 0.0
    elif which == 5:
        beta = alpha
    elif which == 6:
        alpha, beta = rng.uniform(0.55, 1.0) * S * rng.choice([-1, 1]), 0.3 * S * rng.uniform(-1, 1)
        y = rng.uniform(0.5, 1.0) * S * rng.choice([-1, 1])
    elif which == 7:
        alpha = 0.0
    elif which == 11:  # roll large enough that the P term, not the spread, is the least (y > 0: P = {0, 2})
        alpha, beta, y = 0.4 * S * rng.choice([-1, 1]), 0.05 * S * rng.uniform(-1, 1), 1.0
    room = (S - abs(alpha) - abs(beta)) / 2  # W less P's max against N's min, halved (roll/pitch fit here)
    if which == 3:
        y = room * rng.choice([-1, 1])
    sign = 1.0 if y >= 0 else -1.0
    p_max, n_min = (abs(alpha), -abs(beta)) if sign > 0 else (abs(beta), -abs(alpha))
    r = np.array([alpha, beta, -alpha, -beta])
    if which == 8:
        y = sign * rng.uniform(0.05, 0.2) * S
        c = lo + abs(y) - n_min
    elif which == 9:
        y = sign * rng.uniform(0.05, 0.2) * S
        c = hi - abs(y) - p_max
    elif which == 10:
        c = hi - r.max()
    elif which == 11:  # P term 0.2 S + 2 e <= 0.26 S, below the spread's 0.275 S and the N term's 0.35 S
        e = rng.uniform(0.01, 0.03) * S
        c = lo - r.min() - e  # m* = lo - min r, e above f/4
        y = hi - (c - e) - p_max
    v = r + y * SPIN
    if which == 0:
        c = hi - v.max()
    elif which in (1, 3):
        c = lo - v.min()
    w = B @ (c + r + y * SPIN)
    return float(w[0]), w[1:4]


SWITCHES = 12


def smoothed_gap_error(gap: float, delta: float) -> float:
    """How far a smoothed min or max, (a + b -+ sqrt((a - b)^2 + delta^2))/2, is from the exact one when
    its arguments are ``gap`` apart: (sqrt(gap^2 + delta^2) - gap)/2, at most delta/2 (gap = 0) and at
    most delta^2 / (4 gap)."""
    g = max(float(gap), 0.0)
    return (np.hypot(g, delta) - g) / 2


def smoothed_op_error(a: float, b: float, e_a: float, e_b: float, delta: float, pick=max) -> float:
    """A bound on |smoothed pick(a', b') - pick(a, b)| for arguments a', b' within e_a, e_b of a, b.

    The smoothed min or max has partial derivatives in [0, 1] summing to 1, the one of the argument
    the exact rule does not pick at most (1 - g / sqrt(g^2 + delta^2))/2 while that argument stays g
    on its side; between (a, b) and (a', b') it stays at least g' = |a - b| - e_a - e_b on it, if
    g' > 0 (else it may cross, and its weight reach 1). So the arguments' errors pass as at most
    max(e_a, e_b), and as at most e_picked + that weight times e_other; then add the smoothing's own
    error at (a, b), :func:`smoothed_gap_error`."""
    e_p, e_o = (e_a, e_b) if pick(a, b) == a else (e_b, e_a)
    g = abs(a - b)
    g2 = g - e_a - e_b
    weight = (1 - g2 / np.hypot(g2, delta)) / 2 if g2 > 0 else 1.0
    return min(max(e_a, e_b), e_p + weight * e_o) + smoothed_gap_error(g, delta)


def smoothed_set_error(vals, err, delta: float, pick=max) -> float:
    """A bound for pick over a set whose entries are each within ``err`` (one number, or one per entry):
    pairwise operations in any order, as a chain (((v0, v1), v2), v3) of any permutation or as a tree
    ((va, vb), (vc, vd)) of any pairing, the largest bound."""
    vals = [float(v) for v in np.ravel(vals)]
    errs = [float(e) for e in np.broadcast_to(np.asarray(err, dtype=float), (len(vals),))]

    def chain(idx):
        val, e = vals[idx[0]], errs[idx[0]]
        for i in idx[1:]:
            e, val = smoothed_op_error(val, vals[i], e, errs[i], delta, pick), pick(val, vals[i])
        return e

    worst = max(chain(order) for order in itertools.permutations(range(len(vals))))
    if len(vals) == 4:
        for (a, b), (c, d) in (((0, 1), (2, 3)), ((0, 2), (1, 3)), ((0, 3), (1, 2))):
            tree = smoothed_op_error(pick(vals[a], vals[b]), pick(vals[c], vals[d]), chain((a, b)), chain((c, d)),
                                     delta, pick)
            worst = max(worst, tree)
    return worst


def smoothed_clamp_error(x: float, lo: float, hi: float, e_x: float, e_lo: float, e_hi: float, delta: float) -> float:
    """clamp(x, lo, hi) smoothed in either order, min(max(x, lo), hi) or max(min(x, hi), lo): the larger bound."""
    e1 = smoothed_op_error(x, lo, e_x, e_lo, delta, max)
    one = smoothed_op_error(max(x, lo), hi, e1, e_hi, delta, min)
    e2 = smoothed_op_error(x, hi, e_x, e_hi, delta, min)
    two = smoothed_op_error(min(x, hi), lo, e2, e_lo, delta, max)
    return max(one, two)


def smoothing_bound(f: float, M: np.ndarray, rot: ref.Rotors, delta: float = DELTA,
                    delta_k: float = DELTA_K) -> float:
    """A bound on max_j |command_j(smoothed) - command_j(exact)| for one quadrotor, derived from delta.

    Every min, max and clamp of the specification's rule (v3), smoothed with delta, is bounded by
    :func:`smoothed_op_error` (its arguments' errors passed on, weighted, plus its own smoothing),
    stage by stage at the exact rule's values (``reference.allocate``); W = hi - lo, c = f/4:

    * roll/pitch: a, b = min, max of d_rp (exact entries; :func:`smoothed_set_error`), w = b - a
      (e_w = e_a + e_b); k_rp written either way, the larger bound: W / D with D = max(w, W) smoothed
      on forces (D >= W smoothed too, so k_rp moves by e_k <= W e_D / (D max(D - e_D, W))), or
      min(1, W / w) smoothed on the gain with delta_k (W / w within W e_w / (w (w - e_w)));
      r_j = k_rp d_rp_j moves by e_r = e_k max|d_rp|;
    * the collective's window: L* = lo - min r, U* = hi - max r (sets of four within e_r), m* =
      clamp(c, L*, U*) in either order; e = |m* - c|, smoothed by at most delta more (sqrt(x^2 + delta^2)
      or a smoothed max(x, -x)), or written max(L* - c, 0) + max(c - U*, 0): the larger bound;
    * yaw: the spread term (W - (max_P r - min_N r))/2, the N term min_N r + c + e - lo and the P term
      hi - (c - e) - max_P r (the min or max over the set taken before or after adding c and e: the
      larger bound); y = |d_y| (a smoothed |.| moves it by at most sqrt(y^2 + delta^2) - y); y_kept =
      min(y, the three terms) in any order (and a max(y_kept, 0) should the rule guard it); the sign of
      d_y, if smoothed (d_y / sqrt(d_y^2 + delta^2)), moves the yaw part by y_kept (1 - y / sqrt(y^2 +
      delta^2)) more; v_j = r_j + sign(d_y_j) y_kept: e_v = e_r + the yaw part's;
    * the collective: L = lo - min v, U = hi - max v (sets of four within e_v), m = clamp(c, L, U)
      in either order (c exact);
    * the guard clamp per rotor: clamp(m + v_j, lo, hi), m + v_j within e_m + e_v; and rounding.

    A saturated command always has a rotor on the guard clamp's switch and the collective on its
    clamp's (gap 0, delta/2 each, plus what is upstream), so there the bound is a few delta.
    """
    lo, hi = rot.thrust_min, rot.thrust_max
    W = hi - lo
    c = f / 4.0
    _, d_rp, d_y = ref.demand_parts(f, M, rot)
    al = ref.allocate(f, M, rot)
    a, b = float(d_rp.min()), float(d_rp.max())
    w = b - a
    D = max(w, W)
    e_w = smoothed_set_error(d_rp, 0.0, delta, min) + smoothed_set_error(d_rp, 0.0, delta, max)
    e_D = smoothed_op_error(w, W, e_w, 0.0, delta, max)
    e_k = W * e_D / (D * max(D - e_D, W))
    if w > e_w:
        e_ratio = W * e_w / (w * (w - e_w))
        e_k = max(e_k, smoothed_op_error(1.0, W / w, 0.0, e_ratio, delta_k, min))
    else:  # w within its error of 0: the gain's form is off by at most its own smoothing at W / w >= 1
        e_k = max(e_k, delta_k / 2)
    e_r = e_k * float(np.abs(d_rp).max())
    r = al.r
    Ls, Us = lo - float(r.min()), hi - float(r.max())
    e_Ls, e_Us = smoothed_set_error(r, e_r, delta, min), smoothed_set_error(r, e_r, delta, max)
    e_mstar = smoothed_clamp_error(c, Ls, Us, 0.0, e_Ls, e_Us, delta)
    e_e = max(e_mstar + delta,
              smoothed_op_error(Ls - c, 0.0, e_Ls, 0.0, delta, max) + smoothed_op_error(c - Us, 0.0, e_Us, 0.0,
                                                                                          delta, max))
    P, N = ref.yaw_sets(d_y)
    e_pmax, e_nmin = smoothed_set_error(r[P], e_r, delta, max), smoothed_set_error(r[N], e_r, delta, min)
    e_spread = (e_pmax + e_nmin) / 2
    e_nterm = max(e_nmin, smoothed_set_error(r[N], e_r + e_e, delta, min) - e_e) + e_e
    e_pterm = max(e_pmax, smoothed_set_error(r[P], e_r + e_e, delta, max) - e_e) + e_e
    y = al.y
    soft = np.hypot(y, delta)
    args = (y, *ref.yaw_terms(r, d_y, rot, c, al.e))
    e_kept = smoothed_set_error(args, (soft - y, e_spread, e_nterm, e_pterm), delta, min)
    e_kept = max(e_kept, smoothed_op_error(al.y_kept, 0.0, e_kept, 0.0, delta, max))
    e_v = e_r + e_kept + al.y_kept * (1 - y / soft)
    v = al.v
    e_L = smoothed_set_error(v, e_v, delta, min)
    e_U = smoothed_set_error(v, e_v, delta, max)
    m = al.collective
    e_m = smoothed_clamp_error(c, lo - float(v.min()), hi - float(v.max()), 0.0, e_L, e_U, delta)
    e_cmd = max(smoothed_clamp_error(m + v[j], lo, hi, e_m + e_v, 0.0, 0.0, delta) for j in range(4))
    rounding = 1e-13 * max(1.0, hi, abs(f), float(np.abs(d_rp).max()), y)
    return e_cmd + rounding


def shortfall_bound(f, M, rot) -> float:
    """The command's bound plus a smoothed |.| (<= delta) and a max over four (<= 1.5 delta)."""
    return smoothing_bound(f, M, rot) + 2.5 * DELTA


def allocation_problem(seed: int, n: int, switch: bool = False):
    """(u, p, rots, [(f_i, M_i)]): random tables and demands, or demands on a switch each."""
    rng = np.random.default_rng(31000 + 97 * n + seed)
    p0 = samples.params(rng, n=n)
    rots = [random_rotors(rng) for _ in range(n)]
    fM = [on_a_switch(rng, r, (seed + i) % SWITCHES) if switch else demand_for(rng, r, gentle=seed % 3 == 0)
          for i, r in enumerate(rots)]
    u = ref.pack_u(np.array([a for a, _ in fM]), np.array([b for _, b in fM]))
    return u, with_tables(p0, rots, n), rots, fM


# ---------------------------------------------------------------------------
# the allocation
# ---------------------------------------------------------------------------
def test_p_carries_the_tables_at_the_specified_offsets(n):
    """Contract: rotor_params (by name through the layout) and the specification's order written by hand
    (quadrotor i's five entries at 17 + 16 N + 5 i ..) read the same p."""
    _, p, rots, _ = allocation_problem(0, n)
    assert len(p) == 17 + 21 * n and ref.rotor_params(p) == tuple(rots)
    tail = p[17 + 16 * n:].reshape(n, 5)
    assert [ref.Rotors(*map(float, row)) for row in tail] == list(rots)
    assert rotor_state(layouts(n).x, n).size == layouts(n).x.size + 4 * n
    assert rotor_state(slack_state(n), n).size == slack_state(n).size + 4 * n


def test_allocation_matches_the_exact_rule(n):
    """Random demands (unsaturated to twice the range, every stage active somewhere): the demand to
    1e-12; the command and shortfall to FAR_TOL far from the switches and within the bound everywhere."""
    fn = generated("rotor_allocation", n)
    far = near = 0
    worst_far = worst_ratio = 0.0
    for seed in range(200):
        u, p, rots, fM = allocation_problem(seed, n)
        command, demand, shortfall = (col(v) for v in fn(u, p))
        want_c, want_d, want_s = ref.rotor_allocation(u, p)
        assert rel(demand, want_d) <= 1e-12, seed
        for i, ((f, M), rot) in enumerate(zip(fM, rots)):
            al = ref.allocate(f, M, rot)
            err = float(np.abs(command[4 * i:4 * i + 4] - want_c[4 * i:4 * i + 4]).max())
            bound = smoothing_bound(f, M, rot)
            assert err <= bound, (seed, i, err, bound)
            assert abs(shortfall[i] - want_s[i]) <= shortfall_bound(f, M, rot), (seed, i)
            assert np.all(command[4 * i:4 * i + 4] >= rot.thrust_min - DELTA)
            assert np.all(command[4 * i:4 * i + 4] <= rot.thrust_max + DELTA)
            worst_ratio = max(worst_ratio, err / bound)
            if al.margin >= FAR and al.gain_margin >= FAR:
                far += 1
                worst_far = max(worst_far, err)
                assert err <= FAR_TOL, (seed, i, err)
            else:
                near += 1
    assert far >= 50 and near >= 50, (far, near)  # both kinds were met
    print(f"N={n}: far {far} worst {worst_far:.2e} N; near {near}; worst error/bound {worst_ratio:.3f}")


def test_allocation_on_the_switches(n):
    """Demands exactly on each switch of the rule (v3: the collective at either bound, roll/pitch spanning the
    range, yaw exactly filling the spread beside them, no yaw, tied rotors, every stage active, a tie within
    P, the yaw exactly at the N or the P term, f/4 exactly at m*'s bound, the yaw using the collective's
    window to its end): within the bound."""
    fn = generated("rotor_allocation", n)
    worst = worst_ratio = 0.0
    for seed in range(8 * SWITCHES):
        u, p, rots, fM = allocation_problem(seed, n, switch=True)
        command, _, shortfall = (col(v) for v in fn(u, p))
        want_c, _, want_s = ref.rotor_allocation(u, p)
        for i, ((f, M), rot) in enumerate(zip(fM, rots)):
            err = float(np.abs(command[4 * i:4 * i + 4] - want_c[4 * i:4 * i + 4]).max())
            bound = smoothing_bound(f, M, rot)
            assert err <= bound, (seed, i, (seed + i) % SWITCHES, err, bound)
            assert abs(shortfall[i] - want_s[i]) <= shortfall_bound(f, M, rot), (seed, i)
            worst, worst_ratio = max(worst, err), max(worst_ratio, err / bound)
    print(f"N={n}: on the switches worst {worst:.2e} N, error/bound {worst_ratio:.3f}")


def test_allocation_keeps_the_priorities(n):
    """What the priorities promise (v3), on the generated commands' wrench, however large the demands (each
    component within the command's bound times the mixer row's sum of |B|): roll and pitch whole while they
    fit and W / w of them when they cannot; the thrust 4 m, its collective within e of f/4 (e the distance
    from f/4 to the collectives at which the scaled roll/pitch fit: yaw costs the thrust no more than
    roll/pitch did); the yaw the largest that fits beside them with such a collective (the exact rule's
    k_y, kept while roll/pitch are scaled where the room allows, which the samples meet)."""
    fn = generated("rotor_allocation", n)
    rng = np.random.default_rng(77 + n)
    scaled_with_yaw = 0
    for _ in range(40):
        rots = [random_rotors(rng) for _ in range(n)]
        p = with_tables(samples.params(rng, n=n), rots, n)
        fM = [demand_for(rng, r) for r in rots]
        u = ref.pack_u(np.array([a for a, _ in fM]), np.array([b for _, b in fM]))
        command = col(fn(u, p)[0])
        for i, ((f, M), rot) in enumerate(zip(fM, rots)):
            al = ref.allocate(f, M, rot)
            fp, Mp = ref.rotor_wrench(command[4 * i:4 * i + 4], rot)
            e = smoothing_bound(f, M, rot) * np.abs(ref.mixer(rot)).sum(axis=1)  # the wrench's bound
            _, d_rp, _ = ref.demand_parts(f, M, rot)
            w, W = float(d_rp.max() - d_rp.min()), rot.thrust_max - rot.thrust_min
            k_rp = 1.0 if w <= W else W / w
            assert np.all(np.abs(Mp[:2] - k_rp * M[:2]) <= e[1:3]), (k_rp, Mp, M)
            assert abs(Mp[2] - al.k_y * M[2]) <= e[3] and abs(fp - 4 * al.collective) <= e[0]
            r = k_rp * d_rp
            window = max(rot.thrust_min - float(r.min()) - f / 4, f / 4 - rot.thrust_max + float(r.max()), 0.0)
            assert abs(fp - f) <= 4 * window + e[0], (fp, f, window)
            scaled_with_yaw += k_rp < 1.0 and al.k_y > 0.05
    assert scaled_with_yaw >= 20, scaled_with_yaw


def test_the_thrust_is_kept_before_yaw(n):
    """v2's example, d = (6, 4, 6, 4) N on the default table [0, 5] on every quadrotor: v2 commanded
    (5, 3, 5, 3) (4 N of thrust lost to keep the yaw); v3 keeps the thrust, (5, 5, 5, 5) (r = 0, m* = 5,
    e = 0: no yaw fits), within the bound; and with hi = 5.5 half the yaw, (5.5, 4.5, 5.5, 4.5)."""
    fn = generated("rotor_allocation", n)
    base = ref.Rotors(arm=0.17, thrust_min=0.0, thrust_max=5.0, yaw_coefficient=0.016, time_constant=0.03)
    rng = np.random.default_rng(90 + n)
    worst = 0.0
    for rot, want in ((base, [5.0, 5.0, 5.0, 5.0]), (base._replace(thrust_max=5.5), [5.5, 4.5, 5.5, 4.5])):
        p = with_tables(samples.params(rng, n=n), [rot] * n, n)
        u = ref.team_wrench(np.tile([6.0, 4.0, 6.0, 4.0], n), p)
        command = col(fn(u, p)[0])
        assert np.allclose(ref.rotor_allocation(u, p)[0], np.tile(want, n), atol=1e-12)
        f, M = ref.unpack_u(u)
        bound = smoothing_bound(f[0], M[0], rot)
        err = float(np.abs(command - np.tile(want, n)).max())
        assert err <= bound, (command[:4], want, err, bound)
        thrust = ref.team_wrench(command, p)[0::4]
        assert np.all(np.abs(thrust - sum(want)) <= 4 * bound), thrust
        worst = max(worst, err)
    print(f"N={n}: (6, 4, 6, 4) N -> the thrust kept, worst |command - exact| {worst:.2e} N")


def test_demands_that_fit_pass_untouched(n):
    """Every demand that fits passes untouched (v3, as v2): demands drawn in the box [lo + FAR, hi - FAR]^4, half of
    them (by rejection) ones whose collective plus roll/pitch part leaves [lo, hi] (v1's order changed
    those), and v1's counterexample d = (2.1, 0.5, 0.1, 0.5) N on the default table: command = demand to
    FAR_TOL, shortfall below SATURATION_TOL (1e-3 N)."""
    fn = generated("rotor_allocation", n)
    rng = np.random.default_rng(400 + n)
    counter = ref.Rotors(arm=0.17, thrust_min=0.0, thrust_max=5.0, yaw_coefficient=0.016, time_constant=0.03)

    def v1_would_change(d, rot) -> bool:
        w = ref.mixer(rot) @ d
        d_T, d_rp, _ = ref.demand_parts(w[0], w[1:], rot)
        return not bool(np.all((d_T + d_rp >= rot.thrust_min) & (d_T + d_rp <= rot.thrust_max)))

    def inside(rot, v1_case: bool) -> np.ndarray:
        while True:
            d = rng.uniform(rot.thrust_min + FAR, rot.thrust_max - FAR, 4)
            if not v1_case or v1_would_change(d, rot):
                return d

    count = v1_changed = 0
    worst = 0.0
    for trial in range(60):
        rots = [random_rotors(rng) for _ in range(n)]
        d = np.concatenate([inside(r, rng.uniform() < 0.5) for r in rots])
        if trial == 0:
            rots[0], d[:4] = counter, [2.1, 0.5, 0.1, 0.5]
        p = with_tables(samples.params(rng, n=n), rots, n)
        u = ref.team_wrench(d, p)
        command, demand, shortfall = (col(v) for v in fn(u, p))
        assert rel(demand, d) <= 1e-12
        v1_changed += sum(v1_would_change(d[4 * i:4 * i + 4], rot) for i, rot in enumerate(rots))
        count += n
        err = float(np.abs(command - d).max())
        worst = max(worst, err)
        assert err <= FAR_TOL and shortfall.max() < 1e-3, (trial, err, shortfall.max())
    assert 3 * v1_changed >= count, (v1_changed, count)  # the region v1 got wrong was met
    print(f"N={n}: {count} demands that fit ({v1_changed} that v1 changed): worst |command - demand| {worst:.2e} N")


def test_unsaturated_team_passes_untouched(n):
    """Rotors with room to spare: command = demand to FAR_TOL, shortfall below SATURATION_TOL (1e-3 N)."""
    fn = generated("rotor_allocation", n)
    rng = np.random.default_rng(5 + n)
    for _ in range(20):
        rots = [ref.Rotors(rng.uniform(0.1, 0.3), 0.0, 50.0, rng.uniform(0.005, 0.03), 0.03) for _ in range(n)]
        p = with_tables(samples.params(rng, n=n), rots, n)
        u = ref.pack_u(rng.uniform(40, 160, n), 0.5 * rng.normal(size=(n, 3)) * [1, 1, 0.02])
        command, demand, shortfall = (col(v) for v in fn(u, p))
        assert np.abs(command - demand).max() <= FAR_TOL
        assert np.abs(command - ref.rotor_allocation(u, p)[0]).max() <= FAR_TOL
        assert shortfall.max() < 1e-3


# ---------------------------------------------------------------------------
# the closed loops
# ---------------------------------------------------------------------------
def loop_problem(seed: int, n: int, wide: bool = False, tau=None):
    """(x, p, k, rots, thrust): a random state and gains, random rotor tables (``wide``: +-1e4 N, nothing
    saturates) and random actual thrusts inside each table's range."""
    rng = np.random.default_rng(52000 + 13 * n + seed)
    x, p0, k = samples.state(rng, n), samples.params(rng, n=n, aero=seed % 2 == 1), gains(rng)
    if wide:
        rots = [ref.Rotors(rng.uniform(0.1, 0.3), -1e7, 1e7, rng.uniform(0.005, 0.03),
                           0.05 if tau is None else tau) for _ in range(n)]
    else:
        rots = [random_rotors(rng, tau) for _ in range(n)]
    thrust = np.concatenate([rng.uniform(r.thrust_min, r.thrust_max, 4) for r in rots])
    return x, with_tables(p0, rots, n), k, rots, thrust


def _signals(n, x_r, p, k) -> dict:
    names = ("xdot", "min_mu", "u", "rotor_command", "rotor_thrust", "u_applied", "shortfall", "thrust",
             "tension", "mu_norm", "cable_tension", "min_tension", "cond_AAt", "e_R", "e_W")
    return dict(zip(names, (col(v) for v in generated("closed_loop_rotors_signals", n)(x_r, p, k))))


def _command_bound(u, rots) -> np.ndarray:
    f, M = ref.unpack_u(u)
    return np.repeat([smoothing_bound(f[i], M[i], r) for i, r in enumerate(rots)], 4)


@pytest.mark.parametrize("seed", range(8))
def test_closed_loop_rotors_is_the_reference_chain(n, seed):
    """closed_loop_rotors_signals at random states, saturated or not, with a lag (or none, every other
    quadrotor's table having tau = 0 in half the seeds): u is the generated controller's at x; the command
    the reference's within the bound; the applied thrusts the state's (tau > 0) or the command (tau = 0);
    the plant, the actual tensions and u_applied the reference's under that wrench to 1e-9; the rotor
    rates (command - thrust)/tau within the bound over tau; the controller's signals those of
    closed_loop_signals; closed_loop_rotors the same xdot and min_mu."""
    x, p, k, rots, thrust = loop_problem(seed, n)
    nx = layouts(n).x.size
    x_r = np.r_[x, thrust]
    got = _signals(n, x_r, p, k)
    ideal = [col(v) for v in generated("closed_loop_signals", n)(x, p, k)]
    u = col(generated("controller", n)(x, p, k)[0])
    assert rel(got["u"], u) <= 1e-12
    want = ref.closed_loop_rotors(x_r, p, k, u=u)
    assert np.all(np.abs(got["rotor_command"] - want["rotor_command"]) <= _command_bound(u, rots))
    taus = np.repeat([r.time_constant for r in rots], 4)
    lagged = taus > 0
    assert np.array_equal(got["rotor_thrust"][lagged], thrust[lagged])
    assert np.array_equal(got["rotor_thrust"][~lagged], got["rotor_command"][~lagged])
    u_applied = ref.team_wrench(got["rotor_thrust"], p)
    assert rel(got["u_applied"], u_applied) <= 1e-12
    assert rel(got["xdot"][:nx], ref.full_dynamics(x, u_applied, p)) <= 1e-9
    assert rel(got["cable_tension"], ref.cable_tension(x, u_applied, p)) <= 1e-9
    rate_bound = _command_bound(u, rots)[lagged] / taus[lagged]
    assert np.all(np.abs(got["xdot"][nx:][lagged] - want["xdot"][nx:][lagged]) <= rate_bound)
    assert not got["xdot"][nx:][~lagged].any()
    for name, i in (("min_mu", 1), ("thrust", 3), ("tension", 4), ("mu_norm", 5), ("cond_AAt", 8),
                    ("e_R", 9), ("e_W", 10)):
        assert rel(got[name], ideal[i]) <= 1e-12, name
    xdot, min_mu = (col(v) for v in generated("closed_loop_rotors", n)(x_r, p, k))
    assert rel(xdot, got["xdot"]) <= 1e-14 and rel(min_mu, got["min_mu"]) <= 1e-14


@pytest.mark.parametrize("seed", range(4))
def test_the_lead_drives_each_motor_past_its_command(n, seed):
    """With k_lead > 0 each lagging rotor's rate is (drive - thrust)/tau, drive = clip(command + k_lead (command
    - thrust), lo, hi) (the reference's motor_drive), within the command's bound times (1 + k_lead) plus one
    smoothing of the clip, over tau; the applied thrusts, the plant and the controller are untouched by it;
    k_lead = 0 gives the rates without a lead exactly."""
    x, p, k, rots, thrust = loop_problem(seed, n, tau=0.04)
    lead = 1.0 + seed
    kl = k.copy()
    kl[layouts(n).k.slice("k_lead")] = lead
    x_r = np.r_[x, thrust]
    got, base = _signals(n, x_r, p, kl), _signals(n, x_r, p, k)
    u = col(generated("controller", n)(x, p, k)[0])
    want = ref.closed_loop_rotors(x_r, p, kl, u=u)
    taus = np.repeat([r.time_constant for r in rots], 4)
    lagged = taus > 0
    assert lagged.any()
    bound = ((1 + lead) * _command_bound(u, rots) + DELTA)[lagged] / taus[lagged]
    assert np.all(np.abs(got["xdot"][layouts(n).x.size:][lagged] - want["xdot"][layouts(n).x.size:][lagged]) <= bound)
    # the lead moves the rates (the state's thrusts are off their commands), nothing else
    assert not np.allclose(got["xdot"][layouts(n).x.size:][lagged], base["xdot"][layouts(n).x.size:][lagged])
    for name in ("u", "rotor_command", "rotor_thrust", "u_applied", "shortfall", "cable_tension"):
        assert np.array_equal(got[name], base[name]), name
    assert np.array_equal(got["xdot"][:layouts(n).x.size], base["xdot"][:layouts(n).x.size])
    no_lead = ref.closed_loop_rotors(x_r, p, k, u=u)["xdot"][layouts(n).x.size:]
    assert np.all(np.abs(base["xdot"][layouts(n).x.size:][lagged] - no_lead[lagged])
                  <= _command_bound(u, rots)[lagged] / taus[lagged])


@pytest.mark.parametrize("seed", range(6))
def test_closed_loop_rotors_where_nothing_saturates(n, seed):
    """Rotors with +-1e7 N of range: the whole xdot against the reference to 1e-9, with tau > 0 (the
    rotors off their commands) and with tau = 0 (the plant under the commands: then the ideal closed
    loop, closed_loop_signals' xdot)."""
    for tau in (0.05, 0.0):
        x, p, k, rots, thrust = loop_problem(seed, n, wide=True, tau=tau)
        x_r = np.r_[x, thrust]
        got = _signals(n, x_r, p, k)
        u = col(generated("controller", n)(x, p, k)[0])
        want = ref.closed_loop_rotors(x_r, p, k, u=u)
        assert rel(got["xdot"], want["xdot"]) <= 1e-9, tau
        assert rel(got["rotor_command"], want["rotor_command"]) <= 1e-9
        if tau == 0.0:
            ideal = col(generated("closed_loop_signals", n)(x, p, k)[0])
            assert rel(got["xdot"][:layouts(n).x.size], ideal) <= 1e-9


def test_closed_loop_rotors_at_hover_with_the_default_rotors(n):
    """The specification's default table (0.17 m, 0-5 N, 0.016 m, 30 ms) at the hover equilibrium of the
    paper's scenario (level plate, vertical cables, zero moments: each rotor asked for (m_i g + T_i)/4,
    inside 0-5 N), the actual thrusts a little off their commands: the plant's xdot is the reference's to
    1e-9, the command and the rotor rates (command - thrust)/tau within the smoothing's effect here.

    With M = 0 (v3) the differential part is 0: no roll/pitch and no yaw kept (y = 0, so min(y, room) = 0
    and, the rule being continuous where M3 -> 0, no yaw from a smoothed |M3|), and every smoothed
    operation on the command's path compares the collective with lo or hi (the collective's clamp and the
    guard clamp: 4), each off by <= delta^2 / (4 g), g the collective's distance to the range; the tied min
    and max over v = 0 (off by <= 1.5 delta each) reach the command only through the collective's clamp,
    which passes an error scaled by <= delta^2 / (4 g^2)."""
    lay = layouts(n)
    p, k = lay.p.defaults(), lay.k.defaults()
    st = {"o_p": np.zeros(3), "v_p": np.zeros(3), "R_p": np.eye(3), "W_p": np.zeros(3), "r_b": np.zeros(2),
          "v_b": np.zeros(2)}
    for i in range(n):
        st.update({f"q_{i}": np.array([0.0, 0.0, 1.0]), f"w_{i}": np.zeros(3), f"R_{i}": np.eye(3),
                   f"W_{i}": np.zeros(3)})
    x = lay.x.pack(st)
    u = col(generated("controller", n)(x, p, k)[0])
    command, demand, shortfall = ref.rotor_allocation(u, p)
    assert shortfall.max() == 0.0 and 0.5 < demand.min() and demand.max() < 4.5, demand  # untouched
    thrust = command + 0.05 * np.random.default_rng(n).normal(size=4 * n)
    got = _signals(n, np.r_[x, thrust], p, k)
    want = ref.closed_loop_rotors(np.r_[x, thrust], p, k, u=u)
    nx = lay.x.size
    assert rel(got["xdot"][:nx], want["xdot"][:nx]) <= 1e-9
    rot = ref.rotor_params(p)[0]
    g = float(np.min(np.minimum(demand - rot.thrust_min, rot.thrust_max - demand)))
    bound = 4 * DELTA ** 2 / (4 * g) + 2 * 1.5 * DELTA * DELTA ** 2 / (4 * g ** 2)
    assert np.abs(got["rotor_command"] - command).max() <= bound
    assert np.abs(got["xdot"][nx:] - want["xdot"][nx:]).max() <= bound / rot.time_constant
    assert got["shortfall"].max() < 1e-3


def slack_problem(seed: int, n: int):
    """(x_slack, p, k, rots, thrust, taut): a random mode; a taut cable at its length and still along q,
    a slack one shorter, moving."""
    x, p, k, rots, thrust = loop_problem(seed, n)
    rng = np.random.default_rng(61000 + seed)
    taut = rng.integers(0, 2, n).astype(float)
    taut[0] = 1.0
    l = ref.unpack_p(p).l
    rho = np.where(taut > 0, l, rng.uniform(0.5, 0.95, n) * l)
    rho_dot = np.where(taut > 0, 0.0, rng.normal(size=n))
    return np.r_[x, rho, rho_dot], p, k, rots, thrust, taut


@pytest.mark.parametrize("seed", range(6))
def test_closed_loop_slack_rotors_is_the_reference_chain(n, seed):
    """closed_loop_slack_rotors in a random mode: the plant part and the tensions are the reference's slack
    model under the wrench of the applied thrusts (the command's for tau = 0 read back from the signals of
    the rigid loop at the same x, which share the controller) to 1e-9; the rotor rates within the bound."""
    xs, p, k, rots, thrust, taut = slack_problem(seed, n)
    lay = layouts(n)
    nx, ns = lay.x.size, slack_state(n).size
    x_r = np.r_[xs, thrust]
    xdot, tension, guard, min_mu = (col(v) for v in generated("closed_loop_slack_rotors", n)(x_r, p, k, taut))
    u = col(generated("controller", n)(xs[:nx], p, k)[0])
    rigid = _signals(n, np.r_[xs[:nx], thrust], p, k)  # the same controller and rotor stage at x
    applied = rigid["rotor_thrust"]
    want, want_T = ref.slack_dynamics(xs, ref.team_wrench(applied, p), p, taut)
    assert rel(xdot[:ns], want) <= 1e-9 and rel(tension, want_T) <= 1e-9
    exact = ref.closed_loop_slack_rotors(x_r, p, k, taut, u=u)
    taus = np.repeat([r.time_constant for r in rots], 4)
    lagged = taus > 0
    rate_bound = _command_bound(u, rots)[lagged] / taus[lagged]
    assert np.all(np.abs(xdot[ns:][lagged] - exact["xdot"][ns:][lagged]) <= rate_bound)
    assert not xdot[ns:][~lagged].any()
    l = ref.unpack_p(p).l
    rho = xs[nx:nx + n]
    assert np.allclose(guard, np.where(taut > 0, tension, l - rho), rtol=1e-9, atol=1e-9)
    assert rel(min_mu, rigid["min_mu"]) <= 1e-12


# ---------------------------------------------------------------------------
# the predictive controller's closed loops with rotors: the same stage after its u
# ---------------------------------------------------------------------------
def mpc_problem(seed: int, n: int):
    x, p, k, rots, thrust = loop_problem(seed, n)
    rng = np.random.default_rng(71000 + seed)
    sig = generated("closed_loop_mpc_rotors_signals", n)  # c's size: the command filter's order times the command's
    c = rng.normal(size=sig.size1_in(3))
    assert c.size % command_size(n) == 0
    target, omega = rng.normal(size=sig.size1_in(4)), np.array([rng.uniform(0.5, 3.0)])
    return x, p, k, rots, thrust, c, target, omega


@pytest.mark.parametrize("seed", range(4))
def test_mpc_rotor_loops_put_the_same_stage_after_their_u(n, seed):
    """closed_loop_mpc_rotors_signals: u is closed_loop_mpc_signals' at x (the predictive controller's); the
    command the reference's allocation of it within the bound; the plant the reference's under the applied
    wrench to 1e-9; c_rate unchanged; closed_loop_mpc_rotors is [xdot; c_rate] on [x; rotor_thrust; c]."""
    x, p, k, rots, thrust, c, target, omega = mpc_problem(seed, n)
    nx = layouts(n).x.size
    x_r = np.r_[x, thrust]
    got = [col(v) for v in generated("closed_loop_mpc_rotors_signals", n)(x_r, p, k, c, target, omega)]
    ideal = [col(v) for v in generated("closed_loop_mpc_signals", n)(x, p, k, c, target, omega)]
    u, command, applied, u_applied = got[2], got[3], got[4], got[5]
    assert rel(u, ideal[2]) <= 1e-12
    want_c, _, _ = ref.rotor_allocation(u, p)
    assert np.all(np.abs(command - want_c) <= _command_bound(u, rots))
    taus = np.repeat([r.time_constant for r in rots], 4)
    assert np.array_equal(applied[taus > 0], thrust[taus > 0])
    assert np.array_equal(applied[taus == 0], command[taus == 0])
    assert rel(u_applied, ref.team_wrench(applied, p)) <= 1e-12
    assert rel(got[0][:nx], ref.full_dynamics(x, u_applied, p)) <= 1e-9
    lagged = taus > 0
    assert np.allclose(got[0][nx:][lagged], (command[lagged] - thrust[lagged]) / taus[lagged], rtol=1e-12, atol=1e-9)
    assert rel(got[-1], ideal[-1]) <= 1e-12  # c_rate
    xdot, min_mu = (col(v) for v in generated("closed_loop_mpc_rotors", n)(np.r_[x_r, c], p, k, target, omega))
    assert rel(xdot, np.r_[got[0], got[-1]]) <= 1e-14 and rel(min_mu, got[1]) <= 1e-14


@pytest.mark.parametrize("seed", range(3))
def test_slack_mpc_rotor_loop_is_the_reference_slack_plant(n, seed):
    """closed_loop_slack_mpc_rotors on [x_slack; rotor_thrust; c]: the slack plant of the reference under the
    applied wrench (that of closed_loop_mpc_rotors_signals at the rigid part, which shares the controller and
    the stage) to 1e-9, the rotor rates and c_rate those of the rigid signals."""
    xs, p, k, rots, thrust, taut = slack_problem(seed, n)
    _, _, _, _, _, c, target, omega = mpc_problem(seed, n)
    nx, ns = layouts(n).x.size, slack_state(n).size
    got = [col(v) for v in generated("closed_loop_slack_mpc_rotors", n)(np.r_[xs, thrust, c], p, k, taut, target,
                                                                       omega)]
    sig = [col(v) for v in generated("closed_loop_mpc_rotors_signals", n)(np.r_[xs[:nx], thrust], p, k, c, target,
                                                                        omega)]
    want, want_T = ref.slack_dynamics(xs, sig[5], p, taut)
    assert rel(got[0][:ns], want) <= 1e-9 and rel(got[1], want_T) <= 1e-9
    assert rel(got[0][ns:ns + 4 * n], sig[0][nx:]) <= 1e-12
    assert rel(got[0][ns + 4 * n:], sig[-1]) <= 1e-12


def _yaw_room_from_the_whole_spread(orig):
    return lambda r, d_y, rot, c, e: min((rot.thrust_max - rot.thrust_min - float(np.max(r) - np.min(r))) / 2,
                                         *ref.yaw_terms(r, d_y, rot, c, e)[1:])


def _v2_yaw_room(orig):
    """v2's rule: the yaw room from the spread alone, the collective giving way to the yaw."""
    return lambda r, d_y, rot, c, e: ref.yaw_terms(r, d_y, rot, c, e)[0]


@pytest.mark.parametrize("attr,broken", [("ROTOR_SPIN", lambda orig: -orig),
                                         ("fit_yaw", yaw_all_or_nothing),
                                         ("yaw_room", _yaw_room_from_the_whole_spread),
                                         ("yaw_room", _v2_yaw_room)],
                         ids=["spin signs flipped", "yaw all or nothing", "yaw room from the whole spread",
                              "v2's rule"])
def test_the_comparison_notices_a_broken_reference(monkeypatch, attr, broken):
    """The allocation's comparison is not loose: with one piece of the reference broken, the generated
    demand or command leaves its tolerance or bound on many samples."""
    fn = generated("rotor_allocation", 3)
    monkeypatch.setattr(ref, attr, broken(getattr(ref, attr)))
    misses = 0
    for seed in range(60):
        u, p, rots, fM = allocation_problem(seed, 3)
        command, demand, _ = (col(v) for v in fn(u, p))
        want_c, want_d, _ = ref.rotor_allocation(u, p)
        bounds = _command_bound(u, rots)
        misses += rel(demand, want_d) > 1e-12 or bool(np.any(np.abs(command - want_c) > bounds))
    assert misses >= 10, misses
