"""The paper's scenario: the nominal controller drives the mismatched ("real") arm to the target."""

import numpy as np
import pytest

import passivempc as pm
from passivempc.models import REAL_PARAMS, flexible_joint_robot
from passivempc.report import settle_time, summarize


@pytest.fixture(scope="module")
def real_arm_run(arm_ocp):
    # Shortened for CI: N = 175 intervals (delta = 0.02 s) instead of 1750; the paper's T, cost,
    # sets, beta and gamma. The arm settles (error < 1e-2) after about 20 s of simulated time.
    mpc = pm.PassiveMPC(arm_ocp, sampling_period=0.02)
    return pm.simulate(mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), 24.0)


def test_mismatched_arm_converges(arm_ocp, real_arm_run):
    res = real_arm_run
    target = arm_ocp.equilibrium.state
    err = np.abs(res.x_fine - target).max(axis=1)
    assert res.fallbacks == 0
    assert err[-1] < 0.02
    # Converging, not passing by: the error shrinks over the run and stays small at the end.
    half = len(err) // 2
    assert err[-len(err) // 8 :].max() < 0.25 * err[half : half + len(err) // 8].max()
    assert settle_time(res, target, 0.05) is not None


def test_mismatched_arm_respects_inputs_and_reports_z(arm_ocp, real_arm_run):
    res = real_arm_run
    s = summarize(res, arm_ocp)
    assert s["max_input_violation"] == 0.0
    # z <= beta holds in every plan; with the measured output of the mismatched arm it may exceed beta
    # by what the model mispredicts within one sampling period. Report, and bound it.
    assert s["max_z_over_beta"] <= 1.0 + 1e-3
    assert np.max(res.z) >= 0.99 * arm_ocp.passivity.beta  # active in the transient
