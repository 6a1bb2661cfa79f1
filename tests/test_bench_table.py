"""The tables `passivempc bench` prints: columns aligned whatever the solvers' names."""

from __future__ import annotations

from passivempc.bench import format_scaling, format_table, run_closed_loop


def _column_ends(line: str) -> list[int]:
    """Where each whitespace-separated field of a line ends (the columns are right-aligned)."""
    ends, inside = [], False
    for i, ch in enumerate(line + " "):
        if ch != " " and not inside:
            inside = True
        elif ch == " " and inside:
            inside = False
            ends.append(i)
    return ends


def test_the_tables_align_a_long_solver_name():
    runs = [run_closed_loop(name, intervals=175, steps=3, sampling_period=0.02).summary
            for name in ("sqp-ipm-rti", "sqp-ipm-rti-threads")]
    head, _, short, long_, *_ = format_table(runs).splitlines()
    # the fields after the solver's name end at the same places for either name, the last where the header's does
    assert _column_ends(short)[1:] == _column_ends(long_)[1:]
    assert _column_ends(short)[-1] == _column_ends(head)[-1]
    rows = [{"intervals": 175, "solver": s["solver"], "steps": s["steps"], "build_time_s": s["build_time_s"],
             "first_solve_s": s["first_solve_s"], "solve_time_s": s["solve_time_s"],
             "preparation_time_s": s["preparation_time_s"], "feedback_time_s": s["feedback_time_s"]} for s in runs]
    head, _, short, long_, *_ = format_scaling(rows).splitlines()
    assert _column_ends(short)[2:] == _column_ends(long_)[2:]
    assert _column_ends(short)[-1] == _column_ends(head)[-1]


def test_the_speed_probe_measures_iterations_without_touching_the_loop():
    """`SpeedProbe` times StageIPM's interior-point iterations on a QP of the controller's size with a
    solver and work array of its own: measured between a preparation and its step, the closed loop
    is the one without it, to the bit. A controller without StageIPM has no probe (None)."""
    import numpy as np

    import passivempc as pm
    from passivempc.bench import SpeedProbe

    from conftest import msd_problem

    ocp = msd_problem()
    runs = []
    for probe_between in (False, True):
        mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()), deadline="cycle")
        probe = SpeedProbe(mpc, iterations=20, repeats=3)
        x, inputs = np.zeros(2), []
        for _ in range(6):
            step = mpc.step(x)
            inputs.append(step.inputs)
            x = step.x_predicted
            mpc.prepare()
            if probe_between:
                seconds = probe.measure()
                assert seconds is not None and 0.0 < seconds < 1.0
            mpc.update_z(supply=0.0)
        runs.append((np.array(inputs), step.solution.value, step.solution.w))
    # a deadline of a whole period is never reached here: the same steps (the loop's own times vary)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    assert SpeedProbe(pm.PassiveMPC(ocp, sampling_period=0.2, solver=pm.Ipopt())).measure() is None
    summary = run_closed_loop("sqp-ipm-rti", intervals=175, steps=3, sampling_period=0.02).summary
    speed = summary["ipm_iteration_s"]
    assert 0.0 < speed["before"] < 1.0 and 0.0 < speed["after"] < 1.0
    assert "the machine's speed, one StageIPM interior-point iteration at N = 175" in format_table([summary])
    from passivempc.bench import scaling

    (row,) = scaling(["sqp-ipm-rti"], sizes=(175,), steps=3)
    assert 0.0 < row["ipm_iteration_s"]["after"] < 1.0
    line = format_scaling([row]).splitlines()[2]
    assert line.split()[-1] == f"{row['ipm_iteration_s']['after'] * 1e3:.2f}"  # the probe's column
    per_it = row["qp_iterations"]["median_time_per_iteration_s"]
    assert line.split()[-2] == f"{per_it / 175 * 1e6:.2f}"  # us per interval and QP iteration
    assert line.split()[-3] == f"{row['qp_iterations']['median']:.0f}"  # the steps' median QP iterations
    assert line.split()[-4] == f"{row['solve_time_s']['median'] / 175 * 1e6:.3f}"  # us per interval: the target


def test_the_speed_probe_checks_its_counts():
    import pytest

    import passivempc as pm
    from passivempc.bench import SpeedProbe

    from conftest import msd_problem

    mpc = pm.PassiveMPC(msd_problem(), sampling_period=0.2, solver=pm.SQP(qp=pm.StageIPM()))
    for bad in ({"iterations": 0}, {"repeats": 1.5}, {"iterations": True}):
        with pytest.raises(pm.InvalidArgumentError, match=rf"SpeedProbe\({next(iter(bad))}="):
            SpeedProbe(mpc, **bad)


def test_the_scaling_table_fits_a_straight_line_through_the_median_steps():
    """bench --scaling's line t = a + b N: median steps on a line give it back with no deviation, one
    size off the line by 10 % shows as the largest deviation, and fewer than three sizes give none."""
    import pytest

    from passivempc.bench import format_scaling, linear_fit

    def row(N, t):
        return {"intervals": N, "solver": "s", "steps": 20, "build_time_s": 0.0, "first_solve_s": 0.0,
                "solve_time_s": {"median": t, "p95": t, "max": t}, "qp_iterations": {"median": 4.0}}

    sizes = (175, 350, 875, 1750, 3500)
    a, b, worst = linear_fit([row(N, 1e-4 + 2e-6 * N) for N in sizes], "s")
    assert a == pytest.approx(1e-4) and b == pytest.approx(2e-6) and worst < 1e-9
    bent = [row(N, (1e-4 + 2e-6 * N) * (1.1 if N == 3500 else 1.0)) for N in sizes]
    assert linear_fit(bent, "s")[2] > 0.02  # the bend is not fitted away
    assert linear_fit(bent[:2], "s") is None and linear_fit(bent, "other") is None
    assert format_scaling(bent).splitlines()[-1].startswith("s: a straight line through the median steps")
