"""Property: the Jacobians against finite differences, and the hover linearization (`cablesus linearize`):
its marginal x-y modes, every other mode stable, its report and file."""

from __future__ import annotations

import numpy as np
import pytest
import samples
from helpers import central_differences, gains

from cablesus.model import loader
from cablesus.run import linearize
from cablesus.scenario import config


@pytest.mark.parametrize("seed", range(3))
def test_full_dynamics_jacobian(seed):
    x, u, p = samples.problem(seed)
    fd = loader.load("full_dynamics")
    A, B = (np.asarray(m) for m in loader.load("full_dynamics_jac")(x, u, p))
    A_fd = central_differences(lambda z: fd(z, u, p), x, 1e-6)
    B_fd = central_differences(lambda z: fd(x, z, p), u, 1e-6)
    assert np.abs(A - A_fd).max() <= 1e-6 * max(1, np.abs(A).max())
    assert np.abs(B - B_fd).max() <= 1e-6 * max(1, np.abs(B).max())


@pytest.mark.parametrize("seed", range(2))
def test_closed_loop_jacobian(seed):
    x, _, p = samples.problem(seed)
    k = gains(np.random.default_rng(seed))
    cl = loader.load("closed_loop")
    A = np.asarray(loader.load("closed_loop_jac")(x, p, k))
    A_fd = central_differences(lambda z: cl(z, p, k), x, 1e-6)
    assert np.abs(A - A_fd).max() <= 1e-5 * max(1, np.abs(A).max())


def test_linearization_at_hover_shows_the_marginal_xy_modes():
    lin = linearize.linearize(config.load(None))
    assert lin.residual < 1e-12  # an equilibrium
    assert lin.A.shape == (76, 76) and lin.B.shape == (76, 12) and lin.T.shape == (76, 46)
    P_t = lin.T @ lin.T.T
    assert np.abs((np.eye(76) - P_t) @ lin.A_cl @ lin.T).max() < 1e-9  # the flow keeps the manifold
    scale = np.abs(lin.eig).max()
    marginal = np.abs(lin.eig) <= 1e-9 * scale
    assert marginal.sum() == 4
    assert (lin.eig[~marginal].real < -0.1).all()
    # the marginal subspace is the plate's horizontal position and velocity
    At = lin.T.T @ lin.A_cl @ lin.T
    null = np.linalg.svd(At @ At)[2][-4:]  # generalized null space (Jordan pairs)
    xy = np.zeros((4, 46))
    for j, idx in enumerate([0, 1, 3, 4]):  # o_p x, y and v_p x, y in the tangent coordinates
        xy[j, idx] = 1
    assert np.linalg.matrix_rank(np.vstack([null, xy]), tol=1e-6) == 4


def test_linearize_command(tmp_path, capsys):
    from cablesus import cli

    out = tmp_path / "lin.npz"
    assert cli.main(["linearize", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 marginal eigenvalues" in text and "all others have Re < 0" in text
    data = np.load(out)
    assert data["A_cl"].shape == (76, 76) and data["B"].shape == (76, 12)
    assert cli.main(["linearize", "--out", str(tmp_path / "lin.txt")]) == 2

