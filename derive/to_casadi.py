"""SymPy expressions to CasADi SX, and the small dense solves we emit."""

from __future__ import annotations

import sys

import casadi as ca
import sympy as sp

sys.setrecursionlimit(max(sys.getrecursionlimit(), 20000))


class SympyToSX:
    """Translate SymPy trees into SX, sharing every repeated subtree.

    ``env`` maps SymPy symbols to SX expressions (usually the entries of the
    function's symbolic inputs, or already-solved unknowns).  Equal SymPy
    subtrees map to one SX node, which is most of the common-subexpression
    elimination; ``casadi.cse`` finishes the job on the assembled outputs.
    """

    def __init__(self, env: dict[sp.Symbol, ca.SX]) -> None:
        self.memo: dict[sp.Basic, ca.SX] = dict(env)

    def bind(self, env: dict[sp.Symbol, ca.SX]) -> None:
        self.memo.update(env)

    def matrix(self, m: sp.Matrix) -> ca.SX:
        m = sp.Matrix(m)
        out = ca.SX(m.rows, m.cols)
        for r in range(m.rows):
            for c in range(m.cols):
                out[r, c] = self(m[r, c])
        return out

    def __call__(self, e: sp.Basic) -> ca.SX:
        hit = self.memo.get(e)
        if hit is not None:
            return hit
        if e.is_Symbol:
            raise KeyError(f"no CasADi value bound for symbol {e}")
        if e.is_Number:
            val = ca.SX(float(e))
        elif e.is_Add:
            terms = [self(a) for a in e.args]
            val = terms[0]
            for t in terms[1:]:
                val = val + t
        elif e.is_Mul:
            val = self._mul(e)
        elif e.is_Pow:
            val = self._pow(e)
        else:
            raise TypeError(f"cannot translate {type(e).__name__}: {e}")
        self.memo[e] = val
        return val

    def _mul(self, e: sp.Mul) -> ca.SX:
        coeff, factors = e.as_coeff_mul()
        num: list[ca.SX] = []
        den: list[ca.SX] = []
        for f in factors:
            if f.is_Pow and f.exp.is_Integer and f.exp < 0:
                den.append(self(f.base ** (-f.exp)))
            else:
                num.append(self(f))
        val = num[0] if num else ca.SX(1.0)
        for f in num[1:]:
            val = val * f
        if den:
            d = den[0]
            for f in den[1:]:
                d = d * f
            val = val / d
        if coeff == -1:
            val = -val
        elif coeff != 1:
            val = float(coeff) * val
        return val

    def _pow(self, e: sp.Pow) -> ca.SX:
        base, n = e.base, e.exp
        b = self(base)
        if n.is_Integer:
            k = int(n)
            if k < 0:
                return 1 / self(base ** (-k))
            if k == 2:
                return b * b
            return ca.power(b, k) if k > 3 else (b * b * b if k == 3 else b)
        if n == sp.Rational(1, 2):
            return ca.sqrt(b)
        if n == sp.Rational(-1, 2):
            return 1 / ca.sqrt(b)
        raise TypeError(f"unsupported power {e}")


def ldl_solve(A: ca.SX, b: ca.SX) -> ca.SX:
    """Solve A x = b for symmetric positive definite A by L D L^T, unpivoted.

    Only the lower triangle of A is read.  Positive definiteness is what makes
    the unpivoted factorization safe: every mass matrix solved here is one
    (tested), and no square root enters the graph.
    """
    n = A.shape[0]
    L = [[ca.SX(0)] * n for _ in range(n)]
    D = [ca.SX(0)] * n
    Dinv = [ca.SX(0)] * n
    for j in range(n):
        LD = [L[j][k] * D[k] for k in range(j)]
        d = A[j, j]
        for k in range(j):
            d = d - LD[k] * L[j][k]
        D[j] = d
        Dinv[j] = 1 / d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * LD[k]
            L[i][j] = s * Dinv[j]
    cols = []
    for c in range(b.shape[1]):
        y = [b[i, c] for i in range(n)]
        for i in range(n):
            for k in range(i):
                y[i] = y[i] - L[i][k] * y[k]
        z = [y[i] * Dinv[i] for i in range(n)]
        for i in reversed(range(n)):
            for k in range(i + 1, n):
                z[i] = z[i] - L[k][i] * z[k]
        cols.append(ca.vertcat(*z))
    return ca.horzcat(*cols)
