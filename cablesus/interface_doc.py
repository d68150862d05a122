"""Write docs/interface.md from the layout module and the manifest, so it cannot drift.

    python -m cablesus.interface_doc > docs/interface.md
"""

from __future__ import annotations

from cablesus.layout import LAYOUTS, N_QUAD, rotor_state
from cablesus.model import artifacts
from cablesus.run.rotors import SATURATION_TOL
from cablesus.scenario.config import toml_value


def _sizes() -> dict[str, int]:
    """The example snippets' sizes, from the layouts (the paper's N)."""
    X = LAYOUTS["x"]
    r = X.slice("R_p")
    return {"nx": X.size, "nu": LAYOUTS["u"].size, "np": LAYOUTS["p"].size, "nk": LAYOUTS["k"].size,
            "n": N_QUAD, "r0": r.start + 1, "r1": r.stop, "nr": rotor_state(X, N_QUAD).field("rotor_thrust").size}


UNITS_NOTE = "SI units; the inertial z axis points up, gravity is -g e3; matrices are flattened row by row."

C_EXAMPLE = """```c
#include "cablesus_generated.h"   /* generated/c/; compile and link cablesus_closed_loop.c */

casadi_real x[{nx}], p[{np}], k[{nk}], xdot[{nx}];            /* layouts above (N = {n}) */
casadi_int n_arg, n_res, n_iw, n_w;
closed_loop_work(&n_arg, &n_res, &n_iw, &n_w);         /* argument arrays must hold n_arg, n_res */
const casadi_real **arg = malloc(n_arg * sizeof *arg);
casadi_real **res = malloc(n_res * sizeof *res);
casadi_int *iw = malloc((n_iw + 1) * sizeof *iw);
casadi_real *w = malloc((n_w + 1) * sizeof *w);
arg[0] = x; arg[1] = p; arg[2] = k; res[0] = xdot;
int mem = closed_loop_checkout();
closed_loop(arg, res, iw, w, mem);                     /* xdot = closed_loop(x, p, k) */
closed_loop_release(mem);
```
A complete program with its Makefile: `examples/c/` (`make`, then `./closed_loop_demo state.txt`)."""

PY_EXAMPLE = """```python
import casadi as ca, numpy as np
f = ca.Function.load("generated/full_dynamics.casadi")      # no cablesus import needed
xdot = np.asarray(f(x, u, p)).ravel()                        # x[{nx}], u[{nu}], p[{np}]
X = ca.MX.sym("x", {nx})
A = ca.Function("A", [X], [ca.jacobian(f(X, u, p), X)])      # or load full_dynamics_jac.casadi
```
Runnable: `python examples/plain_casadi.py`."""

MATLAB_EXAMPLE = """```matlab
import casadi.*
f  = Function.load('generated/closed_loop.casadi');   % xdot = f(x, p, k)
x  = zeros({nx}, 1); x({r0}:{r1}) = reshape(eye(3)', 9, 1);  % R_p = I, row by row (1-based: {r0}..{r1})
xdot = full(f(x, p, k));
J  = Function.load('generated/closed_loop_jac.casadi');
A  = full(J(x, p, k));                                  % {nx} x {nx}
```
(MATLAB indices are 1-based: entry `a:b` of the tables is `a+1:b` there.)"""


def _layout_table(layout) -> list[str]:
    """One row per field; a declared layout (p, k) adds each field's scenario key, default and rule."""
    declared = any(f.key for f in layout)
    extra = " scenario key | default | rule |" if declared else ""
    rows = ["| slice | name | shape | unit | meaning |" + extra, "|---|---|---|---|---|" + "---|" * (3 * declared)]
    for f in layout:
        s = layout.slice(f.name)
        shape = "x".join(map(str, f.shape))
        row = f"| {s.start}:{s.stop} | `{f.name}` | {shape} | {f.unit or '-'} | {_cell(f.doc)} |"
        if declared:
            default = str(toml_value(f.default)).replace(" ", "")
            row += f" `{f.key}` | `{default}` | {f.rule} |"
        rows.append(row)
    return rows


