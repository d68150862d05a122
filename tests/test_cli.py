"""Contract: scenario validation and the command line: one clear line per mistake, exit 2, no output."""

from __future__ import annotations

import numpy as np
import pytest
import tomllib

from cablesus import cli
from cablesus.layout import K, P, X
from cablesus.scenario import config

QUAD = """
[[quadrotor]]
mass = 0.755
inertia = [[0.082, 0, 0], [0, 0.0845, 0], [0, 0, 0.1377]]
cable_length = 1.0
attachment = [{x}, {y}, 0.0]
"""


def three_quads(old: str = "", new: str = "") -> str:
    """Three valid [[quadrotor]] tables, with the first ``old`` replaced by ``new``."""
    pts = [(0.15, 0.0), (-0.075, 0.13), (-0.075, -0.13)]
    text = "".join(QUAD.format(x=x, y=y) for x, y in pts)
    return text.replace(old, new, 1) if old else text


MPC = "[controller]\nkind = \"mpc\"\n"
ROTORS = "[quadrotor.rotors]\narm = 0.17\nthrust_min = 0.0\nthrust_max = 5.0\nyaw_coefficient = 0.016\n" \
         "time_constant = 0.03\n"


def rotor_quads(old: str = "", new: str = "", every: bool = True) -> str:
    """three_quads() with a [quadrotor.rotors] table after each (``every`` False: the first one's only), the
    first ``old`` in them replaced by ``new``."""
    text = "".join(QUAD.format(x=x, y=y) + (ROTORS if every or j == 0 else "")
                   for j, (x, y) in enumerate([(0.15, 0.0), (-0.075, 0.13), (-0.075, -0.13)]))
    return text.replace(old, new, 1) if old else text

