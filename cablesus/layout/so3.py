"""The layout contract's kinds in CasADi, written once: hat, vee, mat, flat and the state rates.

Part of the contract with ``cablesus.layout`` (a rotation is flattened row by row): the derivation
(derive/) and the runtime (the predictive controller's OCP) both build on it, so neither restates it.

Every function works on SX and MX alike.  ``state_rates`` is the one place the
kinematics of each field kind (``cablesus.layout.KINDS``) is written for the
generated functions: a rotation R moves by R hat(W) (body rate), a direction q
by w x q (spatial rate), a vector coordinate by its velocity field, and a
velocity field by its solved acceleration.
"""

from __future__ import annotations

import casadi as ca

from cablesus.layout import DIRECTION, ROTATION, VectorLayout


def hat(v):
    """The skew matrix of a 3-vector: hat(v) w = v x w."""
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def vee(S):
    """The inverse of hat on skew matrices."""
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])


def mat(v):
    """3x3 from its row-major flattening (the contract's; CasADi's reshape is column-major)."""
    return ca.reshape(v, 3, 3).T


def flat(M):
    """Row-major flattening of a matrix."""
    return ca.reshape(M.T, M.numel(), 1)


def fields(layout: VectorLayout, vec) -> dict:
    """Each field of ``layout`` as a slice of the flat ``vec``."""
    return {f.name: vec[layout.slice(f.name)] for f in layout}


def state_rates(layout: VectorLayout, vec, accelerations: dict):
    """d/dt of ``vec`` (laid out as ``layout``): the kinematics of each kind, and ``accelerations[name]``
    for each velocity field ``name``."""
    f = fields(layout, vec)
    parts = dict(accelerations)
    for fl in layout:
        if fl.kind == ROTATION:
            parts[fl.name] = flat(ca.mtimes(mat(f[fl.name]), hat(f[fl.rate])))
        elif fl.kind == DIRECTION:
            parts[fl.name] = ca.cross(f[fl.rate], f[fl.name])
        elif fl.rate is not None:
            parts[fl.name] = f[fl.rate]
    missing = [fl.name for fl in layout if fl.name not in parts]
    if missing:
        raise KeyError(f"no rate for {missing}: give their accelerations")
    return ca.vertcat(*[parts[fl.name] for fl in layout])
