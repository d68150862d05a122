"""Every generated closed loop, assembled in one place: the controller, a plant, the command filter.

``closed_loop_functions`` builds them all from the controller (``derive.controller``), the rigid plant
(``derive.plant``) and the slack-cable plant (``derive.slack``):

* the SX bodies, each one CSE pass: ``closed_loop_signals`` (the paper's outer law),
  ``closed_loop_mpc_signals`` (the predictive controller's filtered command), ``closed_loop_mismatch_signals``
  (the controller on p_nominal, the plant on p_plant) and ``closed_loop_no_feedforward``;
* thin MX views of a body: ``controller``, ``closed_loop``, ``controller_health``, ``attitude_errors``,
  ``closed_loop_mismatch``, so the generated C holds the fourth-order command derivatives once;
* a body on the state the integrator carries: ``closed_loop_mpc`` ([x; c]), ``closed_loop_slack``
  (x_slack) and ``closed_loop_slack_mpc`` ([x_slack; c]);
* the same loops with the rotors (derive/rotors.py) between the controller and the plant, on
  ``rotor_state`` (the rotors' thrusts after the plant's state, before c): ``rotor_allocation``, the MX
  bodies ``closed_loop_rotors_signals`` and ``closed_loop_mpc_rotors_signals`` (each calls the heavy body of
  its controller once and the plant on the applied wrench) and ``closed_loop_rotors``,
  ``closed_loop_slack_rotors``, ``closed_loop_mpc_rotors``, ``closed_loop_slack_mpc_rotors``.

* the attitude loops alone tracking planned thrust vectors (``derive.controller.ThrustTracking``, the
  predictive controller's ``[mpc] model = "thrust"``): the body ``closed_loop_thrust_signals`` and its
  ``closed_loop_thrust``, ``closed_loop_slack_thrust`` and rotor versions, on [x; (rotor_thrust;) c], c the
  thrust vectors and ``F_rate`` their rate over the sample.

The controller's input u = [f_0; M_0; ...; f_{N-1}; M_{N-1}] reaches a plant only through ``drive``.
"""

from __future__ import annotations

import casadi as ca

from cablesus.layout import N_QUAD, ROTORS_PER_QUADROTOR, layouts, rotor_state, slack_state
from derive.controller import ControllerBuilder, ThrustTracking
from derive.rotors import Actuation, RotorStage
from derive.slack import guards
from derive.to_casadi import ldl_solve

SIGNALS = ("xdot", "min_mu", "u", "thrust", "tension", "mu_norm", "cable_tension", "min_tension", "cond_AAt",
           "e_R", "e_W")
"""Outputs of ``closed_loop_signals``, the one heavy body every closed-loop function calls."""
MISMATCH = ("xdot", "min_mu", "cable_tension")
"""Outputs of ``closed_loop_mismatch_signals``."""
THRUST_SIGNALS = ("xdot", "min_mu", "u", "thrust", "cable_tension", "min_tension", "e_R", "e_W", "c_rate")
"""Outputs of ``closed_loop_thrust_signals`` (the attitude loops tracking the planned thrust vectors; min_mu is
min |F_i|, where the attitude command b3 = F_i / |F_i| is singular)."""
ROTOR_SIGNALS = ("xdot", "min_mu", "u", "rotor_command", "rotor_thrust", "u_applied", "shortfall", "thrust",
                 "tension", "mu_norm", "cable_tension", "min_tension", "cond_AAt", "e_R", "e_W")
"""Outputs of ``closed_loop_rotors_signals`` (and, with ``c_rate``, of ``closed_loop_mpc_rotors_signals``):
xdot of rotor_state(x), rotor_thrust the applied thrusts, u_applied their wrench; xdot, cable_tension and
min_tension under the applied wrench, the rest the controller's."""


