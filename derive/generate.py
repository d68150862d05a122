"""Write every artifact of ``generated/``, deterministically and atomically.

    python -m derive.generate [--out DIR]

Everything is first written into a fresh temporary folder next to the
target; only when every function has been built, serialized and
code-generated is the old folder swapped out, so a failed run leaves the
committed artifacts untouched.  No timestamps, paths or hash-seeded orders
enter the files: the same sources give the same bytes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import sympy as sp

from cablesus.layout import MIN_QUADROTORS, N_QUAD, command_size, layouts, rotor_state, slack_state
from derive import toolchain
from derive.controller import FILTER_ORDER
from derive.sources import ROOT, SOURCES, sources_hash  # noqa: F401 (re-exported)

DEFAULT_OUT = ROOT / "generated"
GENERATED_BY = "python -m derive.generate"  # the mark in a family's manifest, by which a folder is known as one
C_NAME = "cablesus_generated"
# One C file per unit, compiled separately (in parallel, and only the units a
# command needs): the plant is small, the closed loop holds the heavy body.  A unit
# carries its own copy of every function its functions call, so each rotor loop sits
# in the unit of the heavy body it calls (a unit of their own would copy the bodies:
# 3.3 MB more C, measured, against 0.4 MB here).
C_UNITS = {
    "plant": ["full_dynamics", "ball_plate_blocks", "plate_frame_blocks", "energy", "cable_tension",
              "rotor_allocation"],
    "closed_loop": ["closed_loop_signals", "controller", "closed_loop", "closed_loop_no_feedforward",
                    "controller_health", "attitude_errors", "closed_loop_rotors_signals", "closed_loop_rotors"],
    "mismatch": ["closed_loop_mismatch_signals", "closed_loop_mismatch"],
    "slack": ["closed_loop_slack", "slack_dynamics", "slack_impact", "slack_energy", "closed_loop_slack_rotors"],
    "mpc": ["closed_loop_mpc_signals", "closed_loop_mpc", "closed_loop_slack_mpc", "mpc_prediction_step",
            "mpc_prediction_step_jac", "mpc_tensions", "mpc_path_constraints", "mpc_path_constraints_jac",
            "closed_loop_mpc_rotors_signals", "closed_loop_mpc_rotors", "closed_loop_slack_mpc_rotors"],
    "thrust": ["closed_loop_thrust_signals", "closed_loop_thrust", "closed_loop_slack_thrust",
               "closed_loop_thrust_rotors_signals", "closed_loop_thrust_rotors", "closed_loop_slack_thrust_rotors"],
}
DOCS = {
    "full_dynamics": "xdot of the Lagrange-d'Alembert model, paper eqs. (10)-(14), with the declared loads "
                     "(aerodynamic drag in the wind, derive/loads.py)",
    "ball_plate_blocks": "M11, M12, M22, N1, N2 of the ball-plate system (19)-(20); "
                         "accelerations ordered [ddot o_p; dot W_p]",
    "plate_frame_blocks": "M11, M12, M22, N1, N2 of (19)-(20) with the plate's acceleration and force in its "
                          "own frame, [R_p^T ddot o_p; dot W_p] and [R_p^T F; tau]: ball_plate_blocks' M11, "
                          "M12 T, T^T M22 T, N1, T^T N2 with T = diag(R_p, I), derived at R_p = I on the rotated "
                          "velocity, gravity and wind (what the controller builds on)",
    "energy": "kinetic energy T and potential energy U",
    "cable_tension": "actual scalar tension of each cable from the plant (Newton's law on quadrotor i with its "
                     "declared loads), positive when taut",
    "controller": "Section III controller: u (f_i, M_i), thrust vectors u_i (inertial), desired tensions mu_i",
    "closed_loop": "full_dynamics(x, controller(x, p, k).u, p)",
    "closed_loop_no_feedforward": "closed_loop with the command derivatives (w_id, dw_id, W_id, dW_id) set to 0",
    "controller_health": "min |mu_i|, Frobenius condition number of A A^T, min actual cable tension, "
                         "|mu_i| and actual tensions under the controller",
    "attitude_errors": "quadrotor attitude errors e_R_i and e_W_i (3 each, stacked) under the controller",
    "closed_loop_signals": "the closed loop's one heavy body: xdot, min |mu_i|, u, thrust vectors, mu_i, "
                           "|mu_i|, actual tensions, their min, cond(A A^T), e_R, e_W; the functions "
                           "above are views of it",
    "closed_loop_mismatch_signals": "xdot, min |mu_i| and actual tensions with the controller on p_nominal "
                                    "and the plant on p_plant",
    "closed_loop_mismatch": "full_dynamics(x, controller(x, p_nominal, k).u, p_plant): model mismatch",
    "slack_dynamics": "slack-cable plant (docs/slack.md): rates of x_slack and cable tensions for the active set "
                      "taut (1 taut, 0 slack)",
    "closed_loop_slack": "the paper's controller on the slack-cable plant: xdot of x_slack, tensions (0 while "
                         "slack), guards (tension while taut, l_i - rho_i while slack), min |mu_i|",
    "slack_impact": "inelastic impact of the cables taut afterwards: x_slack after it, and the cable impulses",
    "slack_energy": "kinetic and potential energy of the slack-cable model",
    "closed_loop_mpc_signals": "closed_loop_signals with the outer law replaced by the predictive controller's "
                               "command v = [U1; U2; lam_null], the first block of the command filter's state "
                               f"c = [v; v'; ...] ({FILTER_ORDER} blocks of 6 + 3N: {FILTER_ORDER * command_size(3)} "
                               "for N = 3), a critically damped filter driven towards target with its pole at "
                               "-omega; c_rate is dc/dt (docs/transport.md)",
    "closed_loop_mpc": "closed_loop_mpc_signals on the commanded state [x; c], with target and omega: "
                       "xdot = [xdot; c_rate], min |mu_i|",
    "closed_loop_slack_mpc": "closed_loop_slack under the command of closed_loop_mpc_signals, on the commanded "
                             "state [x_slack; c] with target and omega: xdot = [xdot of x_slack; c_rate]",
    "mpc_prediction_step": "the predictive controller's model: one RK4 step dt of the ideal-PFL ball-plate system "
                           "with U held (docs/transport.md)",
    "mpc_prediction_step_jac": "A = d x_next/d x_bp, B = d x_next/d U of mpc_prediction_step",
    "mpc_tensions": "the desired tensions mu_i (inertial) of the PFL for U: the minimum-norm ones plus lam_null "
                    "(plate frame) projected on null(A); no k_int pull",
    "mpc_path_constraints": "per cable |mu_i| (smoothed), mu_i . e3 - cos_cone |mu_i|; per pair the (smoothed) "
                            "distance of the quadrotors placed at R_p x_i + l_i mu_i / |mu_i| (relative to o_p)",
    "mpc_path_constraints_jac": "H_x, H_U, H_lam: the Jacobians of mpc_path_constraints",
    "rotor_allocation": "the rotors' commands (4 per quadrotor, rotor j of quadrotor i at 4 i + j) for the "
                        "controller's u: the mixer's demand B^{-1} [f_i; M_i], untouched where it fits inside "
                        "[thrust_min_i, thrust_max_i], else desaturated by priority (roll/pitch scaled only to fit "
                        "the range, then the collective as near f_i/4 as they allow, then yaw in what is left, "
                        "never costing the collective more than roll/pitch did), every min/max/clamp/|.| "
                        "smoothed (1e-4 N); the demand; the shortfall max_j |command_j - demand_j| "
                        "(docs/derivation.md)",
    "closed_loop_rotors_signals": "closed_loop_signals with the rotors between the controller and the plant, on "
                                  "rotor_state(x) = [x; rotor_thrust]: xdot (the thrusts' first-order lag toward "
                                  "rotor_allocation's command; none for time_constant 0), min |mu_i|, u, the "
                                  "rotors' command, the applied thrusts, their wrench u_applied, shortfall, thrust "
                                  "vectors, mu_i, |mu_i|, actual tensions (under u_applied), their min, "
                                  "cond(A A^T), e_R, e_W",
    "closed_loop_rotors": "full_dynamics under the rotors' wrench with the thrusts' lag, on [x; rotor_thrust]: "
                          "xdot, min |mu_i|",
    "closed_loop_slack_rotors": "closed_loop_slack with the rotors, on [x_slack; rotor_thrust]: xdot, tensions, "
                                "guards, min |mu_i|",
    "closed_loop_mpc_rotors_signals": "closed_loop_mpc_signals with the rotors, on [x; rotor_thrust] (c, target, "
                                      "omega as in closed_loop_mpc_signals): the outputs of "
                                      "closed_loop_rotors_signals and c_rate",
    "closed_loop_mpc_rotors": "closed_loop_mpc with the rotors, on [x; rotor_thrust; c]: xdot = [xdot; thrusts' "
                              "rate; c_rate], min |mu_i|",
    "closed_loop_slack_mpc_rotors": "closed_loop_slack_mpc with the rotors, on [x_slack; rotor_thrust; c]: xdot, "
                                    "tensions, guards, min |mu_i|",
    "closed_loop_thrust_signals": "the attitude loops alone (layer 5, with its feedforward) tracking the thrust "
                                  "vectors c = [F_0; ...] (inertial, N) that the predictive controller plans "
                                  "([mpc] model = \"thrust\", docs/vehicles.md), c moving at F_rate: u_i = F_i, "
                                  "du_i = F_rate_i, ddu_i = 0; xdot, min |F_i|, u, the thrust vectors, actual "
                                  "tensions, their min, e_R, e_W, c_rate = F_rate",
    "closed_loop_thrust": "closed_loop_thrust_signals on the state [x; c], with F_rate: xdot = [xdot; F_rate], "
                          "min |F_i|",
    "closed_loop_slack_thrust": "the slack-cable plant under closed_loop_thrust_signals' attitude loops, on "
                                "[x_slack; c] with F_rate: xdot, tensions (0 while slack), guards, min |F_i|",
    "closed_loop_thrust_rotors_signals": "closed_loop_thrust_signals with the rotors, on [x; rotor_thrust] (c and "
                                         "F_rate separate): xdot, min |F_i|, u, the rotors' command, the applied "
                                         "thrusts, their wrench, shortfall, thrust vectors, actual tensions, "
                                         "their min, e_R, e_W, c_rate",
    "closed_loop_thrust_rotors": "closed_loop_thrust with the rotors, on [x; rotor_thrust; c]: xdot = [xdot; "
                                 "thrusts' rate; F_rate], min |F_i|",
    "closed_loop_slack_thrust_rotors": "closed_loop_slack_thrust with the rotors, on [x_slack; rotor_thrust; c]: "
                                       "xdot, tensions, guards, min |F_i|",
    "full_dynamics_jac": "A = d xdot/d x and B = d xdot/d u of full_dynamics",
    "closed_loop_jac": "A = d xdot/d x of closed_loop (forward-mode AD, column by column)",
}
# serialized only: their C would add minutes to the first-use compile (derive/jacobians.py)
NOT_IN_C = {"full_dynamics_jac", "closed_loop_jac"}
ARG_LAYOUT = {"x": "x", "u": "u", "p": "p", "k": "k", "x_bp": "x_bp"}  # inputs documented field by field


def build_functions(n: int = N_QUAD) -> dict[str, ca.Function]:
    """Every function of the family for n quadrotors."""
    from derive.closed_loop import closed_loop_functions
    from derive.jacobians import jacobian_functions
    from derive.mpc_model import model_functions
    from derive.plant import plant_functions
    from derive.slack import slack_functions

    plant = plant_functions(n)
    slack = slack_functions(n)
    loops = closed_loop_functions(plant, slack, n)  # every closed loop, assembled in one place
    fns = {**plant, **loops, **jacobian_functions(plant["full_dynamics"], loops["closed_loop"], n)}
    fns.update({name: slack[name] for name in ("slack_dynamics", "slack_impact", "slack_energy")})
    fns.update(model_functions(n, plant["ball_plate_blocks"]))
    in_units = [n for names in C_UNITS.values() for n in names]
    assert sorted(in_units + sorted(NOT_IN_C)) == sorted(fns), "every function is in one C unit or NOT_IN_C"
    return fns


def _io(f: ca.Function, kind: str, lay) -> list[dict]:
    count = f.n_in() if kind == "in" else f.n_out()
    out = []
    for j in range(count):
        name = f.name_in(j) if kind == "in" else f.name_out(j)
        sp_ = f.sparsity_in(j) if kind == "in" else f.sparsity_out(j)
        entry = {"name": name, "shape": [sp_.size1(), sp_.size2()]}
        if kind == "in" and name in ARG_LAYOUT:
            layout = lay.as_dict()[name]
            if name == "x" and sp_.size1() == slack_state(lay.n).size:
                layout = slack_state(lay.n)
            rotors = [rotor_state(base, lay.n) for base in (lay.x, slack_state(lay.n))]
            if name == "x" and "rotors" in f.name():  # the rotor loops' states, without the command filter's c
                layout = next(r for r in rotors if r.size == sp_.size1() - _filter_size(f, lay.n))
            entry["layout"] = [[fl.name, layout.slice(fl.name).start, fl.size] for fl in layout]
        out.append(entry)
    return out


def _filter_size(f: ca.Function, n: int) -> int:
    """Size of the command's state in f's x (0 unless f takes the command's drive and keeps c in x): the command
    filter's (drive: target), or the planned thrust vectors (drive: F_rate)."""
    if "c" in f.name_in():
        return 0
    if "target" in f.name_in():
        return FILTER_ORDER * command_size(n)
    return 3 * n if "F_rate" in f.name_in() else 0


def _banner(fns: dict[str, ca.Function], unit: str) -> str:
    lines = [
        "/*",
        f" * cablesus -- GENERATED FILE, DO NOT EDIT. C unit '{unit}' of the generated functions.",
        " * Regenerate with `make regenerate` (python -m derive.generate); the hash of",
        " * the derivation sources is in generated/manifest.json (kept out of this file",
        " * so that the C, and the compiled library, change only when the code does).",
        f" * CasADi {ca.__version__}, SymPy {sp.__version__}.",
        " *",
        " * Functions (CasADi's standard C API: <name>, <name>_work, <name>_n_in, ...):",
    ]
    for name in C_UNITS[unit]:
        f = fns[name]
        ins = ", ".join(f"{f.name_in(j)}[{f.nnz_in(j)}]" for j in range(f.n_in()))
        outs = ", ".join(f"{f.name_out(j)}[{f.size1_out(j)}x{f.size2_out(j)}]" for j in range(f.n_out()))
        lines.append(f" *   {name}({ins}) -> {outs}")
        lines.append(f" *     {DOCS[name]}; {f.n_instructions()} instructions")
    lines += [" * Vector layouts: see generated/manifest.json and docs/interface.md.",
              " * Matrices are column-major in CasADi's buffers; rotation matrices",
              " * inside x are flattened row by row.", " */", ""]
    return "\n".join(lines)


def write_all(out_dir: Path, n: int = N_QUAD) -> dict:
    fns = build_functions(n)
    lay = layouts(n)
    src_hash = sources_hash()
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, f in fns.items():
        f.save(str(out_dir / f"{name}.casadi"))

    c_dir = out_dir / "c"
    c_dir.mkdir()
    units = {}
    for unit, names in C_UNITS.items():
        base = f"cablesus_{unit}"
        cg = ca.CodeGenerator(f"{base}.c", {"with_header": True})
        for name in names:
            cg.add(fns[name])
        cwd = os.getcwd()
        try:  # CasADi writes relative to the working directory
            os.chdir(c_dir)
            cg.generate()
        finally:
            os.chdir(cwd)
        banner = _banner(fns, unit)
        for suffix in (".c", ".h"):
            path = c_dir / f"{base}{suffix}"
            path.write_text(banner + path.read_text())
        units[unit] = {"source": f"c/{base}.c", "header": f"c/{base}.h", "functions": names,
                       "sha256": hashlib.sha256((c_dir / f"{base}.c").read_bytes()).hexdigest()}
    (c_dir / f"{C_NAME}.h").write_text(
        "/* cablesus -- GENERATED FILE, DO NOT EDIT (make regenerate).\n"
        " * Every generated C function: include this header and compile and link the units\n"
        f" * {', '.join(f'cablesus_{u}.c' for u in C_UNITS)}. */\n"
        + "".join(f'#include "cablesus_{u}.h"\n' for u in C_UNITS))

    (out_dir / "__init__.py").write_text(
        '"""Generated model artifacts of cablesus -- generated, do not edit (make regenerate)."""\n')
    manifest = {
        "generated_by": GENERATED_BY,
        "do_not_edit": True,
        "tools": {"casadi": ca.__version__, "sympy": sp.__version__,
                  "python": ".".join(map(str, sys.version_info[:2]))},
        "sources_sha256": src_hash,
        "quadrotors": n,
        "c_header": f"c/{C_NAME}.h",
        "c_units": units,
        "functions": {
            name: {"doc": DOCS[name], "file": f"{name}.casadi", "inputs": _io(f, "in", lay),
                   "outputs": _io(f, "out", lay), "n_instructions": f.n_instructions(),
                   "n_nodes": f.n_nodes(), "in_c": name not in NOT_IN_C,
                   "c_unit": next((u for u, names in C_UNITS.items() if name in names), None)}
            for name, f in fns.items()
        },
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return manifest


def regenerate(target: Path, n: int = N_QUAD) -> dict:
    """Build the family for n quadrotors into a temporary sibling folder, then swap it in."""
    target = target.resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".generated-", dir=target.parent))
    try:
        manifest = write_all(tmp / "out", n)
        old = None
        if target.exists():
            old = tmp / "old"
            target.rename(old)
        (tmp / "out").rename(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return manifest


def is_family(folder: Path) -> bool:
    """Whether ``folder`` holds a family that this module wrote (its manifest carries the mark)."""
    try:
        return json.loads((Path(folder) / "manifest.json").read_text()).get("generated_by") == GENERATED_BY
    except (OSError, ValueError, AttributeError):
        return False


def target_problem(out: Path, n: int, generated: Path, regenerating: bool) -> str | None:
    """Why the family for ``n`` quadrotors may not be written to ``out`` (one line naming the option), or None.

    ``generated`` is the package's generated/ (the paper's N = 3), which only ``make regenerate``
    (``regenerating``) rewrites.  The target is replaced whole, so any other folder must be new, empty
    or an earlier family.
    """
    if isinstance(n, int) and n < MIN_QUADROTORS:
        return f"--quadrotors: the model needs at least {MIN_QUADROTORS} quadrotors, got {n}"
    try:
        layouts(n)
    except ValueError as exc:
        return f"--quadrotors: {exc}"
    if out.resolve() == generated.resolve():
        if not regenerating:
            return f"--out: {out} is the package's generated/; rebuild it with make regenerate"
        if n != N_QUAD:
            return f"--quadrotors: generated/ holds the paper's N = {N_QUAD}; write N = {n} elsewhere with --out DIR"
        return None
    if out.exists() and not out.is_dir():
        return f"--out: {out} exists and is not a folder"
    if out.is_dir() and any(out.iterdir()) and not is_family(out):
        return (f"--out: {out} is a non-empty folder that holds no generated family; "
                "it would be replaced, so choose a new or empty folder")
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="target folder (default: generated/)")
    ap.add_argument("--quadrotors", type=int, default=N_QUAD,
                    help=f"number of quadrotors N >= 3 (default {N_QUAD}, the paper's; generated/ holds N = 3)")
    ap.add_argument(toolchain.OVERRIDE_FLAG, action="store_true",
                    help="regenerate with a CasADi/SymPy/Python other than the pins (derive/toolchain.py); "
                         "the manifest records the versions used (docs/toolchain.md)")
    args = ap.parse_args(argv)
    refusal = toolchain.refusal()
    if refusal and not args.toolchain_change:
        print(refusal, file=sys.stderr)
        return 2
    problem = target_problem(args.out, args.quadrotors, DEFAULT_OUT, regenerating=True)
    if problem:
        print(problem, file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    manifest = regenerate(args.out, args.quadrotors)
    took = time.perf_counter() - t0
    for name, info in manifest["functions"].items():
        print(f"{name:20s} {info['n_instructions']:6d} instructions")
    print(f"wrote {args.out} in {took:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
