"""The certificate of a run: the theorems' promises, and agreement with results.csv."""

import csv
import json

import numpy as np
import pytest

import passivempc as pm
from passivempc import cli
from passivempc.certificates import certify
from passivempc.models import NOMINAL_PARAMS, flexible_joint_robot

from conftest import msd_problem


@pytest.fixture(scope="module")
def nominal_msd_run():
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2)
    return ocp, pm.simulate(mpc, ocp.model, [0.0, 0.0], 3.0)


def test_nominal_run_certifies_theorems_1_and_2(nominal_msd_run):
    ocp, res = nominal_msd_run
    cert = certify(res, ocp, ocp.model, feasibility_tol=1e-4)
    f = cert.recursive_feasibility
    assert f["checked_steps"] == res.steps and f["feasible_steps"] == res.steps
    assert f["worst_residual"] <= 1e-7  # the shifted plan closes every gap and meets every bound
    assert 0 < f["worst_initial_mismatch"] <= 1e-4  # RK4 vs CVODES over one period: small, not zero
    ly = cert.lyapunov
    assert ly["checked_steps"] == res.steps - 1 and ly["violations"] == 0 and ly["worst"] < 0
    cp = cert.controller_passivity
    assert cp["holds"] and cp["max_integral"] <= ocp.passivity.beta * (1 + 1e-9)
    assert cp["max_integral"] == pytest.approx(max(res.z.max(), res.z_final), rel=1e-12)  # measured mode: same z


def test_dissipation_check_flips_at_the_damping(nominal_msd_run):
    """The single mass with damper c and output v: int(u v - rho v^2) = S(t) - S(0) exactly at rho = c."""
    ocp, res = nominal_msd_run
    c = ocp.model.params["c1"]
    at = certify(res, ocp, ocp.model, rho=c).plant_dissipation
    assert at["holds"] and abs(at["min_slack"]) <= 1e-6
    below = certify(res, ocp, ocp.model, rho=0.9 * c).plant_dissipation
    assert below["holds"] and below["min_slack"] >= -1e-9
    above = certify(res, ocp, ocp.model, rho=1.1 * c).plant_dissipation
    assert not above["holds"] and above["min_slack"] < -1e-4


def test_lyapunov_certificate_detects_a_mismatched_plant():
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2)
    res = pm.simulate(mpc, ocp.model.with_params(m1=3.0, c1=0.0), [0.0, 0.0], 3.0)
    cert = certify(res, ocp, None)
    assert cert.plant_dissipation is None
    assert cert.recursive_feasibility["worst_initial_mismatch"] > 1e-2
    assert cert.lyapunov["violations"] > 0  # the decrease is a nominal promise only


def test_certificate_in_summary_agrees_with_results_csv(tmp_path):
    out = tmp_path / "run"
    assert cli.main(["robot", "--duration", "0.2", "--intervals", "175", "--sampling-period", "0.02", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    cert = summary["certificate"]
    rows = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    col = {k: np.array([float(r[k]) for r in rows]) for k in ("V", "stage_cost_applied", "supply", "input_sq", "output_sq", "z", "candidate_mismatch", "candidate_residual")}
    # Lyapunov decrease, recomputed
    dec = col["V"][1:] - col["V"][:-1] + col["stage_cost_applied"][:-1]
    assert cert["lyapunov"]["worst"] == pytest.approx(dec.max(), rel=1e-9)
    assert cert["lyapunov"]["violations"] == int(np.sum(dec > cert["lyapunov"]["tolerance"]))
    # Theorem 2: the measured passivity integral, recomputed
    gamma = summary["settings"]["gamma"]
    integral = np.concatenate([[0.0], np.cumsum(col["supply"] + gamma * col["input_sq"])])
    assert cert["controller_passivity"]["max_integral"] == pytest.approx(integral.max(), rel=1e-12)
    assert summary["final_z"] == pytest.approx(integral[-1], rel=1e-9)  # measured mode
    # Theorem 1, recomputed
    assert cert["recursive_feasibility"]["worst_initial_mismatch"] == pytest.approx(col["candidate_mismatch"].max())
    assert cert["recursive_feasibility"]["worst_residual"] == pytest.approx(col["candidate_residual"].max())
    # The plant's dissipation, recomputed with the real arm's energy
    from passivempc.models import REAL_PARAMS

    plant = flexible_joint_robot(REAL_PARAMS)
    names = plant.states
    X = [np.array([float(r[n]) for n in names]) for r in rows] + [np.array([summary["final_state"][n] for n in names])]
    S = np.array([plant.storage(x) for x in X])
    slack = np.concatenate([[0.0], np.cumsum(col["supply"])]) - (S - S[0])
    assert cert["plant_dissipation"]["min_slack"] == pytest.approx(slack.min(), abs=1e-9)
    assert flexible_joint_robot(NOMINAL_PARAMS).has_storage