BAD = {
    "unknown top-level key": ("gravty = 9.81\n", "gravty", "did you mean 'gravity'"),
    "unknown nested key": ("[plate]\nmas = 0.75\n", "plate.mas", "did you mean 'mass'"),
    "unknown gain": ("[gains]\nk9 = 1.0\n", "gains.k9", "unknown key"),
    "wrong type": ("[plate]\nmass = \"heavy\"\n", "plate.mass", "must be a number"),
    "boolean is not a number": ("[ball]\nmass = true\n", "ball.mass", "must be a number"),
    "wrong shape": ("[plate]\ninertia = [1, 2, 3]\n", "plate.inertia", "shape (3, 3)"),
    "ragged": ("[initial]\nR_p = [[1, 0, 0], [0, 1], [0, 0, 1]]\n", "initial.R_p", "shape (3, 3)"),
    "non-finite": ("[plate]\nmass = inf\n", "plate.mass", "finite"),
    "nan": ("gravity = nan\n", "gravity", "finite"),
    "mass not positive": ("[ball]\nmass = 0.0\n", "ball.mass", "> 0"),
    "negative mass": ("[plate]\nmass = -1.0\n", "plate.mass", "> 0"),
    "inertia not symmetric": ("[plate]\ninertia = [[0.006, 0.001, 0], [0, 0.008, 0], [0, 0, 0.012]]\n",
                              "plate.inertia", "symmetric"),
    "inertia not positive definite": ("[plate]\ninertia = [[0.006, 0, 0], [0, -0.008, 0], [0, 0, 0.012]]\n",
                                      "plate.inertia", "positive definite"),
    "triangle inequality": ("[plate]\ninertia = [[0.001, 0, 0], [0, 0.001, 0], [0, 0, 0.012]]\n",
                            "plate.inertia", "triangle inequality"),
    "cable length": (three_quads("cable_length = 1.0", "cable_length = -1.0"), "quadrotor[0].cable_length", "> 0"),
    "quad inertia": (three_quads("[[0.082,", "[[0.0001,"), "quadrotor[0].inertia",
                     "triangle inequality"),
    # attachments off the plate's plane and teams of four are valid since any-N (tests/test_any_n.py)
    "collinear": (three_quads().replace("-0.075, 0.13", "0.0, 0.0", 1).replace("-0.075, -0.13", "-0.15, 0.0", 1),
                  "attachment", "collinear"),
    "two quadrotors": (QUAD.format(x=0.1, y=0) * 2, "quadrotor", "at least 3"),
    "gain not positive": ("[gains]\nk3 = 0.0\n", "gains.k3", "> 0"),
    "kR negative": ("[gains]\nkR = -2.0\n", "gains.kR", "> 0"),
    "eps not positive": ("[gains]\neps = 0.0\n", "gains.eps", "> 0"),
    "t_final not positive": ("[simulation]\nt_final = -1.0\n", "simulation.t_final", "> 0"),
    "q not unit": ("[initial]\nq_0 = [0.0, 0.0, 1.1]\n", "initial.q_0", "unit vector"),
    "w not perpendicular": ("[initial]\nw_0 = [0.0, 0.0, 1.0]\n", "initial.w_0", "perpendicular"),
    "R not a rotation": ("[initial]\nR_p = [[1, 0, 0], [0, 1, 0], [0, 0, 1.1]]\n", "initial.R_p", "rotation"),
    "R a reflection": ("[initial]\nR_p = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]\n", "initial.R_p", "rotation"),
    "quad R not a rotation": ("[initial]\nR_1 = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]\n", "initial.R_1", "rotation"),
    "integrator": ("[simulation]\nintegrator = \"rk5\"\n", "simulation.integrator", "must be one of"),
    "malformed TOML": ("[plate\nmass = 1\n", "scenario.toml", "malformed TOML"),
    "table expected": ("plate = 3\n", "plate", "must be a table"),
    "huge integer": ("gravity = " + "1" * 400 + "\n", "gravity", "finite"),
    # wind and drag (declared in cablesus/layout/)
    "negative plate drag": ("[plate]\ndrag = [-0.1, 0.0]\n", "plate.drag", ">= 0"),
    "wind of 2 numbers": ("wind = [1.0, 2.0]\n", "wind", "shape"),
    "wind not finite": ("wind = [1.0, inf, 0.0]\n", "wind", "finite"),
    # the controller's tables
    "[mpc] with the paper's pfl": ("[mpc]\nrate = 50.0\n", "mpc", "belongs to"),
    "[reference] with the paper's pfl": ("[reference]\nposition = [0.0, 0.0, 0.0]\n", "reference", "belongs to"),
    "unknown controller": ("[controller]\nkind = \"lqr\"\n", "controller.kind", "must be one of"),
    "unknown controller key": ("[controller]\nkid = \"mpc\"\n", "controller.kid", "unknown key"),
    "mpc rate 0": (MPC + "[mpc]\nrate = 0.0\n", "mpc.rate", "> 0"),
    "mpc unknown key": (MPC + "[mpc]\nhorizn = 1.0\n", "mpc.horizn", "unknown key"),
    "mpc tension range": (MPC + "[mpc]\ntension_min = 40.0\n", "mpc.tension_min", "< mpc.tension_max"),
    "mpc cone": (MPC + "[mpc]\ncone = 95.0\n", "mpc.cone", "< 90"),
    "mpc solver": (MPC + "[mpc]\nsolver = \"qp\"\n", "mpc.solver", "must be one of"),
    "mpc nodes": (MPC + "[mpc]\nnodes = 2.5\n", "mpc.nodes", "integer"),
    "mpc target steps 0": (MPC + "[mpc]\ntarget_steps = 0\n", "mpc.target_steps", "integer >= 1"),
    "mpc angular accel rate": (MPC + "[mpc]\nangular_accel_rate = -5.0\n", "mpc.angular_accel_rate", "> 0"),
    "mpc first move": (MPC + "[mpc]\nfirst_move = 0.0\n", "mpc.first_move", "> 0"),
    "mpc first accel": (MPC + "[mpc]\nfirst_accel = -1.0\n", "mpc.first_accel", "> 0"),
    "negative lead": ("[gains]\nk_lead = -1.0\n", "gains.k_lead", ">= 0"),
    "mpc with SciPy's integrator": (MPC + "[simulation]\nintegrator = \"dop853\"\n", "simulation.integrator",
                                    "compiled driver"),
    "mpc short horizon": (MPC + "[mpc]\nhorizon = 0.01\n", "mpc.horizon", "two samples"),
    # the planner's mpc_tensions carry no k_int pull: the plan would bound tensions never applied
    "mpc with k_int": (MPC + "[gains]\nk_int = 2.0\n", "gains.k_int", 'must be 0 with controller.kind = "mpc"'),
    "reference position": (MPC + "[reference]\nposition = [1.0, 2.0]\n", "reference.position", "shape"),
    "reference both": (MPC + "[reference]\nposition = [0.0, 0.0, 0.0]\n[[reference.waypoint]]\nt = 0.0\n"
                       "position = [0.0, 0.0, 0.0]\n", "reference", "not both"),
    "waypoints out of order": (MPC + "[[reference.waypoint]]\nt = 2.0\nposition = [0.0, 0.0, 0.0]\n"
                               "[[reference.waypoint]]\nt = 1.0\nposition = [1.0, 0.0, 0.0]\n",
                               "reference.waypoint[1].t", "after the waypoint before it"),
    "waypoint without t": (MPC + "[[reference.waypoint]]\nposition = [0.0, 0.0, 0.0]\n", "reference.waypoint[0].t",
                           "missing"),
    # the rotors ([quadrotor.rotors], cablesus/layout/)
    "rotors on one quadrotor": (rotor_quads(every=False), "quadrotor[1].rotors", "every quadrotor needs one"),
    "rotors unknown key": (rotor_quads("arm = 0.17", "arms = 0.17"), "quadrotor[0].rotors.arms",
                           "did you mean 'arm'"),
    "rotors thrust range": (rotor_quads("thrust_min = 0.0", "thrust_min = 5.0"), "quadrotor[0].rotors.thrust_max",
                            "must be > thrust_min = 5 N"),
    "rotors below the weight": (rotor_quads("thrust_max = 5.0", "thrust_max = 1.5"),
                                "quadrotor[0].rotors.thrust_max", "cannot lift the quadrotor's weight"),
    "rotors negative time constant": (rotor_quads("time_constant = 0.03", "time_constant = -0.03"),
                                      "quadrotor[0].rotors.time_constant", ">= 0"),
    "rotors negative arm": (rotor_quads("arm = 0.17", "arm = -0.17"), "quadrotor[0].rotors.arm", "> 0"),
    "rotors not a table": (three_quads("cable_length = 1.0", "cable_length = 1.0\nrotors = 3"),
                           "quadrotor[0].rotors", "must be a table"),
}


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_gets_one_clear_line(case, tmp_path, capsys):
    text, key, reason = BAD[case]
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    out = tmp_path / "out.npz"
    code, stdout, stderr = run_cli(["simulate", str(path), "--out", str(out), "--quiet"], capsys)
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert key in lines[0] and reason in lines[0], lines[0]
    assert "Traceback" not in stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [path]


