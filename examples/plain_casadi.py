"""Use the generated model with nothing but CasADi and NumPy (no cablesus import).

    python examples/plain_casadi.py [GENERATED_DIR]
"""

import sys
from pathlib import Path

import casadi as ca
import numpy as np

gen = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "generated"
full_dynamics = ca.Function.load(str(gen / "full_dynamics.casadi"))  # xdot = f(x, u, p)
closed_loop = ca.Function.load(str(gen / "closed_loop.casadi"))      # xdot = f(x, p, k)
print(full_dynamics)

# Hover: level plate at rest, vertical cables, thrust along body z (layouts in docs/interface.md).
x = np.zeros(76)
x[6:15] = np.eye(3).ravel()                       # R_p, row by row
for i in range(3):
    x[22 + 18 * i: 25 + 18 * i] = [0, 0, 1]       # q_i
    x[28 + 18 * i: 37 + 18 * i] = np.eye(3).ravel()  # R_i
p = np.zeros(full_dynamics.size1_in(2))      # sizes from the function; the rest of p (wind, drag) 0
p[0], p[1], p[2:11], p[11] = 0.75, 0.1, np.diag([0.006, 0.008, 0.012]).ravel(), 9.81
for i in range(3):
    b = 12 + 14 * i
    ang = 2 * np.pi * i / 3
    p[b], p[b + 1:b + 10], p[b + 10] = 0.755, np.diag([0.082, 0.0845, 0.1377]).ravel(), 1.0
    p[b + 11:b + 14] = [0.15 * np.cos(ang), 0.15 * np.sin(ang), 0]
u = np.zeros(12)
u[0::4] = (0.85 * 9.81) / 3 + 0.755 * 9.81       # each thrust carries its quadrotor and a third of the load
xdot = np.asarray(full_dynamics(x, u, p)).ravel()
print("hover: max |xdot| =", np.abs(xdot).max())

# the same in MX, for an optimal-control problem: a symbolic call and its Jacobian
X = ca.MX.sym("x", 76)
A = ca.Function("A", [X], [ca.jacobian(full_dynamics(X, u, p), X)])
print("A at hover:", A(x).shape)