def _event_keys() -> str:
    """The events as data, beside their lines: the keys, the kinds and each interval kind's numbers."""
    from cablesus.output.events import DATA_KEYS, EventKind

    numbers = "; ".join(f"{kind}: " + ", ".join(f"`{key}`" for key in keys) for kind, keys in DATA_KEYS.items())
    return ("The events as data, entry for entry with `events`: `event_kind` (str, one of "
            + ", ".join(f"`{kind}`" for kind in EventKind) + "), `event_t` (float, s: the instant, or the "
            "interval's first record) and `event_data` (str: one JSON object per event, its numbers). An "
            "interval's object gives its last record `t_end`, and its extreme and when (`t_min`, or `t_max` "
            f"for a saturation's largest shortfall): {numbers}. "
            "Release, impact and mpc events carry the numbers of their message. A file written before these "
            "three keys has `events` alone; `cablesus view` still reads it.")


def _cell(text: str) -> str:
    """Text for a Markdown table cell: its pipes escaped (|mu_i| would end the cell)."""
    return text.replace("|", "\\|")


def _settings_table(cls, where: str) -> list[str]:
    """The rows of a declared settings table (cablesus.scenario.settings, cablesus.scenario.control): key,
    default, unit, rule, meaning."""
    from dataclasses import fields

    rows = ["| key | default | unit | rule | meaning |", "|---|---|---|---|---|"]
    for f in fields(cls):
        rule = f.metadata["rule"]
        rule = "one of " + ", ".join(f"`{r}`" for r in rule) if isinstance(rule, tuple) else rule
        rows.append(f"| `{where}.{f.name}` | `{f.default}` | {f.metadata['unit'] or '-'} | {rule} | "
                    f"{_cell(f.metadata['doc'])} |")
    return rows


def _scenario_section() -> list[str]:
    """Scenario files: the keys beyond the parameters' and gains' (their keys are in the tables above)."""
    from cablesus.scenario.control import CONTROLLERS, MPCOptions
    from cablesus.scenario.settings import Settings

    return ["## Scenario files", "",
            "A scenario is a TOML file; `cablesus config` prints the default one (the paper's simulation) and "
            "any key left out takes its default. The physical parameters and the gains are set by the keys in "
            "the `p` and `k` tables above. Initial conditions go under `[initial]`, with the names of the state "
            "table (`R_i = \"commanded\"` and `q_i = \"commanded\"` start quadrotor i and cable i along the "
            "controller's commands; `distance` is the slack model's rho_i(0), `\"taut\"` or one per cable).", "",
            "### `[simulation]`", ""] + _settings_table(Settings, "simulation") + [
            "", "### The controller", "",
            f"`[controller] kind` is one of {', '.join(f'`{c}`' for c in CONTROLLERS)}: the paper's "
            "partial feedback linearization (the default), or the predictive controller (docs/transport.md). "
            "Only `mpc` takes `[reference]` and `[mpc]`.", "",
            "`[reference] position = [x, y, z]` is a point for the plate's centre of mass to hold (default: "
            "o_p(0)'s x-y at `gains.z_d`); or `[[reference.waypoint]]` tables, each with `t` and `position`, "
            "joined by minimum-jerk segments, held before the first and after the last.", ""] + \
        _settings_table(MPCOptions, "mpc") + [""]


