"""Fault injection: a run that stops early keeps every completed step; interrupts always stop a run;
the last resort when no plan is left."""

import dataclasses
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import passivempc as pm
from passivempc import cli

from conftest import FailingSolver, msd_problem


class ExplodingPlant(pm.Plant):
    """A plant whose integration fails at a chosen interval (as CVODES' CV_TOO_MUCH_WORK would)."""

    def __init__(self, *args, fail_at: int, **kw):
        super().__init__(*args, **kw)
        self.calls, self.fail_at = 0, fail_at

    def advance(self, x, u):
        self.calls += 1
        if self.calls > self.fail_at:
            raise RuntimeError("integrator plant failed: CV_TOO_MUCH_WORK")
        return super().advance(x, u)


def test_a_plant_failure_keeps_every_completed_step(monkeypatch):
    ocp = msd_problem()
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2)
    full = pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0)
    sim_module = sys.modules["passivempc.simulate"]
    monkeypatch.setattr(sim_module, "Plant", lambda *a, **kw: ExplodingPlant(*a, fail_at=9, **kw))
    with pytest.raises(RuntimeError, match="CV_TOO_MUCH_WORK") as info:
        pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0)
    part = info.value.partial_result
    d = mpc.steps_per_sample
    assert not part.completed and part.steps == 9 // d  # the period in which the plant failed is not counted
    assert f"t={part.steps * 0.2:.4f}" in part.stop_reason and "CV_TOO_MUCH_WORK" in part.stop_reason and "state [" in part.stop_reason
    np.testing.assert_array_equal(part.x, full.x[: part.steps])  # the completed steps are the same run's
    np.testing.assert_array_equal(part.x_fine, full.x_fine[: part.steps * d + 1])
    assert part.x_final.tolist() == full.x_fine[part.steps * d].tolist()
    assert any("passivempc.simulate: stopped at" in note for note in info.value.__notes__)


def test_the_progress_line_and_a_local_feedback_step(capsys):
    """A local-feedback step has no solution: the progress line says so instead of crashing."""
    step = pm.ControlStep(inputs=np.zeros((1, 2)), solution=None, fallback=False, plan_exhausted=False,
                          z_predicted=0.0, x_predicted=np.zeros(8), predicted_cost=0.0, local=True)
    import io

    stream = io.StringIO()
    cli.Progress(stream=stream)(0, 1, 0.01, step)
    assert "local feedback (no solve)" in stream.getvalue()


