"""The one source of truth for the vector layouts of the public interface.

Every vector that crosses the boundary of a generated function -- the state
``x``, the input ``u``, the parameters ``p`` and the gains ``k`` -- is described
here once, as an ordered list of named fields.  ``derive/`` builds its symbols
from these layouts, the runtime packs and unpacks with them, the tests index
with them and the contract, ``docs/interface.md``, is printed from them, so none of
those can drift from it without this module changing.

Matrices are flattened row by row (NumPy's default ``reshape``), which is the
contract's convention for every rotation matrix and inertia.  Quadrotor ``i``
(``i = 0 .. N-1``) owns the fields suffixed ``_i``; ``layouts(n)`` builds them for any N >= 3.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from math import cos, pi, prod, sin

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


RULES = ("positive", "nonnegative", "finite", "inertia")
"""What a declared value must satisfy (cablesus.scenario.config checks each, one line per failure):

* ``positive``: every entry finite and > 0;
* ``nonnegative``: every entry finite and >= 0;
* ``finite``: every entry finite;
* ``inertia``: a 3x3 rigid-body inertia: symmetric, positive definite, principal moments obeying the
  triangle inequality.
"""


@dataclass(frozen=True)
class Field:
    """One named block of a flat vector.

    ``rate`` names the field that moves it: every group field has one, and a vector field that is a
    configuration coordinate (a position, a length) names its velocity.  A *declared* field -- every
    parameter and gain -- also carries the scenario ``key`` that sets it (a TOML path such as
    ``plate.mass`` or ``quadrotor[2].drag``), its ``default`` (the paper's) and the ``rule`` its value obeys.
    """

    name: str
    shape: tuple[int, ...]
    unit: str
    doc: str
    kind: str = VECTOR
    rate: str | None = None
    key: str | None = None
    default: object = None
    rule: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"field {self.name!r}: kind must be one of {KINDS}, not {self.kind!r}")
        if self.kind != VECTOR and self.rate is None:
            raise ValueError(f"field {self.name!r}: a group field needs its rate field")
        if (self.key is None) != (self.rule is None) or self.rule is not None and self.rule not in RULES:
            raise ValueError(f"field {self.name!r}: a declared field needs a key and one of the rules {RULES}")
        if self.key is not None and np.shape(self.default) != (self.shape if self.size > 1 else ()):
            raise ValueError(f"field {self.name!r}: default {self.default!r} does not have shape {self.shape}")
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

    def defaults(self) -> np.ndarray:
        """The flat vector of every declared default (the paper's parameters or gains)."""
        return self.pack({f.name: f.default for f in self.fields})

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


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """The angle of rotation(s) R (shape (..., 3, 3)) from the identity, in degrees: a plate's attitude error."""
    R = np.asarray(R)
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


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
            Field("o_p", (3,), "m", "plate centre of mass, inertial", rate="v_p"),
            Field("v_p", (3,), "m/s", "plate velocity, inertial"),
            Field("R_p", (3, 3), "1", "plate attitude, body to inertial", ROTATION, "W_p"),
            Field("W_p", (3,), "rad/s", "plate angular velocity, body frame"),
            Field("r_b", (2,), "m", "ball position on the plate, plate frame (x, y)", rate="v_b"),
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


# The paper's values (Section IV) and the ones it leaves open (chosen in docs/scenario.md).
PLATE_INERTIA = ((0.006, 0.0, 0.0), (0.0, 0.008, 0.0), (0.0, 0.0, 0.012))  # printed
QUAD_INERTIA = ((0.0820, 0.0, 0.0), (0.0, 0.0845, 0.0), (0.0, 0.0, 0.1377))  # Lee, Sreenath, Kumar (CDC 2013)
ATTACHMENT_RADIUS = 0.15  # inside the 0.36 m x 0.31 m plate that J_p implies for m_p


def attachment(i: int, n: int) -> tuple[float, float, float]:
    """Attachment i of n, evenly spaced on the ATTACHMENT_RADIUS circle (the paper's three for n = 3)."""
    ang = 2 * pi * i / n
    return tuple(round(ATTACHMENT_RADIUS * v, 12) for v in (cos(ang), sin(ang), 0.0))


def _params(n: int) -> VectorLayout:
    """p: each entry declared once, with the scenario key that sets it, the paper's default and its rule.

    The wind, drag and rotor entries come after every one of the paper's, so that its offsets never move."""
    return VectorLayout(
        "p",
        [
            Field("m_p", (1,), "kg", "plate mass", key="plate.mass", default=0.75, rule="positive"),
            Field("m_b", (1,), "kg", "ball mass", key="ball.mass", default=0.1, rule="positive"),
            Field("J_p", (3, 3), "kg m^2", "plate inertia about its centre of mass, body frame",
                  key="plate.inertia", default=PLATE_INERTIA, rule="inertia"),
            Field("g", (1,), "m/s^2", "gravitational acceleration (gravity is -g e3)", key="gravity",
                  default=9.81, rule="positive"),
        ]
        + [
            f
            for i in range(n)
            for f in (
                Field(f"m_{i}", (1,), "kg", f"quadrotor {i} mass", key=f"quadrotor[{i}].mass", default=0.755,
                      rule="positive"),
                Field(f"J_{i}", (3, 3), "kg m^2", f"quadrotor {i} inertia, body frame",
                      key=f"quadrotor[{i}].inertia", default=QUAD_INERTIA, rule="inertia"),
                Field(f"l_{i}", (1,), "m", f"cable {i} length", key=f"quadrotor[{i}].cable_length", default=1.0,
                      rule="positive"),
                Field(f"x_{i}", (3,), "m", f"cable {i} attachment point, plate frame",
                      key=f"quadrotor[{i}].attachment", default=attachment(i, n), rule="finite"),
            )
        ]
        + [
            Field("wind", (3,), "m/s", "wind velocity, inertial, constant", key="wind", default=(0.0, 0.0, 0.0),
                  rule="finite"),
            Field("drag_p", (2,), "N s/m, N s^2/m^2", "plate drag [c1, c2]: -(c1 + c2 |v_rel|) v_rel, "
                  "v_rel = v_p - wind", key="plate.drag", default=(0.0, 0.0), rule="nonnegative"),
        ]
        + [Field(f"drag_{i}", (2,), "N s/m, N s^2/m^2", f"quadrotor {i} drag [c1, c2], as the plate's",
                 key=f"quadrotor[{i}].drag", default=(0.0, 0.0), rule="nonnegative") for i in range(n)]
        + [f for i in range(n) for f in _rotor_params(i)],
        "physical parameters",
    )


def _rotor_params(i: int) -> list[Field]:
    """Quadrotor i's four rotors (docs/derivation.md, the rotor stage): read only by the rotor closed loops;
    a scenario without ``[quadrotor.rotors]`` flies the ideal actuators and these defaults are inert."""
    def rotor(name: str, unit: str, doc: str, key: str, default: float, rule: str) -> Field:
        return Field(f"{name}_{i}", (1,), unit, f"quadrotor {i} {doc}", key=f"quadrotor[{i}].rotors.{key}",
                     default=default, rule=rule)
    return [
        rotor("rotor_arm", "m", "rotor arm: rotor j at arm (cos(pi/4 + j pi/2), sin(pi/4 + j pi/2), 0), body frame",
              "arm", 0.17, "positive"),
        rotor("thrust_min", "N", "least thrust of each rotor", "thrust_min", 0.0, "nonnegative"),
        rotor("thrust_max", "N", "greatest thrust of each rotor", "thrust_max", 5.0, "positive"),
        rotor("yaw_coefficient", "m", "yaw moment per newton of rotor thrust (spins s = +1, -1, +1, -1)",
              "yaw_coefficient", 0.016, "positive"),
        rotor("time_constant", "s", "first-order lag of each rotor's thrust toward its command (0: none)",
              "time_constant", 0.03, "nonnegative"),
    ]


def _gain(name: str, default: float, doc: str, unit: str = "", rule: str = "positive") -> Field:
    return Field(name, (1,), unit, doc, key=f"gains.{name}", default=default, rule=rule)


_PAPER_GAINS = {"k1": 4.0, "k2": 4.0, "k3": 2.0, "k4": 1.0, "k5": 3.0, "k6": 2.25, "k7": 900.0, "k8": 60.0}
_GAINS = VectorLayout(
    "k",
    [_gain(name, value, f"paper's gain {name}") for name, value in _PAPER_GAINS.items()]
    + [
        _gain("kR", 8.81, "quadrotor attitude gain k_R"),
        _gain("kW", 2.54, "quadrotor angular-velocity gain k_Omega"),
        _gain("eps", 0.1, "time-scale parameter epsilon of the attitude loop"),
        _gain("z_d", 0.0, "target plate height", "m", "finite"),
        _gain("k_int", 0.0, "internal tension: null-space pull spreading the cables (0: the paper)", "N",
              "nonnegative"),
        _gain("k_lead", 0.0, "lead on the motors' lag (with [quadrotor.rotors]): each motor is driven at its "
              "command plus k_lead times the command's excess over its thrust, within the rotor's range (0: none)",
              "", "nonnegative"),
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
    """The layouts for ``n`` quadrotors (n >= 3): x = 22 + 18 n, u = 4 n, p = 17 + 21 n."""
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
        Field("rho", (n,), "m", "distance from each attachment point to its quadrotor (l_i while taut)",
              rate="rho_dot"),
        Field("rho_dot", (n,), "m/s", "its rate (0 while taut)"),
    ], "slack-cable state")


ROTORS_PER_QUADROTOR = 4


@cache
def rotor_state(base: VectorLayout, n: int) -> VectorLayout:
    """A plant state (``x`` or ``x_slack``) followed by the actual thrust of every rotor (docs/derivation.md,
    the rotor stage): quadrotor i's rotor j at 4 i + j, each lagging its command."""
    return VectorLayout(base.name + "_rotors", list(base.fields) + [
        Field("rotor_thrust", (ROTORS_PER_QUADROTOR * n,), "N",
              "the actual thrust of every rotor, quadrotor i's rotor j at 4 i + j")],
        base.doc + " with the rotors' thrusts")


def command_size(n: int) -> int:
    """Size of the predictive controller's command v = [U1 (3); U2 (3); lam_null (3N)] (docs/transport.md)."""
    return 6 + 3 * n


def commanded_state(base: VectorLayout, n: int, order: int) -> VectorLayout:
    """A state followed by the predictive controller's command filter state c = [v; v'; ...; v^(order-1)],
    which the integrator carries between samples (docs/transport.md)."""
    m = command_size(n)
    return VectorLayout(base.name + "_cmd", list(base.fields) + [
        Field("v", (m,), "-", "the command: U1 (m/s^2), U2 (rad/s^2), lam_null (N, plate frame)")] + [
        Field(f"v_d{j}", (m,), "-", f"its derivative of order {j}") for j in range(1, order)],
        base.doc + " with the predictive controller's command filter")


PAPER = layouts(N_QUAD)
X, X_BP, U, P, K = PAPER.x, PAPER.x_bp, PAPER.u, PAPER.p, PAPER.k
LAYOUTS: dict[str, VectorLayout] = PAPER.as_dict()
