"""Random admissible states, inputs and parameters, packed with the layout module."""

from __future__ import annotations

import numpy as np

from cablesus.layout import N_QUAD, layouts


def rotation(rng: np.random.Generator) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(R)))
    return Q if np.linalg.det(Q) > 0 else -Q


def spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    A = rng.normal(size=(3, 3))
    return scale * (A @ A.T + 0.3 * np.eye(3))


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def state(rng: np.random.Generator, n: int = N_QUAD) -> np.ndarray:
    """R's on SO(3), |q_i| = 1, w_i . q_i = 0; everything else Gaussian."""
    vals: dict[str, object] = {
        "o_p": rng.normal(size=3), "v_p": rng.normal(size=3), "R_p": rotation(rng),
        "W_p": rng.normal(size=3), "r_b": rng.uniform(-0.5, 0.5, 2), "v_b": rng.normal(size=2),
    }
    for i in range(n):
        q = unit(rng)
        vals[f"q_{i}"] = q
        vals[f"w_{i}"] = np.cross(q, rng.normal(size=3))
        vals[f"R_{i}"] = rotation(rng)
        vals[f"W_{i}"] = rng.normal(size=3)
    return layouts(n).x.pack(vals)


def params(rng: np.random.Generator, planar: bool = True, n: int = N_QUAD, aero: bool = False) -> np.ndarray:
    """Positive masses and lengths, SPD inertias; attachments in z = 0 unless not ``planar``; no wind and no
    drag unless ``aero`` (then drawn after everything else, so the other values do not change)."""
    vals: dict[str, object] = {"m_p": rng.uniform(0.3, 2.0), "m_b": rng.uniform(0.05, 0.6),
                               "J_p": spd(rng, 0.02), "g": rng.uniform(5.0, 12.0)}
    for i in range(n):
        ang, rad = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 0.6)
        z = 0.0 if planar else rng.uniform(-0.1, 0.1)
        vals.update({f"m_{i}": rng.uniform(0.3, 2.0), f"J_{i}": spd(rng, 0.01),
                     f"l_{i}": rng.uniform(0.3, 2.0),
                     f"x_{i}": [rad * np.cos(ang), rad * np.sin(ang), z]})
    vals["wind"] = rng.normal(scale=3.0, size=3) if aero else np.zeros(3)
    for name in ["drag_p", *(f"drag_{i}" for i in range(n))]:
        vals[name] = rng.uniform(0.0, 0.3, 2) if aero else np.zeros(2)
    lay = layouts(n).p
    vals.update({f.name: f.default for f in lay if f.name not in vals})  # the rotors' defaults, drawing nothing
    return lay.pack(vals)


def inputs(rng: np.random.Generator, n: int = N_QUAD) -> np.ndarray:
    vals: dict[str, object] = {}
    for i in range(n):
        vals[f"f_{i}"] = rng.uniform(1.0, 20.0)
        vals[f"M_{i}"] = 0.2 * rng.normal(size=3)
    return layouts(n).u.pack(vals)


def problem(seed: int, planar: bool = True, n: int = N_QUAD,
            aero: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return state(rng, n), inputs(rng, n), params(rng, planar, n, aero)
