"""The controller a scenario asks for: ``[controller]``, and for the predictive one ``[reference]`` and ``[mpc]``.

The paper's partial feedback linearization (``pfl``, the default) takes no
tables; ``mpc`` (docs/transport.md) takes a reference for the plate and the
predictive controller's settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from cablesus.layout import Layouts
from cablesus.scenario.values import ScenarioError, check_keys, read_array, read_number, read_table, setting, suggestion

CONTROLLERS = ("pfl", "mpc")
CONTROL_TABLES = ("controller", "reference", "mpc")
"""The tables that choose the controller; [reference] and [mpc] belong to kind = "mpc" only."""


@dataclass
class MPCOptions:
    """``[mpc]``: the predictive controller's settings (docs/transport.md), each declared once."""

    rate: float = setting(50.0, "positive", "Hz", "samples per second; between them the command filter moves "
                                                  "the command to the plan's")
    tension_min: float = setting(0.5, "positive", "N", "smallest desired |mu_i| on every predicted node")
    tension_max: float = setting(30.0, "positive", "N", "largest desired |mu_i| on every predicted node")
    cone: float = setting(45.0, "positive", "deg", "half-angle about e3 of the cone every mu_i stays in")
    horizon: float = setting(1.2, "positive", "s", "prediction horizon")
    nodes: int = setting(16, "count", "", "OCP intervals over the horizon")
    cable_rate: float = setting(10.0, "positive", "rad/s", "how fast the plan may turn a desired tension (a "
                                                          "cable's direction): each horizontal component of "
                                                          "d/dt (mu_i/|mu_i|) within +-cable_rate")
    command_bandwidth: float = setting(60.0, "positive", "rad/s", "the pole (of order 5) of the filter that "
                                                                   "takes the command to each plan's value, smoothly")
    accel_rate: float = setting(100.0, "positive", "m/s^3", "how fast the plan may change its plate "
                                                            "acceleration command U1 (each entry)")
    angular_accel_rate: float = setting(1000.0, "positive", "rad/s^3", "how fast the plan may change its plate "
                                                                       "angular acceleration command U2 (each entry)")
    tension_rate: float = setting(500.0, "positive", "N/s", "how fast the plan may change its internal "
                                                            "tensions (each coordinate)")
    first_move: float = setting(0.5, "positive", "", "how far (in the command's units, 2-norm) the plan's "
                                                     "first target may lead the command filter")
    first_accel: float = setting(math.inf, "positive_or_inf", "m/s^2, rad/s^2",
                                 "with every cable \"commanded\" (the plan chooses the first command and the "
                                 "cables are set along it): how far each plate acceleration of that first "
                                 "command may be from rest (inf: unbounded)")
    spin_weight: float = setting(0.3, "positive", "s^2/rad^2", "the plan's weight on the plate's angular "
                                                               "velocity W_p (per node)")
    target_steps: int = setting(1, "steps", "", "steps of the filter's target within a sample: 1 holds each "
                                                "sample's target, more ramp it from the last one in that many")
    solver: str = setting("rti", ("rti", "ipopt"), "", "one real-time iteration per sample (HPIPM), or "
                                                        "ipopt to convergence (the baseline)")
    model: str = setting("command", ("command", "thrust"), "", "the plan's model: the ideal-PFL plate under a "
                         "filtered command that the paper's inner loops realize (docs/transport.md), or plate, "
                         "ball, cables and point-mass quadrotors under planned thrust vectors that the attitude "
                         "loops track (docs/vehicles.md)")
    tilt_max: float = setting(35.0, "positive", "deg", "model thrust: largest angle of each planned thrust vector "
                                                       "from the vertical")
    thrust_rate: float = setting(30.0, "positive", "N/s", "model thrust: how fast the plan may change each entry "
                                                          "of each thrust vector")
    thrust_headroom: float = setting(0.25, "positive", "", "model thrust, with rotors: the fraction of each "
                                     "quadrotor's collective thrust range kept free at either end for its moments")

    @classmethod
    def from_section(cls, sec: dict[str, Any]) -> MPCOptions:
        """The validated [mpc] table (every key optional), with the checks across its settings."""
        check_keys(sec, {f.name for f in fields(cls)}, "mpc.")
        m = cls(**read_table(cls, {**{f.name: f.default for f in fields(cls)}, **sec}, "mpc"))
        if m.tension_min >= m.tension_max:
            raise ScenarioError("mpc.tension_min", f"must be < mpc.tension_max = {m.tension_max:g} N, "
                                                   f"got {m.tension_min:g}")
        if m.cone >= 90:
            raise ScenarioError("mpc.cone", f"must be < 90 deg (every cable above its attachment), got {m.cone:g}")
        if m.thrust_headroom >= 0.5:
            raise ScenarioError("mpc.thrust_headroom", f"must be < 0.5 (a fraction kept at either end of the "
                                                       f"thrust range), got {m.thrust_headroom:g}")
        if m.tilt_max >= 90:
            raise ScenarioError("mpc.tilt_max", f"must be < 90 deg, got {m.tilt_max:g}")
        if m.model == "thrust" and m.solver == "ipopt":
            raise ScenarioError("mpc.solver", "ipopt is the command model's baseline only; mpc.model = \"thrust\" "
                                              "runs the real-time iteration (rti)")
        if m.horizon < 2.0 / m.rate:
            raise ScenarioError("mpc.horizon", f"must cover at least two samples (>= {2.0 / m.rate:g} s), "
                                               f"got {m.horizon:g}")
        return m


