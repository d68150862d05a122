"""closed_loop vs closed_loop_no_feedforward on the paper's scenario (docs/controller.md).

    python -m tests.compare_feedforward [--t-final T]

Both are integrated by SciPy's DOP853 (rtol = atol = 1e-10) on the compiled
functions; the numbers in docs/controller.md come from this script.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.integrate import solve_ivp

from cablesus.layout import X
from cablesus.model import loader
from cablesus.scenario.config import load


def attitude_deg(R: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def run(name: str, t_final: float) -> None:
    sc = load(None, t_final)
    f, health, errors = (loader.load(n) for n in (name, "controller_health", "attitude_errors"))
    sol = solve_ivp(lambda t, x: np.asarray(f(x, sc.p, sc.k)).ravel(), (0, t_final), sc.x0, method="DOP853",
                    rtol=1e-10, atol=1e-10, t_eval=np.linspace(0, t_final, 2001))
    t, xs = sol.t, X.unpack(sol.y.T)
    H = np.array([np.concatenate([np.asarray(v).ravel() for v in health(x, sc.p, sc.k)]) for x in sol.y.T])
    eR = np.array([np.linalg.norm(np.asarray(errors(x, sc.p, sc.k)[0]).reshape(3, 3), axis=1).max()
                   for x in sol.y.T])
    print(f"{name}: {'reached' if sol.status == 0 else 'stopped at'} t = {t[-1]:.3f} s ({sol.message})")
    print(f"  final: attitude {attitude_deg(xs['R_p'][-1]):.2e} deg, |r_b| {np.linalg.norm(xs['r_b'][-1]):.2e} m, "
          f"height error {xs['o_p'][-1, 2] - sc.k[sc.layouts.k.slice('z_d')][0]:.2e} m, "
          f"v_xy {np.round(xs['v_p'][-1, :2], 3)} m/s")
    j = H[:, 2].argmin()
    print(f"  min |mu_i| {H[:, 0].min():.3f} N at t = {t[H[:, 0].argmin()]:.3f} s; min actual tension "
          f"{H[j, 2]:.3f} N at t = {t[j]:.3f} s (cable {H[j, 6:9].argmin()})")
    neg = t[H[:, 2] < 0]
    if len(neg):
        print(f"  some actual tension negative for t in [{neg.min():.3f}, {neg.max():.3f}] s")
    print(f"  max quadrotor |e_R| {eR.max():.3e}" + (f", after 1 s {eR[t > 1].max():.3e}" if (t > 1).any() else ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=20.0)
    args = ap.parse_args(argv)
    for name in ("closed_loop", "closed_loop_no_feedforward"):
        run(name, args.t_final)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
