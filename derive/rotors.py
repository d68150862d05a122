"""The rotors of each quadrotor: the controller's (f_i, M_i) allocated to four rotor thrusts, and the motor lag.

The rule (the shared specification, docs/derivation.md "The rotor stage"), per quadrotor i with
lo = thrust_min_i, hi = thrust_max_i, arm a = rotor_arm_i and yaw coefficient c = yaw_coefficient_i:

* geometry: rotor j at a (cos(pi/4 + j pi/2), sin(pi/4 + j pi/2), 0) (body frame), spin s_j = (+1, -1, +1, -1);
  [f; M] = B [f_0..f_3], B's rows [1 1 1 1], [y_j], [-x_j], [c s_j] (orthogonal, so B^{-1} = B^T diag(1/|row|^2));
* demand d = B^{-1} [f; M] = d_T + d_rp + d_y (collective, roll/pitch, yaw), W = hi - lo;
* roll/pitch first, scaled only when their spread w = max d_rp - min d_rp exceeds the range:
  r_j = k_rp d_rp_j, k_rp = W / max(w, W);
* the collective roll/pitch leave (v3): m* = clamp(c, lo - min r, hi - max r), c = f/4, the nearest to c at
  which r fits, and its error e = |m* - c|; yaw may not take the final collective outside [c - e, c + e];
* yaw last, scaled to what is left: d_y_j = s_j g with g = M3 / (4 c_yaw); the rotors it raises (P) and lowers
  (N) swap with the sign of g, and the specification's
  y_kept = min(|g|, (W - (max_P r - min_N r)) / 2, min_N (r + c + e - lo), min_P (hi - (c - e) - r))
  with its sign is the one clamp  g_kept = clamp(g, -down, up)  with up = min((W - A_plus) / 2,
  min(r_1, r_3) + c + e - lo, hi - (c - e) - max(r_0, r_2)) (P = {0, 2} for g > 0), A_plus = max(r_0, r_2) -
  min(r_1, r_3), and down the same with the pairs swapped: no division, no sign of g, continuous where
  M3 -> 0; up, down >= 0 by the choice of m*; v_j = r_j + s_j g_kept;
* the collective: m = clamp(c, lo - min v, hi - max v) (within e of c by the yaw's bounds),
  command_j = clamp(m + v_j, lo, hi) (the clamp only guards rounding);
* a demand that fits (every d_j in [lo, hi]) passes untouched without a branch of its own: same-spin rotors
  differ by roll/pitch alone (d_1 - d_3, d_0 - d_2), so w <= spread(d) <= W and k_rp = 1; max_P v - min_N v
  <= spread(d) <= W, and d_j = c + r_j - |g| >= lo on N and c + r_j + |g| <= hi on P bound |g| by the other
  two terms (e >= 0), so the whole yaw is kept; then c lies inside the collective's bounds;
* shortfall_i = max_j |command_j - d_j|, exact (a record of the runtime's, outside the flow).

Every min, max, clamp and |.| in the command is smoothed, min(a, b) ~ (a + b - sqrt((a - b)^2 + delta^2)) / 2
(max likewise, clamp = min(max(x, lo), hi), |x| = max(x, -x)), DELTA = 1e-4 N: each is within DELTA / 2 of the
exact one and smooth, so the closed loop stays smooth for the adaptive integrator and the controller's
derivatives; with delta = 0 the same code is the exact rule (``allocation_function(n, delta=0)``, for
measuring what the smoothing changes).

The lag: d f_j/dt = (drive_j - f_j) / tau_i with tau_i = time_constant_i > 0; with tau_i = 0 the applied
thrust is the command and f_j does not move.  The plant receives [f_i; M_i] = B [applied thrusts].  The motor
is driven at drive_j = command_j, or with the controller's lead k_lead > 0 (a gain: the inner loops know each
rotor's thrust, as from RPM telemetry) at drive_j = clamp(command_j + k_lead (command_j - f_j), lo, hi),
smoothed as above: inside the range the thrust then follows its command with the time constant
tau_i / (1 + k_lead).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial, reduce
from math import cos, pi, sin

import casadi as ca

from cablesus.layout import ROTORS_PER_QUADROTOR, layouts
from cablesus.layout.so3 import fields

SPIN = (1.0, -1.0, 1.0, -1.0)
"""s_j: the sign of rotor j's reaction moment about the body z axis, c s_j f_j (so M3 = c sum_j s_j f_j)."""
ANGLES = tuple(pi / 4 + j * pi / 2 for j in range(ROTORS_PER_QUADROTOR))
DELTA = 1e-4
"""N: the smoothing of every min, max, clamp and |.| of the allocation (docs/derivation.md measures its effect)."""