def drive(plant: ca.Function, x, u, p, *rest, rotors: Actuation | None = None):
    """``plant(x, u, p, *rest)`` under the controller's u = [f_i; M_i]: the one place where every generated
    closed loop (``closed_loop_functions``) hands the controller's (f_i, M_i) to a plant (``full_dynamics``,
    ``cable_tension``, ``slack_dynamics``).  ``rotors``: the rotor stage under this u
    (``RotorStage.actuate``, derive/rotors.py): the plant receives the wrench of the rotors' applied thrusts
    instead; the stage's state, the thrusts, follows the plant's (``rotor_state``) and its rate the plant's
    xdot.  (The controller's own feedforward field, ``ControllerBuilder.build``, is its model of the plant,
    not the loop: it assumes the ideal actuators.)"""
    if rotors is None:
        return plant(x, u, p, *rest)
    if rotors.u is not u:
        raise ValueError("drive: the rotor stage was built for another u")
    return plant(x, rotors.u_applied, p, *rest)


def _cond_frobenius(B: ca.SX) -> ca.SX:
    """||B||_F ||B^{-1}||_F: an upper bound of the 2-norm condition number (within n)."""
    inv = ldl_solve(B, ca.SX.eye(B.shape[0]))
    return ca.norm_fro(B) * ca.norm_fro(inv)


def loop_body(name: str, builder: ControllerBuilder, g: dict, plant: dict[str, ca.Function], outputs: tuple[str, ...],
         mismatch: bool = False) -> ca.Function:
    """An SX closed-loop body: the controller ``g = builder.build()`` driving the rigid plant, with ``outputs``
    (of SIGNALS, plus ``c_rate`` for a commanded builder).  ``mismatch``: the plant on its own parameters,
    the input ``p_plant`` (the controller keeps ``p_nominal``)."""
    x, p, k = builder.x, builder.p, builder.k
    p_plant = ca.SX.sym("p_plant", builder.lay.p.size) if mismatch else p
    xdot = drive(plant["full_dynamics"], x, g["u"], p_plant)
    tension = drive(plant["cable_tension"], x, g["u"], p_plant)
    values = {"xdot": xdot, "min_mu": ca.mmin(g["mu_norm"]), "u": g["u"], "thrust": g["thrust"],
              "cable_tension": tension, "min_tension": ca.mmin(tension), "e_R": g["e_R"], "e_W": g["e_W"]}
    if "A" in g:  # the PFL's desired tensions and its allocation (the thrust tracking has neither)
        A = g["A"]
        values.update(tension=g["tension"], mu_norm=g["mu_norm"], cond_AAt=_cond_frobenius(ca.mtimes(A, A.T)))
    if mismatch:
        args, names = [x, p_plant, p, k], ["x", "p_plant", "p_nominal", "k"]
    else:
        args = [x, p, k, *[sym for _, sym in builder.command_inputs]]
        names = ["x", "p", "k", *[name for name, _ in builder.command_inputs]]
        if builder.command_inputs:
            values["c_rate"] = builder.c_rate
    return ca.Function(name, args, ca.cse([values[s] for s in outputs]), names, list(outputs))


def view(name: str, of: ca.Function, outputs: list[str]) -> ca.Function:
    """A thin MX function returning some outputs of the body ``of``: C and ``.casadi`` carry the body once."""
    args = [ca.MX.sym(of.name_in(j), of.sparsity_in(j)) for j in range(of.n_in())]
    res = of.call(dict(zip(of.name_in(), args)))
    return ca.Function(name, args, [res[o] for o in outputs], of.name_in(), outputs)


