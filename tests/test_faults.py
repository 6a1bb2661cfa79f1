"""Fault injection: a run that stops early keeps every completed step; interrupts always stop a run."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import passivempc as pm
from passivempc import cli

from conftest import msd_problem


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


def test_bad_out_paths_and_options_fail_before_anything_runs(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    t0 = time.perf_counter()
    assert cli.main(["run", "msd-chain", "--out", str(blocker), "--no-progress"]) == 2
    assert cli.main(["bench", "--solvers", "", "--out", str(tmp_path / "b.json")]) == 2
    assert cli.main(["bench", "--solvers", "ipopt", "--out", str(tmp_path)]) == 2
    assert cli.main(["run", "msd-chain", "--tolerance", "nan", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert time.perf_counter() - t0 < 60  # generous: nothing was simulated
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["robot", "--no-passivity", "--pointwise-passivity", "0.1"])


def test_ctrl_c_during_ipopt_stops_the_run_and_writes_the_partial_results(tmp_path):
    """SIGINT in the middle of a CLI run: not a failed solve; the completed steps are written, exit 130."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "passivempc", "robot", "--solver", "ipopt", "--intervals", "175", "--sampling-period", "0.02",
         "--duration", "25", "--out", str(out)],
        stderr=subprocess.PIPE, text=True,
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