def smooth_min(a, b, delta: float):
    """min(a, b) within delta / 2 (exactly min for delta = 0), smooth for delta > 0."""
    return (a + b - ca.sqrt((a - b) ** 2 + delta ** 2)) / 2


def smooth_max(a, b, delta: float):
    """max(a, b) within delta / 2 (exactly max for delta = 0), smooth for delta > 0."""
    return (a + b + ca.sqrt((a - b) ** 2 + delta ** 2)) / 2


def smooth_clamp(x, lo, hi, delta: float):
    """min(max(x, lo), hi), each smoothed."""
    return smooth_min(smooth_max(x, lo, delta), hi, delta)


def smooth_abs(x, delta: float):
    """|x| = max(x, -x), smoothed: within delta / 2 (exactly |x| for delta = 0)."""
    return smooth_max(x, -x, delta)


def mixer_rows(arm, c) -> list[list]:
    """The rows of B (f, M1, M2, M3 as linear forms of the four thrusts) for arm ``arm`` and yaw coefficient ``c``."""
    return [[1.0] * ROTORS_PER_QUADROTOR, [arm * sin(t) for t in ANGLES], [-arm * cos(t) for t in ANGLES],
            [c * s for s in SPIN]]


def _check_orthogonal() -> None:
    # B^{-1} = B^T diag(1/|row|^2) rests on the rows being orthogonal for every arm and c: checked at unit scale
    rows = mixer_rows(1.0, 1.0)
    for r in range(4):
        for q in range(r):
            dot = sum(a * b for a, b in zip(rows[r], rows[q]))
            assert abs(dot) < 1e-12, f"rows {q}, {r} of the mixer are not orthogonal ({dot})"


_check_orthogonal()


def _mix(rows: list[list], thrusts) -> ca.SX:
    return ca.vertcat(*[reduce(lambda acc, t: acc + t, [w * thrusts[j] for j, w in enumerate(row)]) for row in rows])


def _unmix(rows: list[list], wrench) -> list:
    """B^{-1} wrench, by the rows' orthogonality: sum_k row_k wrench_k / |row_k|^2 (one list per row, per rotor)."""
    parts = []
    for k, row in enumerate(rows):
        norm2 = reduce(lambda acc, w: acc + w * w, row[1:], row[0] * row[0])
        parts.append([w * wrench[k] / norm2 for w in row])
    return parts


def allocate(u_i, lo, hi, arm, c, delta: float = DELTA) -> tuple[ca.SX, ca.SX]:
    """(command, demand) of one quadrotor's rotors for its (f, M) = u_i (module doc: the priority rule)."""
    rows = mixer_rows(arm, c)
    d_T, d_r, d_p, d_y = _unmix(rows, u_i)
    d_rp = [r + q for r, q in zip(d_r, d_p)]
    demand = ca.vertcat(*[t + rp + y for t, rp, y in zip(d_T, d_rp, d_y)])
    width = hi - lo
    smin, smax = partial(smooth_min, delta=delta), partial(smooth_max, delta=delta)
    # 1. roll and pitch, scaled only where their spread cannot fit the range
    k_rp = width / smax(reduce(smax, d_rp) - reduce(smin, d_rp), width)
    r = [k_rp * rp for rp in d_rp]
    # 2. the collective r leaves: the nearest to c at which r fits, and what that costs
    collective = u_i[0] / ROTORS_PER_QUADROTOR
    hi_p, lo_p, hi_n, lo_n = smax(r[0], r[2]), smin(r[0], r[2]), smax(r[1], r[3]), smin(r[1], r[3])
    m_star = smooth_clamp(collective, lo - smin(lo_p, lo_n), hi - smax(hi_p, hi_n), delta)
    e = smooth_abs(m_star - collective, delta)
    # 3. yaw in what is left: the spread, and the collective within e of c. g > 0 raises the s_j = +1 rotors
    # (0, 2) and lowers 1, 3; g < 0 the reverse
    g = d_y[0]  # d_y_j = s_j g, s_0 = +1
    up = smin(smin((width - (hi_p - lo_n)) / 2, lo_n + collective + e - lo), hi - (collective - e) - hi_p)
    down = smin(smin((width - (hi_n - lo_p)) / 2, lo_p + collective + e - lo), hi - (collective - e) - hi_n)
    kept = smooth_clamp(g, -down, up, delta)  # up, down >= 0 by the choice of m_star
    v = [rj + s * kept for rj, s in zip(r, SPIN)]
    # 4. the collective, moved as little as v needs (at most e)
    m = smooth_clamp(collective, lo - reduce(smin, v), hi - reduce(smax, v), delta)
    command = ca.vertcat(*[smooth_clamp(m + vj, lo, hi, delta) for vj in v])
    return command, demand


