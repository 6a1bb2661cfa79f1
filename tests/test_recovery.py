"""The real-time SQP gets back on track on a strongly mismatched arm.

Plant 7 of ``benchmarks/lost_plan_search.py --seed 1`` (30 arms whose seven mismatched parameters
me, de, lce, k1, k2, b1, b2 are drawn uniformly within +-90 % of nominal; N = 175, delta = 0.02 s,
24 s, ``sqp-ipm-rti``): the one-QP real-time loop lost its plan for good there (1187 of 1200 steps
fell back with u_bar once the plan had run out, reproduced below with ``recover_after=None`` and
``HoldInput()``), while IPOPT falls back 37 times and ends 0.088 from the target. After a failed
step the controller now re-tries cold (the SQP iterates to convergence from the shifted plan):
measured 45 fallbacks and a final error of 0.087.
"""

import numpy as np

import passivempc as pm
from passivempc.models import flexible_joint_robot, paper_problem

# seed 1, plant 7 (see the module docstring)
PLANT_7 = {
    "me": 3.150656188829397, "de": 0.6963426148180095, "lce": 0.9100646968791851, "k1": 0.4449092662362435,
    "k2": 2.316383235063231, "b1": 0.0044438306690296045, "b2": 0.012339735562716142,
}
IPOPT_FALLBACKS, IPOPT_ERROR = 37, 0.088  # measured with pm.Ipopt() on the same loop (about 4 minutes)


def _run(ocp, **kw):
    mpc = pm.PassiveMPC(ocp, sampling_period=0.02, solver=pm.solver_from_name("sqp-ipm-rti"), **kw)
    return pm.simulate(mpc, flexible_joint_robot(PLANT_7), np.zeros(8), 24.0)


def test_the_real_time_loop_recovers_a_lost_plan_like_ipopt():
    ocp = paper_problem(intervals=175)
    target = ocp.equilibrium.state
    res = _run(ocp)  # the default: a cold re-try after every failed step
    lost = _run(ocp, recover_after=None, last_resort=pm.HoldInput())  # no recovery until the plan runs out, then u_bar
    err = float(np.max(np.abs(res.x_final - target)))
    err_lost = float(np.max(np.abs(lost.x_final - target)))
    # the loop never runs out of plan (measured: 0 exhausted steps, 45 fallbacks, error 0.087)
    assert not np.any(res.plan_exhausted)
    assert res.fallbacks <= 3 * IPOPT_FALLBACKS
    assert err <= 2 * IPOPT_ERROR
    assert any("cold re-try from the shifted plan" in e for e in res.events)
    assert any("back to the MPC" in e for e in res.events)
    # without the recovery the plan is lost (measured 1187 fallbacks, the arm 31.9 from the target)
    assert lost.fallbacks > 1000 and err_lost > 10
