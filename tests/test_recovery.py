"""The passive last resort and cold recovery on a strongly mismatched arm (real-time SQP).

The plant: index 7 of ``benchmarks/lost_plan_search.py --seed 1`` (numpy.random.default_rng(1),
30 plants, each of me, de, lce, k1, k2, b1, b2 uniform in nominal * (1 +- 0.9), drawn in that
order plant after plant). It is the plant of the report where the one-QP real-time solver lost its
plan for good before the recovery existed (1187 of 1200 steps fell back; reproduced below with
``last_resort=pm.HoldInput()``).

Measured (N = 175, delta = 0.02 s, 24 s from rest, sqp-ipm-rti):

  last resort          fallbacks  plan exhausted  back to the MPC  final max|x - x_bar|  max |angle|
  damping injection    917        743             1 (t = 18.60 s)  1.22                  4.43
  u_bar (HoldInput)    1187       1013            0                31.9                  30.4
  IPOPT (no last resort needed)  37 fallbacks, plan never exhausted, final error 0.088

So the recovery keeps the arm bounded and hands back to the MPC once, but it does NOT reach
IPOPT's result: 25x IPOPT's fallbacks and 14x its final error. This test asserts only what holds.
(On plant 12 of the same draw the damping injection brings the arm to rest outside X, theta2 = 3.8
> 5 pi / 6, where P(x, z) is infeasible for every solver (node 1 must lie in X): no recovery
happens, and u_bar does better there; see the benchmark.)
"""

import numpy as np

import passivempc as pm
from passivempc.models import flexible_joint_robot, paper_problem

# seed 1, plant 7 (see the module docstring)
PLANT_7 = {
    "me": 3.150656188829397, "de": 0.6963426148180095, "lce": 0.9100646968791851, "k1": 0.4449092662362435,
    "k2": 2.316383235063231, "b1": 0.0044438306690296045, "b2": 0.012339735562716142,
}


def _run(ocp, last_resort=None):
    mpc = pm.PassiveMPC(ocp, sampling_period=0.02, solver=pm.solver_from_name("sqp-ipm-rti"), last_resort=last_resort)
    return pm.simulate(mpc, flexible_joint_robot(PLANT_7), np.zeros(8), 24.0)


def test_damping_last_resort_recovers_and_bounds_the_arm():
    ocp = paper_problem(intervals=175)
    target = ocp.equilibrium.state
    res = _run(ocp)  # the problem's own last resort: damping injection u = -20 y
    held = _run(ocp, pm.HoldInput())
    assert res.settings["last_resort"] == "damping injection"

    err = float(np.max(np.abs(res.x_final - target)))
    err_held = float(np.max(np.abs(held.x_final - target)))
    back = [e for e in res.events if "back to the MPC" in e]

    # the plan runs out (measured 743 steps) and the cold re-try hands back to the MPC (measured once)
    assert np.any(res.plan_exhausted)
    assert len(back) >= 1
    # after the hand-back the MPC keeps its plan to the end (measured: no fallback in the last 270 steps, 5.4 s)
    assert not np.any(res.fallback[-200:])
    # bounded: angles stay within 6 rad (measured 4.43) while u_bar lets the arm spin (measured 30.4)
    assert np.abs(res.x_fine[:, [0, 1, 4, 5]]).max() < 6.0
    assert np.abs(held.x_fine[:, [0, 1, 4, 5]]).max() > 15.0
    # final error: measured 1.22 against 31.9 under u_bar (IPOPT: 0.088, NOT reached); the arm is still
    # moving after the hand-back: max|x - x_bar| ranges over 0.59..1.88 in the last 2 s
    assert err < 2.5
    assert err < 0.2 * err_held
    # fewer fallbacks than under u_bar (measured 917 against 1187; IPOPT 37, NOT reached)
    assert res.fallbacks < 0.9 * held.fallbacks
