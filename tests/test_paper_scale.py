"""The paper's full problem size (N = 1750): slow, run by make test-slow."""

import numpy as np
import pytest

import passivempc as pm
from passivempc.models import REAL_PARAMS, flexible_joint_robot, paper_problem

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_mpc():
    return pm.PassiveMPC(paper_problem(), sampling_period=0.01)


def test_paper_first_problem(paper_mpc):
    ocp = paper_mpc.ocp
    sol = paper_mpc.solve(np.zeros(8), 0.0)
    assert sol.ok and ocp.intervals == 1750 and paper_mpc.steps_per_sample == 5
    tr = sol.trajectory
    assert ocp.state_bounds.violation(tr.x).max() <= 1e-9 and ocp.input_bounds.violation(tr.u).max() <= 1e-9
    assert sol.residuals.max_gap <= 1e-7
    assert tr.z.max() <= 1000 + 1e-7 and tr.z.max() >= 1000 * (1 - 1e-6)


def test_paper_closed_loop_first_second(paper_mpc):
    res = pm.simulate(paper_mpc, flexible_joint_robot(REAL_PARAMS), np.zeros(8), 1.0)
    assert res.fallbacks == 0
    assert paper_mpc.ocp.input_bounds.violation(res.u_fine).max() == 0.0
