"""The gallery: each example runs passive MPC against its mismatched plant, from Python and the CLI."""

import json

import numpy as np
import pytest

import passivempc as pm
from passivempc import cli
from passivempc.certificates import certify
from passivempc.examples import EXAMPLES
from passivempc.models.dc_motor import dc_motor
from passivempc.passivity import check_passivity, lti_cross_check


@pytest.mark.parametrize("name", ["msd-chain", "dc-motor"])
def test_example_converges_on_the_mismatched_plant(name):
    ex = EXAMPLES[name]
    ocp = ex.problem()
    plant = ex.plant()
    assert plant.params != ocp.model.params  # really mismatched
    res = pm.simulate(pm.PassiveMPC(ocp, sampling_period=ex.sampling_period), plant, ex.x0, ex.duration)
    assert res.fallbacks == 0
    err = np.abs(res.x_final - ocp.equilibrium.state).max()
    assert err < 0.02
    cert = certify(res, ocp, plant)
    assert cert.controller_passivity["holds"]
    assert cert.plant_dissipation["holds"]
    assert ocp.input_bounds.violation(res.u_fine).max() == 0.0


def test_msd_chain_is_linear_and_python_control_agrees():
    pytest.importorskip("control")
    pytest.importorskip("cvxopt")
    ocp = EXAMPLES["msd-chain"].problem()
    ref = lti_cross_check(ocp.model)
    assert ref["passive"]
    ours = check_passivity(ocp.model, state_bounds=ocp.state_bounds, input_bounds=ocp.input_bounds, rho=0.0)
    assert ours.passive
    assert ours.rho_estimate >= ref["output_fb_index"] * (1 - 1e-6)  # samples bound the index from above


def test_dc_motor_is_strictly_output_passive_with_rho_equal_to_resistance():
    motor = dc_motor()
    X = pm.Box([-10, -50, -10], [10, 50, 10])
    U = pm.Box([-24], [24])
    R = motor.params["R"]
    assert check_passivity(motor, state_bounds=X, input_bounds=U, rho=0.99 * R).passive
    assert not check_passivity(motor, state_bounds=X, input_bounds=U, rho=1.01 * R).passive


def test_run_command_for_an_example(tmp_path, capsys):
    out = tmp_path / "motor"
    assert cli.main(["run", "dc-motor", "--duration", "1.0", "--out", str(out), "--no-progress", "--beta", "15"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["example"] == "dc-motor" and summary["settings"]["beta"] == 15.0
    assert summary["settings"]["plant"] == "dc_motor" and summary["settings"]["plant_params"]["R"] == 1.3
    assert (out / "state_angle.png").exists() and (out / "z_over_beta.png").exists()
    assert "certificate" in capsys.readouterr().out


def test_run_command_standard_and_pointwise_variants(tmp_path):
    for flag in (["--no-passivity"], ["--pointwise-passivity", "0.0"]):
        out = tmp_path / flag[0].strip("-")
        assert cli.main(["run", "msd-chain", "--duration", "1.0", "--out", str(out), "--no-progress", *flag]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["max_z_over_beta"] is None
        assert not (out / "z_over_beta.png").exists()
