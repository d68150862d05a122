"""The paper's initial state (Section IV), and the initial attitudes and cables set from its commands.

The values the paper prints are used as printed (including q_2(0) = q_3(0)).
Its parameters and gains, and the values it leaves open, are declared with
their fields in cablesus.layout (justified in docs/scenario.md).
"""

from __future__ import annotations

import numpy as np

from cablesus.layout import for_state

# --- printed in Section IV (the parameters and gains are declared in cablesus.layout) --------------------
INITIAL = {
    "r_b": [1.0, 1.0], "v_b": [0.5, 0.5],
    "q_0": [0.0, 0.0, 1.0], "w_0": [0.0, 0.0, 0.0],
    "q_1": [-0.5126, 0.0854, 0.8544], "w_1": [0.0, 0.0, 0.0],
    "q_2": [-0.5126, 0.0854, 0.8544], "w_2": [0.0, 0.0, 0.0],
    "R_p": [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], "W_p": [1.0, 1.0, 2.0],
}


def align_cables(vals: dict[str, np.ndarray], mu: np.ndarray, only) -> None:
    """In an unpacked x, cable i along mu_i (one row per cable) and at rest: q_i = mu_i/|mu_i|, w_i = 0."""
    for i in only:
        vals[f"q_{i}"], vals[f"w_{i}"] = mu[i] / np.linalg.norm(mu[i]), np.zeros(3)


def align_attitudes(vals: dict[str, np.ndarray], thrust: np.ndarray, only) -> None:
    """In an unpacked x, quadrotor i's attitude with its thrust axis b3 along thrust_i (one row per
    quadrotor) and b1 in the plane of b3 and e1: the commanded R_id, so e_R = 0."""
    e1 = np.array([1.0, 0.0, 0.0])
    for i in only:
        b3 = thrust[i] / np.linalg.norm(thrust[i])
        c1 = e1 - b3 * (b3 @ e1)
        c2 = np.cross(b3, e1)
        vals[f"R_{i}"] = np.column_stack([c1 / np.linalg.norm(c1), c2 / np.linalg.norm(c2), b3])


def commanded_cables(x: np.ndarray, p: np.ndarray, k: np.ndarray, only: list[int], family=None) -> np.ndarray:
    """x with cable i along its desired tension, q_i = mu_i/|mu_i| and w_i = 0, for i in ``only``
    (mu depends on the ball-plate state only, so this is well defined before the cables are)."""
    from cablesus.model import loader

    lay = for_state(len(x))
    vals = lay.x.unpack(x)
    align_cables(vals, np.asarray(loader.load("controller", family=family)(x, p, k)[2]).reshape(lay.n, 3), only)
    return lay.x.pack(vals)


def commanded_attitudes(x: np.ndarray, p: np.ndarray, k: np.ndarray, only: list[int] | None = None,
                        family=None) -> np.ndarray:
    """x with quadrotor i's attitude set to its commanded R_id (so e_R(0) = 0), for i in ``only``."""
    from cablesus.model import loader

    lay = for_state(len(x))
    vals = lay.x.unpack(x)
    thrust = np.asarray(loader.load("controller", family=family)(x, p, k)[1]).reshape(lay.n, 3)
    align_attitudes(vals, thrust, lay.quadrotors() if only is None else only)
    return lay.x.pack(vals)
