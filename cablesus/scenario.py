"""The paper's simulation (Section IV) as packed vectors, and the choices it leaves open.

The values the paper prints are used as printed (including q_2(0) = q_3(0));
every other value is a choice, justified in docs/scenario.md.
"""

from __future__ import annotations

import numpy as np

from cablesus.layout import N_QUAD, P, for_state

# --- printed in Section IV --------------------------------------------------------
PLATE_MASS = 0.75
BALL_MASS = 0.1
PLATE_INERTIA = np.diag([0.006, 0.008, 0.012])
INITIAL = {
    "r_b": [1.0, 1.0], "v_b": [0.5, 0.5],
    "q_0": [0.0, 0.0, 1.0], "w_0": [0.0, 0.0, 0.0],
    "q_1": [-0.5126, 0.0854, 0.8544], "w_1": [0.0, 0.0, 0.0],
    "q_2": [-0.5126, 0.0854, 0.8544], "w_2": [0.0, 0.0, 0.0],
    "R_p": [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], "W_p": [1.0, 1.0, 2.0],
}

# --- chosen (docs/scenario.md) -------------------------------------------------------
GRAVITY = 9.81
QUAD_MASS = 0.755  # Lee, Sreenath, Kumar (CDC 2013), multiple quadrotors with a payload
QUAD_INERTIA = np.diag([0.0820, 0.0845, 0.1377])
CABLE_LENGTH = 1.0
ATTACHMENT_RADIUS = 0.15  # inside the 0.36 m x 0.31 m plate that J_p implies for m_p
GAINS = {"k1": 4.0, "k2": 4.0, "k3": 2.0, "k4": 1.0, "k5": 3.0, "k6": 2.25, "k7": 900.0, "k8": 60.0,
         "kR": 8.81, "kW": 2.54, "eps": 0.1, "z_d": 0.0, "k_int": 0.0}


def attachment(i: int, n: int = N_QUAD) -> np.ndarray:
    """Attachment i of n, evenly spaced on the ATTACHMENT_RADIUS circle (the paper's three for n = 3)."""
    ang = 2 * np.pi * i / n
    return ATTACHMENT_RADIUS * np.array([np.cos(ang), np.sin(ang), 0.0])


def paper_parameters() -> np.ndarray:
    vals: dict[str, object] = {"m_p": PLATE_MASS, "m_b": BALL_MASS, "J_p": PLATE_INERTIA, "g": GRAVITY}
    for i in range(N_QUAD):
        vals.update({f"m_{i}": QUAD_MASS, f"J_{i}": QUAD_INERTIA, f"l_{i}": CABLE_LENGTH,
                     f"x_{i}": attachment(i)})
    return P.pack(vals)


def commanded_cables(x: np.ndarray, p: np.ndarray, k: np.ndarray, only: list[int], family=None) -> np.ndarray:
    """x with cable i along its desired tension, q_i = mu_i/|mu_i| and w_i = 0, for i in ``only``
    (mu depends on the ball-plate state only, so this is well defined before the cables are)."""
    from cablesus import loader

    lay = for_state(len(x))
    vals = lay.x.unpack(x)
    mu = np.asarray(loader.load("controller", family=family)(x, p, k)[2]).reshape(lay.n, 3)
    for i in only:
        vals[f"q_{i}"], vals[f"w_{i}"] = mu[i] / np.linalg.norm(mu[i]), np.zeros(3)
    return lay.x.pack(vals)


def commanded_attitudes(x: np.ndarray, p: np.ndarray, k: np.ndarray, only: list[int] | None = None,
                        family=None) -> np.ndarray:
    """x with quadrotor i's attitude set to its commanded R_id (so e_R(0) = 0), for i in ``only``."""
    from cablesus import loader

    lay = for_state(len(x))
    vals = lay.x.unpack(x)
    thrust = np.asarray(loader.load("controller", family=family)(x, p, k)[1]).reshape(lay.n, 3)
    e1 = np.array([1.0, 0.0, 0.0])
    for i in lay.quadrotors() if only is None else only:
        b3 = thrust[i] / np.linalg.norm(thrust[i])
        c1 = e1 - b3 * (b3 @ e1)
        c2 = np.cross(b3, e1)
        vals[f"R_{i}"] = np.column_stack([c1 / np.linalg.norm(c1), c2 / np.linalg.norm(c2), b3])
    return lay.x.pack(vals)
