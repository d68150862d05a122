"""The one source of truth for the vector layouts of the public interface.

Every vector that crosses the boundary of a generated function -- the state
``x``, the input ``u``, the parameters ``p`` and the gains ``k`` -- is described
here once, as an ordered list of named fields.  ``derive/`` builds its symbols
from these layouts, the runtime packs and unpacks with them, the tests index
with them and ``docs/interface.md`` is printed from them, so none of those can
drift from ``shared/interface.md`` without this module changing.

Matrices are flattened row by row (NumPy's default ``reshape``), which is the
contract's convention for every rotation matrix and inertia.  Quadrotor ``i``
(``i = 0 .. N-1``) owns the fields suffixed ``_i``; ``layouts(n)`` builds them for any N >= 3.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from math import prod

import numpy as np

N_QUAD = 3
"""The paper's number of quadrotors: the committed generated/ family (any N >= 3 via ``layouts``)."""


VECTOR, ROTATION, DIRECTION = "vector", "rotation", "direction"
KINDS = (VECTOR, ROTATION, DIRECTION)
"""What a field *is*, which decides how it moves and what keeps it valid:

* ``vector``: an entry of R^n, integrated as it is;
* ``rotation``: a 3x3 matrix on SO(3) with a *body-frame* rate field ``W``:
  dR/dt = R hat(W), so it moves by R <- R exp(hat(theta));
* ``direction``: a unit 3-vector on S^2 with a *spatial* rate field ``w``
  (w . q = 0): dq/dt = w x q, so it moves by q <- exp(hat(phi)) q.

The integrator's groups, the drift checks, the initial-state validation and
the linearization's tangent basis are all read off these kinds.
"""


@dataclass(frozen=True)
class Field:
    """One named block of a flat vector; ``rate`` names the field that moves it (groups only)."""

    name: str
    shape: tuple[int, ...]
    unit: str
    doc: str
    kind: str = VECTOR
    rate: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"field {self.name!r}: kind must be one of {KINDS}, not {self.kind!r}")
        if (self.kind == VECTOR) != (self.rate is None):
            raise ValueError(f"field {self.name!r}: a group field needs its rate field, a vector none")
        if self.kind == ROTATION and self.shape != (3, 3) or self.kind == DIRECTION and self.shape != (3,):
            raise ValueError(f"field {self.name!r}: a {self.kind} has shape "
                             f"{(3, 3) if self.kind == ROTATION else (3,)}, not {self.shape}")

    @property
    def size(self) -> int:
        return prod(self.shape)

    @property
    def tangent_size(self) -> int:
        """Dimension of the coordinates the integrator moves it by (3 for a group: its algebra)."""
        return self.size if self.kind == VECTOR else 3


