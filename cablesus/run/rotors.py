"""The rotor stage of a run (``[quadrotor.rotors]``, docs/vehicles.md): which generated closed loop, on which
state, from which start, and when a quadrotor counts as saturated.

A scenario with rotors runs the rotor closed loops of the generated family instead of the ideal
actuators' (the same controller, its (f_i, M_i) mixed onto four rotors, desaturated by priority, clipped
and lagged: derive/closed_loop.py's ``drive``), on ``rotor_state(base)``: the plant's state followed by
the actual thrust of every rotor.  At t = 0 every rotor is at its command: the motors spin as asked.
"""

from __future__ import annotations

import numpy as np

from cablesus.layout import VectorLayout, rotor_state
from cablesus.model import loader

SATURATION_TOL = 1e-3
"""N: a quadrotor is *saturated* where its rotors' commands miss their demands by more than this
(``shortfall_i = max_j |command_j - demand_j|``, the generated ``rotor_allocation``)."""

LOOPS = {
    "closed_loop_signals": "closed_loop_rotors",
    "closed_loop": "closed_loop_rotors",
    "closed_loop_slack": "closed_loop_slack_rotors",
    "closed_loop_mpc": "closed_loop_mpc_rotors",
    "closed_loop_slack_mpc": "closed_loop_slack_mpc_rotors",
    "closed_loop_thrust": "closed_loop_thrust_rotors",
    "closed_loop_slack_thrust": "closed_loop_slack_thrust_rotors",
}
"""The ideal actuators' closed loop -> the same closed loop with rotors (the spec's names)."""

SIGNALS = {"closed_loop_signals": "closed_loop_rotors_signals",
           "closed_loop_mpc_signals": "closed_loop_mpc_rotors_signals",
           "closed_loop_thrust_signals": "closed_loop_thrust_rotors_signals"}
"""The signals along a recorded run, ideal actuators -> rotors."""

ROTOR_SIGNALS = ("rotor_command", "rotor_thrust", "shortfall", "u_applied")
"""What the rotor closed loops' signals add: the motors' commands after desaturation and clipping, the
applied thrusts (the state, or with time_constant = 0 the commands), each quadrotor's shortfall and the
applied [f_i; M_i]."""


def loop(name: str, rotors: bool) -> str:
    """The closed loop ``name`` (an ideal actuators' name), with rotors if ``rotors``."""
    return LOOPS[name] if rotors else name


def signals(name: str, rotors: bool) -> str:
    """The signals function ``name`` (closed_loop_signals or closed_loop_mpc_signals), with rotors if asked."""
    return SIGNALS[name] if rotors else name


def state(base: VectorLayout, n: int, rotors: bool) -> VectorLayout:
    """The state a run integrates: ``base`` (x or x_slack), followed by the rotors' thrusts if ``rotors``."""
    return rotor_state(base, n) if rotors else base


def thrust_slice(base: VectorLayout, n: int) -> slice:
    """Where the rotors' thrusts are in ``rotor_state(base, n)``."""
    return rotor_state(base, n).slice("rotor_thrust")


def start(u: np.ndarray, p: np.ndarray, family=None) -> np.ndarray:
    """The rotors' thrusts at t = 0: each rotor at its command for the controller's u = [f_i; M_i] (4N)."""
    command = loader.load("rotor_allocation", family=family)(np.asarray(u, float), p)[0]
    return np.asarray(command, float).ravel()


def saturated(shortfall: np.ndarray) -> np.ndarray:
    """(n, N) bool: where each quadrotor's shortfall is above SATURATION_TOL."""
    return np.asarray(shortfall) > SATURATION_TOL