def test_bad_out_paths_and_options_fail_before_anything_runs(tmp_path, monkeypatch):
    import passivempc.bench as bench_module

    def never(*args, **kwargs):
        raise AssertionError("a closed loop ran before the arguments were checked")

    monkeypatch.setattr(sys.modules["passivempc.simulate"], "simulate", never)
    monkeypatch.setattr(bench_module, "run_closed_loop", never)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["run", "msd-chain", "--out", str(blocker), "--no-progress"]) == 2
    assert cli.main(["bench", "--solvers", "", "--out", str(tmp_path / "b.json")]) == 2
    assert cli.main(["bench", "--solvers", "ipopt", "--out", str(tmp_path)]) == 2
    assert cli.main(["run", "msd-chain", "--tolerance", "nan", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["robot", "--no-passivity", "--pointwise-passivity", "0.1"])


def test_ctrl_c_during_ipopt_stops_the_run_and_writes_the_partial_results(tmp_path):
    """SIGINT in the middle of a CLI run: not a failed solve; the completed steps are written, exit 130."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "passivempc", "robot", "--solver", "ipopt", "--intervals", "175", "--sampling-period", "0.02",
         "--duration", "25", "--out", str(out)],
        stderr=subprocess.PIPE, text=True,
        # Ctrl-C's default action, also when the tests run in a shell's background job (SIGINT ignored)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # wait until the loop runs (progress lines), then interrupt
    seen = ""
    deadline = time.time() + 240
    while time.time() < deadline:
        line = proc.stderr.readline()
        seen += line
        if "step " in line and "/1250" in line:
            break
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    rest = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, seen + rest
    assert "partial results written" in rest and "KeyboardInterrupt" in rest
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False and "KeyboardInterrupt" in summary["stop_reason"]
    assert summary["failed_solves"] == 0 and summary["steps"] >= 1
    assert (out / "results.csv").read_text().count("\n") == summary["steps"] + 1


def test_a_ctrl_c_is_held_until_the_step_ends_and_a_second_one_interrupts_at_once():
    """The CLI's SIGINT handling: the first signal only sets a flag (so a C extension polling for
    signals cannot swallow it), the check between steps raises; a second signal raises at once; the
    previous handler is back afterwards."""
    import os

    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in an interactive run
    with cli.interrupt_between_steps() as check:
        check()  # nothing received: no exception
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)  # the handler runs here and must not raise
        with pytest.raises(KeyboardInterrupt, match="after the step"):
            check()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    signal.signal(signal.SIGINT, before)
    # a process started with SIGINT ignored (nohup, a background job) keeps ignoring it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with cli.interrupt_between_steps() as check:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
            check()
    finally:
        signal.signal(signal.SIGINT, before)


def test_a_progress_that_raises_stops_the_run_with_its_step_completed():
    """simulate calls progress once a step is complete: the step it raises in is in the partial result."""
    ocp = msd_problem(intervals=10, horizon=1.0)
    mpc = pm.PassiveMPC(ocp, sampling_period=0.2)

    def stop_at_3(k, K, t, step):
        if k == 3:
            raise KeyboardInterrupt("stop")

    with pytest.raises(KeyboardInterrupt) as info:
        pm.simulate(mpc, ocp.model, [0.0, 0.0], 2.0, progress=stop_at_3)
    part = info.value.partial_result
    assert part.steps == 4 and not part.completed and "KeyboardInterrupt" in part.stop_reason


def _shifted_storage(ocp, x):
    k, m = ocp.model.params["k1"], ocp.model.params["m1"]
    xbar = ocp.equilibrium.state
    return 0.5 * m * (x[:, 1] - xbar[1]) ** 2 + 0.5 * k * (x[:, 0] - xbar[0]) ** 2


def test_the_passive_last_resort_takes_over_when_no_plan_is_left_and_hands_back():
    """P(x, z) 'infeasible' for longer than a plan lasts: the damping injection u = u_bar - K (y - y_bar)
    is applied (it dissipates the shifted storage faster than u_bar), every step re-tries P cold, and
    the MPC takes over again at the first success; every switch is logged."""
    base = msd_problem(intervals=10, horizon=1.0)  # a plan lasts 1 s = 5 periods of 0.2 s
    runs = {}
    for name, law in (("damping", pm.DampingInjection(gain=2.0)), ("hold", None)):
        ocp = dataclasses.replace(base, last_resort=law)
        solver = FailingSolver(range(3, 15))
        mpc = pm.PassiveMPC(ocp, sampling_period=0.2, solver=solver)
        runs[name] = (pm.simulate(mpc, ocp.model, [0.0, 0.0], 4.0), solver, mpc)
    res, solver, mpc = runs["damping"]
    exhausted = np.flatnonzero(res.plan_exhausted)
    assert exhausted.size > 0 and exhausted[0] == 3 + 4  # the shifted plan covered steps 3-6
    assert not res.fallback[15:].any() and res.status[15] == "success"  # handed back at the first success
    assert solver.resets >= exhausted.size  # cold re-tries, one per step without a plan
    assert any("damping injection (plan exhausted)" in e for e in res.events)
    assert any("back to the MPC" in e for e in res.events)
    # the applied inputs of the last resort are the law at the predicted states, saturated to U
    K, ubar = 2.0, base.equilibrium.input
    k = exhausted[0]
    u0 = np.clip(ubar - K * (base.model.output(res.x[k]) - base.output_target), -5, 5)
    np.testing.assert_allclose(res.u[k], u0, rtol=0, atol=1e-12)
    # damping injected at the passive output dissipates the (shifted) storage faster than holding u_bar
    d = mpc.steps_per_sample
    a, b = exhausted[0] * d, (exhausted[-1] + 1) * d
    drop = {name: -np.diff(_shifted_storage(base, r.x_fine[[a, b]]))[0] for name, (r, _, _) in runs.items()}
    assert drop["damping"] > drop["hold"] > 0
    assert runs["hold"][0].u[k][0] == pytest.approx(ubar[0])


def test_last_resort_arguments_are_checked():
    with pytest.raises(pm.InvalidArgumentError, match="not positive definite"):
        pm.DampingInjection(gain=-1.0)
    with pytest.raises(pm.InvalidArgumentError, match="last_resort='pd'"):
        pm.PassiveMPC(msd_problem(), sampling_period=0.2, last_resort="pd")