def on_state(name: str, signals: ca.Function, n: int, slack: ca.Function | None = None,
             rotors: tuple[RotorStage, ca.Function] | None = None) -> ca.Function:
    """The body ``signals`` on the state the integrator carries.

    ``slack`` None: the rigid plant of the body itself, on x; else the slack-cable plant ``slack_dynamics``
    on x_slack, with the active set ``taut``, giving also the tensions (exactly 0 while slack) and the
    guards (``derive.slack.guards``: an event is a guard turning negative).  ``rotors`` (the stage and the
    rigid plant ``full_dynamics``): the rotors between the body's controller and the plant, their thrusts
    appended to the plant's state (``rotor_state``) and their rate to its xdot.  A commanded body
    (``closed_loop_mpc_signals``) takes the command filter's state c after the plant's (and the rotors'),
    and its ``target`` and ``omega`` as the last inputs: xdot = [xdot; c_rate].
    """
    lay = layouts(n)
    nx = lay.x.size
    ns = nx if slack is None else slack_state(n).size
    nr = ROTORS_PER_QUADROTOR * n if rotors is not None else 0
    names = signals.name_in()
    commanded = "c" in names
    nc = signals.sparsity_in("c").nnz() if commanded else 0
    x, p = ca.MX.sym("x", ns + nr + nc), ca.MX.sym("p", lay.p.size)
    k = ca.MX.sym("k", signals.sparsity_in(2))
    taut = [ca.MX.sym("taut", n)] if slack is not None else []
    drives = names[names.index("c") + 1:] if commanded else []  # what moves the command: target and omega, ...
    extra = [ca.MX.sym(name, signals.sparsity_in(name)) for name in drives]
    command = {"c": x[ns + nr:], **dict(zip(drives, extra))} if commanded else {}
    out = signals.call({"x": x[:nx], "p": p, "k": k, **command})
    stage = None if rotors is None else rotors[0].actuate(out["u"], x[ns:ns + nr], p, k)
    if slack is None:
        xdot = out["xdot"] if rotors is None else drive(rotors[1], x[:nx], out["u"], p, rotors=stage)
        plant_outs, plant_names = [], []
    else:
        xdot, tension = drive(slack, x[:ns], out["u"], p, taut[0], rotors=stage)
        tension = taut[0] * tension  # exactly 0 while slack
        plant_outs, plant_names = [tension, guards(x[:ns], tension, p, taut[0], n)], ["tension", "guard"]
    if stage is not None:
        xdot = ca.vertcat(xdot, stage.rate)
    if commanded:
        xdot = ca.vertcat(xdot, out["c_rate"])
    return ca.Function(name, [x, p, k, *taut, *extra], [xdot, *plant_outs, out["min_mu"]],
                       ["x", "p", "k", *(["taut"] if taut else []), *drives],
                       ["xdot", *plant_names, "min_mu"])


def rotor_body(name: str, signals: ca.Function, n: int, stage: RotorStage, plant: dict[str, ca.Function]
               ) -> ca.Function:
    """The heavy body ``signals`` (``closed_loop_signals`` or ``closed_loop_mpc_signals``) with the rotors
    between its controller and the rigid plant, on rotor_state(x) (the command filter's c, ``target`` and
    ``omega`` stay separate inputs, as in the body): ROTOR_SIGNALS (and ``c_rate``).  It calls the body once,
    so the C holds the controller once; the plant is evaluated again on the applied wrench."""
    nx, nr = layouts(n).x.size, ROTORS_PER_QUADROTOR * n
    args = [ca.MX.sym(signals.name_in(j), signals.sparsity_in(j)) for j in range(signals.n_in())]
    args[0] = ca.MX.sym("x", rotor_state(layouts(n).x, n).size)
    ins = dict(zip(signals.name_in(), args))
    x, p = ins["x"], ins["p"]
    out = signals.call({**ins, "x": x[:nx]})
    act = stage.actuate(out["u"], x[nx:nx + nr], p, ins["k"])
    tension = drive(plant["cable_tension"], x[:nx], out["u"], p, rotors=act)
    values = {**out, "xdot": ca.vertcat(drive(plant["full_dynamics"], x[:nx], out["u"], p, rotors=act), act.rate),
              "rotor_command": act.command, "rotor_thrust": act.applied, "u_applied": act.u_applied,
              "shortfall": act.shortfall, "cable_tension": tension, "min_tension": ca.mmin(tension)}
    outputs = [o for o in ROTOR_SIGNALS if o in values] + (["c_rate"] if "c_rate" in signals.name_out() else [])
    return ca.Function(name, args, [values[o] for o in outputs], signals.name_in(), outputs)


