import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import passivempc as pm  # noqa: E402
from passivempc.models import paper_problem  # noqa: E402

# A shortened arm problem for CI: the paper's horizon T = 3.5 s and cost, N = 175 intervals of
# 0.02 s, delta = one interval.
ARM_INTERVALS = 175
ARM_DELTA = 0.02


@pytest.fixture(scope="session")
def arm_ocp():
    return paper_problem(intervals=ARM_INTERVALS)


@pytest.fixture(scope="session")
def arm_mpc(arm_ocp):
    return pm.PassiveMPC(arm_ocp, sampling_period=ARM_DELTA)


@pytest.fixture(scope="session")
def arm_first(arm_mpc):
    """The solution of the arm's first problem P(0, 0)."""
    return arm_mpc.solve(np.zeros(8), 0.0)


class FailingSolver:
    """A solver strategy around ``inner`` (IPOPT by default) whose solves numbered in ``fail_on``
    (0-based, counted over the instance's life) report failure with the guess as their plan; the
    rest of the solver-instance protocol is forwarded, and ``resets`` counts the controller's
    cold re-tries."""

    name = "failing-ipopt"

    def __init__(self, fail_on, inner=None):
        self.fail_on = frozenset(fail_on)
        self.inner = pm.Ipopt() if inner is None else inner
        self.resets = 0

    def build(self, nlp, layout):
        import dataclasses

        inner, outer = self.inner.build(nlp, layout), self

        class Instance:
            calls = 0
            warm_start_multipliers = inner.warm_start_multipliers
            compile_report = inner.compile_report
            supports_deadline = False
            memory = None

            def reset(self):
                outer.resets += 1
                inner.reset()

            def prepare(self, w0):
                inner.prepare(w0)

            def solve(self, p, w0, **kw):
                r = inner.solve(p, w0, **kw)
                Instance.calls += 1
                if Instance.calls - 1 in outer.fail_on:
                    return dataclasses.replace(r, status=pm.SolveStatus.FAILED, message="injected failure", w=w0)
                return r

        return Instance()


def msd_problem(model=None, *, beta=2.0, gamma=0.05, intervals=40, horizon=4.0, target=1.0, passivity="default"):
    """A mass-spring-damper regulated to position ``target`` (held by the spring: u_bar = k target)."""
    from passivempc.models import mass_spring_damper

    model = mass_spring_damper(1) if model is None else model
    k = model.params["k1"]
    xbar = np.array([target, 0.0])
    ubar = np.array([k * target])
    cost = pm.QuadraticCost(state_weight=[10.0, 1.0], input_weight=[0.1], state_ref=xbar, input_ref=ubar)
    return pm.PassiveOCP(
        model=model, stage_cost=cost, horizon=horizon, intervals=intervals,
        state_bounds=pm.Box([-2.0, -3.0], [2.0, 3.0]), input_bounds=pm.Box([-5.0], [5.0]),
        equilibrium=pm.Equilibrium(xbar, ubar),
        passivity=pm.Passivity(beta=beta, gamma=gamma) if passivity == "default" else passivity,
    )