class VectorLayout:
    """An ordered set of fields packed into one flat vector."""

    def __init__(self, name: str, fields: list[Field], doc: str) -> None:
        self.name = name
        self.doc = doc
        self.fields: tuple[Field, ...] = tuple(fields)
        self._slices: dict[str, slice] = {}
        start = 0
        for f in self.fields:
            if f.name in self._slices:
                raise ValueError(f"duplicate field {f.name!r} in layout {name!r}")
            self._slices[f.name] = slice(start, start + f.size)
            start += f.size
        self.size = start

    def __iter__(self) -> Iterator[Field]:
        return iter(self.fields)

    def __contains__(self, name: object) -> bool:
        return name in self._slices

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def field(self, name: str) -> Field:
        return self.fields[self.names.index(name)]

    def slice(self, name: str) -> slice:
        """The slice of field ``name`` in the flat vector."""
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"{self.name} has no field {name!r}") from None

    def of_kind(self, kind: str) -> list[Field]:
        """The fields of one kind, in layout order."""
        return [f for f in self.fields if f.kind == kind]

    @property
    def tangent_size(self) -> int:
        """Size of the integrator's local coordinates: 3 per group field, the size of every vector field."""
        return sum(f.tangent_size for f in self.fields)

    def entry_names(self) -> list[str]:
        """One name per scalar entry, e.g. ``R_p[0][1]``: for docs and CSV headers."""
        out: list[str] = []
        for f in self.fields:
            if f.size == 1:
                out.append(f.name)
            else:
                for idx in np.ndindex(*f.shape):
                    out.append(f"{f.name}" + "".join(f"[{j}]" for j in idx))
        return out

    def unpack(self, vec: np.ndarray) -> dict[str, np.ndarray]:
        """Split ``vec`` (shape ``(..., size)``) into fields of shape ``(..., *shape)``."""
        vec = np.asarray(vec)
        if vec.shape[-1] != self.size:
            raise ValueError(f"{self.name} has {self.size} entries, got shape {vec.shape}")
        lead = vec.shape[:-1]
        return {f.name: vec[..., self._slices[f.name]].reshape(*lead, *f.shape) for f in self.fields}

    def pack(self, values: Mapping[str, object] | None = None, **kw: object) -> np.ndarray:
        """Build the flat vector from every field, given by name (row-major for matrices)."""
        values = {**(values or {}), **kw}
        missing = [n for n in self.names if n not in values]
        unknown = [n for n in values if n not in self._slices]
        if missing or unknown:
            raise KeyError(f"{self.name}.pack: missing {missing}, unknown {unknown}")
        out = np.empty(self.size)
        for f in self.fields:
            val = np.asarray(values[f.name], dtype=float)
            if val.size != f.size:
                raise ValueError(f"{self.name}.{f.name} needs {f.size} entries, got {val.size}")
            out[self._slices[f.name]] = val.reshape(-1)
        return out


def _quad_state(i: int) -> list[Field]:
    return [
        Field(f"q_{i}", (3,), "1", f"unit vector along cable {i}, attachment point to quadrotor {i}",
              DIRECTION, f"w_{i}"),
        Field(f"w_{i}", (3,), "rad/s", f"cable {i} angular velocity, inertial, w_{i}.q_{i} = 0"),
        Field(f"R_{i}", (3, 3), "1", f"quadrotor {i} attitude, body to inertial", ROTATION, f"W_{i}"),
        Field(f"W_{i}", (3,), "rad/s", f"quadrotor {i} angular velocity, body frame"),
    ]


def _state(n: int) -> VectorLayout:
    return VectorLayout(
        "x",
        [
            Field("o_p", (3,), "m", "plate centre of mass, inertial"),
            Field("v_p", (3,), "m/s", "plate velocity, inertial"),
            Field("R_p", (3, 3), "1", "plate attitude, body to inertial", ROTATION, "W_p"),
            Field("W_p", (3,), "rad/s", "plate angular velocity, body frame"),
            Field("r_b", (2,), "m", "ball position on the plate, plate frame (x, y)"),
            Field("v_b", (2,), "m/s", "ball velocity relative to the plate, plate frame"),
        ]
        + [f for i in range(n) for f in _quad_state(i)],
        "full state",
    )


BALL_PLATE_FIELDS = ("o_p", "v_p", "R_p", "W_p", "r_b", "v_b")
"""The ball-plate state ``x_bp``: the first fields of ``x``, the same for every N."""


def _inputs(n: int) -> VectorLayout:
    return VectorLayout(
        "u",
        [
            f
            for i in range(n)
            for f in (
                Field(f"f_{i}", (1,), "N", f"quadrotor {i} thrust along its body z axis"),
                Field(f"M_{i}", (3,), "N m", f"quadrotor {i} moment, body frame"),
            )
        ],
        "inputs",
    )


def _params(n: int) -> VectorLayout:
    return VectorLayout(
        "p",
        [
            Field("m_p", (1,), "kg", "plate mass"),
            Field("m_b", (1,), "kg", "ball mass"),
            Field("J_p", (3, 3), "kg m^2", "plate inertia about its centre of mass, body frame"),
            Field("g", (1,), "m/s^2", "gravitational acceleration (gravity is -g e3)"),
        ]
        + [
            f
            for i in range(n)
            for f in (
                Field(f"m_{i}", (1,), "kg", f"quadrotor {i} mass"),
                Field(f"J_{i}", (3, 3), "kg m^2", f"quadrotor {i} inertia, body frame"),
                Field(f"l_{i}", (1,), "m", f"cable {i} length"),
                Field(f"x_{i}", (3,), "m", f"cable {i} attachment point, plate frame"),
            )
        ],
        "physical parameters",
    )