def closed_loop_functions(plant: dict[str, ca.Function], slack: dict[str, ca.Function], n: int = N_QUAD
                          ) -> dict[str, ca.Function]:
    """Every closed loop of the family (module doc), each controller built once; the controller's
    (f_i, M_i) reach the plants through ``drive``, the one place for a stage between them.

    ``closed_loop_signals(x, p, k)`` computes, with one CSE pass, the closed-loop xdot (paper eqs.
    (10)-(14) driven by the controller of (23)-(35)), the smallest desired tension norm (the integrator's
    singular-command stop), u, the thrust vectors, mu_i, the actual tensions, cond(A A^T) and the attitude
    errors.  ``closed_loop_mpc_signals(x, p, k, c, target, omega)`` is the same with the outer law replaced
    by the command v = [U1; U2; lam_null], the output of a critically damped filter of order FILTER_ORDER
    (a pole of that order at -omega) driven by the plan's ``target``, with state c = [v; v'; ...] (its rate
    is the extra output ``c_rate``); so the cable and attitude commands' derivatives, taken along the plant
    (or the nominal flow) and along the filter, are exact and continuous (docs/transport.md).
    """
    full = ControllerBuilder(plant, feedforward=True, n=n)
    g = full.build()
    signals = loop_body("closed_loop_signals", full, g, plant, SIGNALS)
    mismatch = loop_body("closed_loop_mismatch_signals", full, g, plant, MISMATCH, mismatch=True)
    bare = ControllerBuilder(plant, feedforward=False, n=n)
    commanded = ControllerBuilder(plant, True, n, commanded=True)
    mpc_signals = loop_body("closed_loop_mpc_signals", commanded, commanded.build(), plant, (*SIGNALS, "c_rate"))
    tracking = ThrustTracking(plant, n)
    thrust_signals = loop_body("closed_loop_thrust_signals", tracking, tracking.build(), plant, THRUST_SIGNALS)
    stage = RotorStage.build(n)
    rotors = (stage, plant["full_dynamics"])
    return {
        "closed_loop_signals": signals,
        "controller": view("controller", signals, ["u", "thrust", "tension"]),
        "closed_loop": view("closed_loop", signals, ["xdot"]),
        "closed_loop_no_feedforward": loop_body("closed_loop_no_feedforward", bare, bare.build(), plant, ("xdot",)),
        "controller_health": view("controller_health", signals,
                                  ["min_mu", "cond_AAt", "min_tension", "mu_norm", "cable_tension"]),
        "attitude_errors": view("attitude_errors", signals, ["e_R", "e_W"]),
        "closed_loop_mismatch_signals": mismatch,
        "closed_loop_mismatch": view("closed_loop_mismatch", mismatch, ["xdot"]),
        "closed_loop_slack": on_state("closed_loop_slack", signals, n, slack["slack_dynamics"]),
        "closed_loop_mpc_signals": mpc_signals,
        "closed_loop_mpc": on_state("closed_loop_mpc", mpc_signals, n),
        "closed_loop_slack_mpc": on_state("closed_loop_slack_mpc", mpc_signals, n, slack["slack_dynamics"]),
        "rotor_allocation": stage.allocation,
        "closed_loop_rotors_signals": rotor_body("closed_loop_rotors_signals", signals, n, stage, plant),
        "closed_loop_rotors": on_state("closed_loop_rotors", signals, n, rotors=rotors),
        "closed_loop_slack_rotors": on_state("closed_loop_slack_rotors", signals, n, slack["slack_dynamics"],
                                             rotors),
        "closed_loop_mpc_rotors_signals": rotor_body("closed_loop_mpc_rotors_signals", mpc_signals, n, stage, plant),
        "closed_loop_mpc_rotors": on_state("closed_loop_mpc_rotors", mpc_signals, n, rotors=rotors),
        "closed_loop_slack_mpc_rotors": on_state("closed_loop_slack_mpc_rotors", mpc_signals, n,
                                                 slack["slack_dynamics"], rotors),
        "closed_loop_thrust_signals": thrust_signals,
        "closed_loop_thrust": on_state("closed_loop_thrust", thrust_signals, n),
        "closed_loop_slack_thrust": on_state("closed_loop_slack_thrust", thrust_signals, n, slack["slack_dynamics"]),
        "closed_loop_thrust_rotors_signals": rotor_body("closed_loop_thrust_rotors_signals", thrust_signals, n,
                                                        stage, plant),
        "closed_loop_thrust_rotors": on_state("closed_loop_thrust_rotors", thrust_signals, n, rotors=rotors),
        "closed_loop_slack_thrust_rotors": on_state("closed_loop_slack_thrust_rotors", thrust_signals, n,
                                                    slack["slack_dynamics"], rotors),
    }
