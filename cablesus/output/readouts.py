"""What recorded states say beyond themselves: where the quadrotors are, the closest pair, the drift off the
manifold.  Each takes the states as recorded (one row each) and reads N and the kinds from their layout."""

from __future__ import annotations

import numpy as np

from cablesus.layout import DIRECTION, ROTATION, K, for_state, rotation_angle_deg


def quad_positions(x: np.ndarray, p: np.ndarray, cables: dict | None = None) -> np.ndarray:
    """Inertial position of every quadrotor, o_p + R_p x_i + rho_i q_i: shape (len(x), N, 3).

    rho_i = l_i, unless ``cables`` (a slack-cable run's ``Trajectory.cables``) gives each cable's distance.
    """
    lay = for_state(x.shape[-1])
    xs, ps = lay.x.unpack(x), lay.p.unpack(p)
    dist = [cables["distance"][:, i, None] if cables is not None else ps[f"l_{i}"][0] for i in lay.quadrotors()]
    return np.stack([xs["o_p"] + np.einsum("nij,j->ni", xs["R_p"], ps[f"x_{i}"]) + dist[i] * xs[f"q_{i}"]
                     for i in lay.quadrotors()], axis=1)


def min_quad_distance(x: np.ndarray, p: np.ndarray, cables: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """At each recorded state: the smallest distance between two quadrotors, and that pair (i, j)."""
    pos = quad_positions(x, p, cables)
    n = pos.shape[1]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    d = np.stack([np.linalg.norm(pos[:, i] - pos[:, j], axis=1) for i, j in pairs], axis=1)
    best = np.argmin(d, axis=1)
    return d[np.arange(len(d)), best], np.array(pairs)[best]


def target_height(k: np.ndarray) -> float:
    """The plate's target height z_d (m), read from a gain vector k (the same layout for every N)."""
    return float(np.asarray(k)[K.slice("z_d")][0])


def regulation_errors(x: np.ndarray, z_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the paper's controller regulates, at each state (one row each): the plate's attitude error
    (deg), the ball's distance from the centre |r_b| (m) and the height error o_p,z - z_d (m, signed)."""
    xs = for_state(x.shape[-1]).x.unpack(x)
    return rotation_angle_deg(xs["R_p"]), np.linalg.norm(xs["r_b"], axis=-1), xs["o_p"][..., 2] - z_d


def constraint_drift(x: np.ndarray) -> float:
    """Worst |R^T R - I| over the rotations, ||q| - 1| and |w . q| over the directions (from the kinds)."""
    if len(x) == 0:
        return 0.0
    layout = for_state(x.shape[-1]).x
    xs = layout.unpack(x)
    worst = 0.0
    for f in layout.of_kind(ROTATION):
        R = xs[f.name]
        worst = max(worst, float(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()))
    for f in layout.of_kind(DIRECTION):
        q, w = xs[f.name], xs[f.rate]
        worst = max(worst, float(np.abs(np.linalg.norm(q, axis=1) - 1).max()),
                    float(np.abs(np.einsum("ni,ni->n", q, w)).max()))
    return worst


def saturated_fraction(t: np.ndarray, saturated: np.ndarray, after: float = 0.0) -> float:
    """The fraction of the recorded time from ``after`` (s) on in which some quadrotor is saturated
    (``saturated``: (n, N), a run with rotors): each record stands for the time to the next one."""
    t = np.asarray(t, float)
    dt = np.diff(t, append=t[-1]) if len(t) else np.zeros(0)
    keep = t >= after
    total = dt[keep].sum()
    return float(dt[keep & np.asarray(saturated).any(axis=1)].sum() / total) if total > 0 else 0.0