_GAINS = VectorLayout(
    "k",
    [Field(f"k{j}", (1,), "", f"paper's gain k{j}") for j in range(1, 9)]
    + [
        Field("kR", (1,), "", "quadrotor attitude gain k_R"),
        Field("kW", (1,), "", "quadrotor angular-velocity gain k_Omega"),
        Field("eps", (1,), "", "time-scale parameter epsilon of the attitude loop"),
        Field("z_d", (1,), "m", "target plate height"),
        Field("k_int", (1,), "N", "internal tension: null-space pull spreading the cables (0: the paper)"),
    ],
    "controller gains",
)


@dataclass(frozen=True)
class Layouts:
    """Every layout of the model with ``n`` quadrotors: x, x_bp, u, p, k (k is the same for every n)."""

    n: int
    x: VectorLayout
    x_bp: VectorLayout
    u: VectorLayout
    p: VectorLayout
    k: VectorLayout

    def as_dict(self) -> dict[str, VectorLayout]:
        return {"x": self.x, "x_bp": self.x_bp, "u": self.u, "p": self.p, "k": self.k}

    def quadrotors(self) -> range:
        """The quadrotor (and cable) indices 0 .. n-1."""
        return range(self.n)


MIN_QUADROTORS = 3
"""Fewer than three cables cannot hold the plate's attitude (A A^T is singular)."""


@cache
def layouts(n: int) -> Layouts:
    """The layouts for ``n`` quadrotors (n >= 3): x = 22 + 18 n, u = 4 n, p = 12 + 14 n."""
    if isinstance(n, bool) or not isinstance(n, int) or n < MIN_QUADROTORS:
        raise ValueError(f"the model needs an integer number of quadrotors >= {MIN_QUADROTORS}, not {n!r}")
    x = _state(n)
    x_bp = VectorLayout("x_bp", [x.field(name) for name in BALL_PLATE_FIELDS], "ball-plate state")
    return Layouts(n, x, x_bp, _inputs(n), _params(n), _GAINS)


def _count(size: int, base: int, per: int, what: str) -> int:
    n, rest = divmod(size - base, per)
    if rest or n < MIN_QUADROTORS:
        raise ValueError(f"{what} of {size} entries fits no model ({base} + {per} N with N >= {MIN_QUADROTORS})")
    return n


def for_state(size: int) -> Layouts:
    """The layouts whose state has ``size`` entries."""
    x0, per = _state(0).size, _state(1).size - _state(0).size
    return layouts(_count(size, x0, per, "a state"))


def for_params(size: int) -> Layouts:
    """The layouts whose parameter vector has ``size`` entries."""
    p0, per = _params(0).size, _params(1).size - _params(0).size
    return layouts(_count(size, p0, per, "a parameter vector"))


@cache
def slack_state(n: int) -> VectorLayout:
    """The state of the slack-cable model (docs/slack.md): x, then each cable's length rho_i <= l_i from its
    attachment point to quadrotor i and its rate.  q_i and w_i keep their meaning: the unit vector from the
    attachment point to quadrotor i and its angular velocity, taut or slack."""
    x = layouts(n).x
    return VectorLayout("x_slack", list(x.fields) + [
        Field("rho", (n,), "m", "distance from each attachment point to its quadrotor (l_i while taut)"),
        Field("rho_dot", (n,), "m/s", "its rate (0 while taut)"),
    ], "slack-cable state")


PAPER = layouts(N_QUAD)
X, X_BP, U, P, K = PAPER.x, PAPER.x_bp, PAPER.u, PAPER.p, PAPER.k
X_BP_SIZE = X_BP.size
LAYOUTS: dict[str, VectorLayout] = PAPER.as_dict()