@dataclass
class Reference:
    """The plate's reference position: waypoints (t_j, p_j), joined by minimum-jerk segments (rest to rest:
    zero velocity and acceleration at every waypoint), held before the first and after the last."""

    t: np.ndarray          # (m,) increasing
    position: np.ndarray   # (m, 3)

    def at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at each time (shape (len(t), 3) each)."""
        t = np.atleast_1d(np.asarray(t, float))
        pos = np.empty((len(t), 3))
        vel, acc = np.zeros((len(t), 3)), np.zeros((len(t), 3))
        pos[:] = self.position[0]
        for j in range(len(self.t) - 1):
            t0, t1 = self.t[j], self.t[j + 1]
            d = self.position[j + 1] - self.position[j]
            inside = (t >= t0) & (t <= t1)
            tau = (t[inside] - t0) / (t1 - t0)
            s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
            ds = (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4) / (t1 - t0)
            dds = (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / (t1 - t0) ** 2
            pos[inside] = self.position[j] + s[:, None] * d
            vel[inside], acc[inside] = ds[:, None] * d, dds[:, None] * d
        pos[t > self.t[-1]] = self.position[-1]
        return pos, vel, acc


@dataclass
class Control:
    """The controller a scenario asks for: the paper's (``pfl``) or the predictive one with its reference."""

    kind: str = "pfl"
    reference: Reference | None = None
    mpc: MPCOptions | None = None


def check_gains(control: Control, gains: dict[str, Any]) -> None:
    """Refuse the gains (by name) that ``control`` cannot honour: the predictive controller's planner
    allocates its tensions (the generated ``mpc_tensions``) without the inner loop's k_int pull, so with
    k_int > 0 the plan would bound tensions that are never applied."""
    if control.kind == "mpc" and float(gains["k_int"]) > 0:
        raise ScenarioError("gains.k_int", f'must be 0 with controller.kind = "mpc" (its planner\'s tensions '
                                           f"carry no k_int pull, so the plan would bound tensions that are never "
                                           f"applied), got {float(gains['k_int']):g}")


def read_control(tables: dict[str, Any], x0: np.ndarray, z_d: float, lay: Layouts) -> Control:
    """The Control of a scenario's [controller], [reference] and [mpc] tables (``tables``: those present).

    Without a reference, the predictive controller holds the plate where it starts, at height z_d.
    """
    ctrl = tables.get("controller", {})
    if not isinstance(ctrl, dict):
        raise ScenarioError("controller", "must be a table")
    check_keys(ctrl, {"kind"}, "controller.")
    kind = ctrl.get("kind", "pfl")
    if kind not in CONTROLLERS:
        raise ScenarioError("controller.kind", f"must be one of {', '.join(CONTROLLERS)}, got {kind!r}"
                            + suggestion(str(kind), CONTROLLERS))
    for name in ("reference", "mpc"):
        if name in tables and not isinstance(tables[name], dict):
            raise ScenarioError(name, "must be a table")
        if kind == "pfl" and name in tables:
            raise ScenarioError(name, f'[{name}] belongs to controller.kind = "mpc"; the paper\'s "pfl" takes none')
    if kind == "pfl":
        return Control()
    ref = tables.get("reference", {})
    check_keys(ref, {"position", "waypoint"}, "reference.")
    if "position" in ref and "waypoint" in ref:
        raise ScenarioError("reference", "give a position or waypoints, not both")
    if "waypoint" in ref:
        wps = ref["waypoint"]
        if not isinstance(wps, list) or not wps or not all(isinstance(w, dict) for w in wps):
            raise ScenarioError("reference.waypoint", "must be one or more [[reference.waypoint]] tables")
        ts, ps = [], []
        for j, w in enumerate(wps):
            check_keys(w, {"t", "position"}, f"reference.waypoint[{j}].")
            for need in ("t", "position"):
                if need not in w:
                    raise ScenarioError(f"reference.waypoint[{j}].{need}", "is missing")
            ts.append(read_number(w["t"], f"reference.waypoint[{j}].t"))
            if ts[-1] < 0 or j and ts[-1] <= ts[-2]:
                raise ScenarioError(f"reference.waypoint[{j}].t", f"must be >= 0 and after the waypoint before it, "
                                                                 f"got {ts[-1]:g}")
            ps.append(read_array(w["position"], (3,), f"reference.waypoint[{j}].position"))
        reference = Reference(np.array(ts), np.array(ps))
    else:
        o = lay.x.unpack(x0)["o_p"]
        default = [o[0], o[1], z_d]
        reference = Reference(np.zeros(1), read_array(ref.get("position", default), (3,), "reference.position")[None])
    return Control("mpc", reference, MPCOptions.from_section(tables.get("mpc", {})))