def test_missing_file(tmp_path, capsys):
    code, _, err = run_cli(["simulate", str(tmp_path / "nope.toml"), "--quiet"], capsys)
    assert code == 2 and "nope.toml: no such file" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, key", [
    (["simulate", "--t-final", "0"], "--t-final"),
    (["simulate", "--t-final", "-3"], "--t-final"),
    (["simulate", "--animate", "movie.avi"], "--animate"),
    (["simulate", "--integrator", "euler"], "--integrator"),
    (["simulate", "--bogus"], "--bogus"),
    (["frobnicate"], "frobnicate"),
])
def test_bad_arguments(argv, key, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(argv, capsys)
    assert code == 2 and key in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_config_prints_the_default_scenario(capsys):
    code, out, _ = run_cli(["config"], capsys)
    assert code == 0
    doc = tomllib.loads(out)
    assert doc["plate"]["mass"] == 0.75 and doc["ball"]["mass"] == 0.1
    assert doc["plate"]["inertia"] == [[0.006, 0, 0], [0, 0.008, 0], [0, 0, 0.012]]
    init = doc["initial"]
    assert init["r_b"] == [1, 1] and init["v_b"] == [0.5, 0.5] and init["W_p"] == [1, 1, 2]
    assert init["q_1"] == init["q_2"] == [-0.5126, 0.0854, 0.8544]  # as printed, q_2(0) = q_3(0)
    assert init["R_p"] == [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    a, b = config.from_document(doc), config.load(None)
    assert np.array_equal(a.x0, b.x0) and np.array_equal(a.p, b.p) and np.array_equal(a.k, b.k)
    assert not a.rotors and all("rotors" not in q for q in doc["quadrotor"])  # the ideal actuators
    # the optional [quadrotor.rotors] table is there, commented out after the first quadrotor: uncommented
    # (on every quadrotor) it gives its defaults
    block = out[out.index("# [quadrotor.rotors]"):].split("\n\n")[0]
    table = tomllib.loads("\n".join(line[2:].split("#")[0] for line in block.splitlines()))["quadrotor"]["rotors"]
    assert table == {"arm": 0.17, "thrust_min": 0.0, "thrust_max": 5.0, "yaw_coefficient": 0.016,
                     "time_constant": 0.03}
    assert out.index("# [quadrotor.rotors]") < out.index("[[quadrotor]]", out.index("[[quadrotor]]") + 1)
    with_rotors = config.from_document({**doc, "quadrotor": [{**q, "rotors": {}} for q in doc["quadrotor"]]})
    assert with_rotors.rotors and np.array_equal(with_rotors.p, a.p)  # the defaults: the same p


def test_partial_scenarios_take_defaults(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[ball]\nmass = 0.2\n[gains]\nk1 = 5.0\n[simulation]\nt_final = 3.0\n")
    sc = config.load(path)
    assert P.unpack(sc.p)["m_b"][0] == 0.2 and K.unpack(sc.k)["k1"][0] == 5.0
    assert P.unpack(sc.p)["m_p"][0] == 0.75 and sc.settings.t_final == 3.0


def test_initial_state_is_put_on_the_manifold():
    sc = config.load(None)
    xs = X.unpack(sc.x0)
    for i in range(3):
        assert abs(np.linalg.norm(xs[f"q_{i}"]) - 1) < 1e-15
        assert abs(xs[f"w_{i}"] @ xs[f"q_{i}"]) < 1e-15
        R = xs[f"R_{i}"]
        assert np.abs(R.T @ R - np.eye(3)).max() < 4e-15  # a few ulps


def test_mp4_without_ffmpeg_is_refused_before_running(tmp_path, capsys, monkeypatch):
    import shutil

    real = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None if name == "ffmpeg" else real(name, *a, **k))
    out = tmp_path / "r.npz"
    code, _, err = run_cli(["simulate", "--animate", str(tmp_path / "a.mp4"), "--out", str(out), "--quiet"], capsys)
    assert code == 2 and "ffmpeg" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_non_utf8_file(tmp_path, capsys):
    path = tmp_path / "bin.toml"
    path.write_bytes(b"gravity = 9.81 # \xff\n")
    code, _, err = run_cli(["simulate", str(path), "--quiet"], capsys)
    assert code == 2 and "bin.toml: not UTF-8 text" in err and len(err.strip().splitlines()) == 1


def test_output_under_a_file_is_refused_before_running(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run_cli(["simulate", "--out", str(blocker / "r.npz"), "--csv", str(tmp_path / "r.csv"),
                            "--quiet"], capsys)
    assert code == 2 and "--out" in err and "not a folder" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r.csv").exists()


def test_command_line_overrides_pass_the_scenario_checks(tmp_path, capsys):
    """--integrator goes through the same validation as the file: the slack model refuses rkmk4-fixed."""
    path = tmp_path / "slack.toml"
    path.write_text('[simulation]\ncable_model = "slack"\n')
    out = tmp_path / "out.npz"
    code, _, err = run_cli(["simulate", str(path), "--integrator", "rkmk4-fixed", "--out", str(out), "--quiet"],
                           capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "simulation.integrator: the slack" in err
    assert not out.exists()
