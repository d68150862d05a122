"""The OCP of cablesus/mpc/ocp.py solved to convergence by ipopt: the reference for the real-time iteration's plans."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from cablesus.mpc.ocp import OCP, REF_SIZE, first_node_bounds


@dataclass
class IpoptResult:
    X: np.ndarray
    W: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int


class IpoptBaseline:
    """The same OCP solved to convergence by ipopt (exact Hessian, MUMPS): the reference for plan quality.

    Variables in stage order [x0 w0 x1 w1 ... xN]; constraints per stage [x0 - x_hat (k = 0), gap, path].
    ``solve(x_hat, p, ref, X, W)`` starts from the plan (X, W) and returns an ``IpoptResult``.
    """

    def __init__(self, ocp: OCP, options: dict | None = None) -> None:
        self.ocp = ocp
        K, nx, nw = ocp.settings.nodes, ocp.nx, ocp.nw
        x_hat, p, REF = ca.MX.sym("x_hat", nx), ca.MX.sym("p", ocp.np_), ca.MX.sym("ref", REF_SIZE, K + 1)
        Xs = [ca.MX.sym(f"x{k}", nx) for k in range(K + 1)]
        Ws = [ca.MX.sym(f"w{k}", nw) for k in range(K)]
        v, g, lbg, ubg, J = [], [], [], [], 0
        for k in range(K):
            v += [Xs[k], Ws[k]]
            slack = Ws[k][ocp.nc:]
            J += (0.5 * ca.sumsqr(ocp.residual(Xs[k], Ws[k], REF[:, k])) + ocp.settings.slack_linear * ca.sum1(slack)
                  + 0.5 * ocp.settings.slack_quadratic * ca.sumsqr(slack))
            if k == 0:
                g.append(Xs[0] - x_hat)
                lbg.append(np.zeros(nx))
                ubg.append(np.zeros(nx))
            g.append(ocp.step(Xs[k], Ws[k], p) - Xs[k + 1])
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            g.append(ocp.h(Xs[k], Ws[k], p) + ca.mtimes(ca.DM(ocp.sigma), slack))  # h + S slack >= lh
            lbg.append(first_node_bounds(ocp, free=False) if k == 0 else ocp.lh)
            ubg.append(np.full(ocp.lh.size, np.inf))
        v.append(Xs[K])
        J += 0.5 * ca.sumsqr(ocp.terminal(Xs[K], REF[:, K]))
        opts = {"ipopt": {"print_level": 0, "tol": 1e-8, "max_iter": 500, "sb": "yes"}, "print_time": False}
        if options:
            opts.update(options)
        self.solver = ca.nlpsol("mpc_ipopt", "ipopt", {"x": ca.vertcat(*v), "p": ca.vertcat(x_hat, p, ca.vec(REF)),
                                                      "f": J, "g": ca.vertcat(*g)}, opts)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        xlo, xhi = np.full(nx, -np.inf), np.full(nx, np.inf)  # the command's bounds; the ball-plate state free
        xlo[ocp.command], xhi[ocp.command] = ocp.cmin, ocp.cmax
        free = np.full(nx, np.inf)  # node 0 is x_hat, which may start outside them
        self.lbx = np.concatenate([np.r_[-free if k == 0 else xlo, ocp.wmin] for k in range(K)] + [xlo])
        self.ubx = np.concatenate([np.r_[free if k == 0 else xhi, ocp.wmax] for k in range(K)] + [xhi])

    def solve(self, x_hat, p, ref, X, W) -> IpoptResult:
        """From the plan (X, W) at the plan's state x_hat (or x_bp, ``cablesus.mpc.rti.plan_start``)."""
        from cablesus.mpc.rti import plan_start

        K, nx, nw = self.ocp.settings.nodes, self.ocp.nx, self.ocp.nw
        x_hat = plan_start(self.ocp, x_hat)
        X, W = np.asarray(X, float), np.asarray(W, float)
        v0 = np.concatenate([np.r_[X[:, k], W[:, k]] for k in range(K)] + [X[:, K]])
        par = np.r_[np.asarray(x_hat, float).ravel(), np.asarray(p, float).ravel(),
                    np.asarray(ref, float).reshape(-1, order="F")]
        sol = self.solver(x0=v0, p=par, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        st = self.solver.stats()
        V = np.array(sol["x"]).ravel()
        Xo = np.column_stack([V[k * (nx + nw):k * (nx + nw) + nx] for k in range(K + 1)])
        Wo = np.column_stack([V[k * (nx + nw) + nx:(k + 1) * (nx + nw)] for k in range(K)])
        return IpoptResult(Xo, Wo, float(sol["f"]), bool(st["success"]), st["return_status"], int(st["iter_count"]))


def build_ipopt(ocp: OCP, options: dict | None = None) -> IpoptBaseline:
    """The converged-solve baseline on the same OCP (see ``IpoptBaseline``)."""
    return IpoptBaseline(ocp, options)