def _rotor_parameters(n: int, p) -> list[dict]:
    ps = fields(layouts(n).p, p)
    return [{name: ps[f"{name}_{i}"] for name in ("rotor_arm", "thrust_min", "thrust_max", "yaw_coefficient",
                                                   "time_constant")} for i in range(n)]


def allocation_function(n: int, delta: float = DELTA) -> ca.Function:
    """``rotor_allocation(u, p) -> command (4N), demand (4N), shortfall (N)``: the priority rule for the
    controller's u = [f_0; M_0; ...] (delta = 0: the exact rule, for measurements only)."""
    lay = layouts(n)
    u, p = ca.SX.sym("u", lay.u.size), ca.SX.sym("p", lay.p.size)
    us = fields(lay.u, u)
    commands, demands, shortfalls = [], [], []
    for i, rp in enumerate(_rotor_parameters(n, p)):
        command, demand = allocate(ca.vertcat(us[f"f_{i}"], us[f"M_{i}"]), rp["thrust_min"], rp["thrust_max"],
                                   rp["rotor_arm"], rp["yaw_coefficient"], delta)
        commands.append(command)
        demands.append(demand)
        shortfalls.append(ca.mmax(ca.fabs(command - demand)))
    return ca.Function("rotor_allocation", [u, p], ca.cse([ca.vertcat(*commands), ca.vertcat(*demands),
                                                           ca.vertcat(*shortfalls)]),
                       ["u", "p"], ["command", "demand", "shortfall"])


def lag_function(n: int) -> ca.Function:
    """``rotor_lag(command, thrust, p, k) -> applied, u_applied, rate`` (4N each): the motors' first-order lag
    toward their drive (the command, or with k_lead > 0 the command led by its excess over the thrust; module
    doc), tau_i = 0: the command is applied and the thrusts do not move; and the wrench [f_i; M_i] of the
    applied thrusts.  Called by the rotor closed loops only (not a function of the interface)."""
    lay = layouts(n)
    m = ROTORS_PER_QUADROTOR * n
    command, thrust, p = ca.SX.sym("command", m), ca.SX.sym("thrust", m), ca.SX.sym("p", lay.p.size)
    k = ca.SX.sym("k", lay.k.size)
    lead = fields(lay.k, k)["k_lead"]
    applied, wrench, rate = [], [], []
    for i, rp in enumerate(_rotor_parameters(n, p)):
        cmd, f = command[4 * i:4 * i + 4], thrust[4 * i:4 * i + 4]
        tau = rp["time_constant"]
        lagging = tau > 0
        now = ca.if_else(lagging, f, cmd)
        applied.append(now)
        led = ca.vertcat(*[smooth_clamp(cmd[j] + lead * (cmd[j] - f[j]), rp["thrust_min"], rp["thrust_max"],
                                        DELTA) for j in range(ROTORS_PER_QUADROTOR)])
        drive = ca.if_else(lead > 0, led, cmd)  # without a lead the command itself, exactly
        # no division by a zero tau, even in a branch that is discarded
        rate.append(lagging * (drive - f) / ca.if_else(lagging, tau, 1))
        wrench.append(_mix(mixer_rows(rp["rotor_arm"], rp["yaw_coefficient"]), now))
    return ca.Function("rotor_lag", [command, thrust, p, k], ca.cse([ca.vertcat(*applied), ca.vertcat(*wrench),
                                                                     ca.vertcat(*rate)]),
                       ["command", "thrust", "p", "k"], ["applied", "u_applied", "rate"])


@dataclass(frozen=True)
class Actuation:
    """The rotor stage at one state: what the controller asked (u), the rotors' commands and demands, the
    shortfall, the applied thrusts, their wrench (what the plant receives) and the thrusts' rate."""

    u: object
    command: object
    demand: object
    shortfall: object
    applied: object
    u_applied: object
    rate: object


@dataclass(frozen=True)
class RotorStage:
    """The two functions of the stage for n quadrotors: the allocation and the lag."""

    allocation: ca.Function
    lag: ca.Function

    @classmethod
    def build(cls, n: int) -> RotorStage:
        return cls(allocation_function(n), lag_function(n))

    def actuate(self, u, thrust, p, k) -> Actuation:
        """The stage under the controller's ``u`` with the rotors' thrusts ``thrust`` (the state rotor_thrust)
        and the gains ``k`` (the lead on the lag)."""
        command, demand, shortfall = self.allocation(u, p)
        applied, u_applied, rate = self.lag(command, thrust, p, k)
        return Actuation(u, command, demand, shortfall, applied, u_applied, rate)
