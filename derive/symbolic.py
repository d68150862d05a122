"""SymPy building blocks: symbols laid out like the public vectors, hat/vee."""

from __future__ import annotations

import sympy as sp

from cablesus.layout import VectorLayout

E3 = sp.Matrix([0, 0, 1])
E_PLANE = sp.Matrix([[1, 0], [0, 1], [0, 0]])
"""The paper's E: embeds the ball's plate coordinates (x, y) into R^3."""


def hat(v: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def vee(S: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([S[2, 1], S[0, 2], S[1, 0]])


def cross(a: sp.Matrix, b: sp.Matrix) -> sp.Matrix:
    return hat(a) * b


class Symbols:
    """SymPy symbols for every field of a layout, in the layout's order.

    ``flat`` is the column of all scalar symbols in the order of the flat
    vector, so that a function built from it takes exactly the contract's
    vector.  Fields are exposed as matrices of their declared shape.
    """

    def __init__(self, layout: VectorLayout, prefix: str = "") -> None:
        self.layout = layout
        self.fields: dict[str, sp.Matrix] = {}
        flat: list[sp.Symbol] = []
        for f in layout:
            syms = [sp.Symbol(f"{prefix}{f.name}_{j}", real=True) for j in range(f.size)]
            flat.extend(syms)
            rows, cols = (f.shape[0], 1) if len(f.shape) == 1 else f.shape
            self.fields[f.name] = sp.Matrix(rows, cols, syms)
        self.flat = sp.Matrix(flat)

    def __getitem__(self, name: str) -> sp.Matrix:
        return self.fields[name]

    def scalar(self, name: str) -> sp.Symbol:
        m = self.fields[name]
        if m.shape != (1, 1):
            raise ValueError(f"{name} is not a scalar")
        return m[0]


def vector_symbols(name: str, n: int) -> sp.Matrix:
    return sp.Matrix([sp.Symbol(f"{name}_{j}", real=True) for j in range(n)])


def gradient(expr: sp.Expr, wrt: sp.Matrix) -> sp.Matrix:
    """Column of partial derivatives of a scalar ``expr``."""
    return sp.Matrix([sp.diff(expr, s) for s in wrt])


def jacobian(vec: sp.Matrix, wrt: sp.Matrix) -> sp.Matrix:
    return sp.Matrix(vec).jacobian(wrt)


def at_zero(vec: sp.Matrix, syms: sp.Matrix) -> sp.Matrix:
    """``vec`` with every symbol of ``syms`` set to zero."""
    return vec.xreplace({s: 0 for s in syms})