def render() -> str:
    man = artifacts.manifest()
    out = ["# Interface of the generated functions", "",
           "<!-- generated by `python -m cablesus.interface_doc` from cablesus/layout/ and "
           "generated/manifest.json: do not edit -->", "",
           "This page is the public contract of the generated functions: their names and the layout of "
           "every vector, which other tools use without the runtime. New functions and entries are added; "
           "existing ones keep their names and offsets. It is printed from the layout module and from the "
           "manifest of `generated/` (`make regenerate` rewrites it), and a test checks that it is up to date.",
           "", UNITS_NOTE, ""]
    out += ["## Vectors", ""]
    for key in ("x", "x_bp", "u", "p", "k"):
        layout = LAYOUTS[key]
        out += [f"### `{key}` ({layout.size} entries): {layout.doc}", ""] + _layout_table(layout) + [""]
    out += ["## Functions", "",
            "Each one is saved as `generated/<name>.casadi`. Where *C* names a unit, it is also in "
            "`generated/c/cablesus_<unit>.c` (declared in `cablesus_<unit>.h`; `cablesus_generated.h` "
            "includes them all), under the same name, with CasADi's standard C API "
            "(`<name>`, `<name>_work`, `<name>_n_in`, `<name>_sparsity_out`, ...). The units compile "
            "separately and link together. Matrix outputs are column-major in CasADi's buffers. "
            "`controller`, `closed_loop`, `controller_health` and `attitude_errors` are views of "
            "`closed_loop_signals` (their few instructions are a call of it).", "",
            "| name | inputs | outputs | instructions | C | what |", "|---|---|---|---|---|---|"]
    for name, fn in man["functions"].items():
        ins = ", ".join(f"`{i['name']}`[{i['shape'][0]}]" for i in fn["inputs"])
        outs = ", ".join(f"`{o['name']}`[{o['shape'][0]}x{o['shape'][1]}]" for o in fn["outputs"])
        out.append(f"| `{name}` | {ins} | {outs} | {fn['n_instructions']} | "
                   f"{fn.get('c_unit') or 'no'} | {fn['doc']} |")
    sizes = _sizes()
    n3 = 3 * sizes["n"]
    out += ["", f"Sizes are for the paper's N = {sizes['n']} quadrotors; `cablesus generate --quadrotors N` writes "
            "the family for any N >= 3 with the same names (docs/any_n.md), and its manifest gives the layouts.",
            "", f"Trajectory files (`cablesus simulate --out`) hold, for n records: `t` (n), `x` (n x {sizes['nx']}), "
            f"`u` (n x {sizes['nu']}), `tension` (n x {n3}, the desired mu_i), `thrust` (n x {n3}), `cable_tension` "
            f"(n x {sizes['n']}, actual), `e_R`, `e_W` (n x {n3}), `min_quad_distance` (n), `scenario` (the TOML it "
            f"ran), `p` ({sizes['np']}) and `k` ({sizes['nk']}) it ran with, `complete`, `stop_reason`, `events` "
            "(one line per event), `event_kind`, `event_t` and `event_data` (the same events as data, below); "
            "with `cable_model = \"slack\"` also `cable_taut` and "
            f"`distance` (n x {sizes['n']}); with `[controller] kind = \"mpc\"` also `reference` (n x 3), `mpc_t`, "
            "`mpc_solve_time`, `mpc_iterations` and `mpc_status` (one per sample; docs/transport.md); with "
            f"`[quadrotor.rotors]` also `rotor_thrust` (n x {sizes['nr']}, the actual thrust of each rotor, "
            f"quadrotor i's rotor j at 4 i + j), `rotor_command` (n x {sizes['nr']}, what the motors are asked "
            f"for after desaturation and clipping) and `saturated` (n x {sizes['n']}, bool: the shortfall "
            f"max_j |command_j - demand_j| of quadrotor i is above {SATURATION_TOL:g} N), and `u` is the "
            "controller's command (the applied wrench is that of `rotor_thrust`).", "",
            _event_keys(), ""]
    out += _scenario_section()
    out += ["## Using them from C", "", C_EXAMPLE.format(**sizes), "", "## From plain CasADi (Python)", "",
            PY_EXAMPLE.format(**sizes), "", "## From MATLAB with CasADi", "", MATLAB_EXAMPLE.format(**sizes), ""]
    return "\n".join(out)


def main() -> int:
    print(render(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
