"""The command line writes what the issue promises: results.csv, summary.json, the paper's figures."""

import csv
import json

import numpy as np
import pytest

from passivempc import cli
from passivempc._codegen import cpu_model as pm_cpu_model
from passivempc.models.robot import robot_target


def _run(tmp_path, *extra):
    out = tmp_path / "run"
    code = cli.main(["robot", "--duration", "0.1", "--intervals", "175", "--sampling-period", "0.02", "--out", str(out), *extra])
    return code, out


def test_robot_command_writes_results_summary_and_figures(tmp_path, capsys):
    code, out = _run(tmp_path, "--plant", "nominal")
    assert code == 0
    rows = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    assert len(rows) == 5
    assert list(rows[0])[:20] == [
        "t", "theta1", "theta2", "dtheta1", "dtheta2", "q1", "q2", "dq1", "dq2", "u1", "u2", "z", "V",
        "solve_time_s", "latency_s", "preparation_s", "preparation_after_s", "iterations", "status", "fallback",
    ]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("converged", "final_error", "first_cost", "max_z_over_beta", "max_state_violation",
                "max_input_violation", "solve_time_s", "steps", "fallbacks", "solver", "settings", "versions"):
        assert key in summary
    assert set(summary["solve_time_s"]) >= {"median", "p95", "max"}
    assert summary["steps"] == 5 and summary["solver"]["name"] == "ipopt"
    assert summary["settings"]["plant"] == "flexible_joint_robot" and summary["plant_kind"] == "nominal"
    assert summary["versions"]["casadi"].startswith("3.")
    # The numbers in the summary are those of the CSV.
    assert summary["first_cost"] == pytest.approx(float(rows[0]["V"]))
    assert summary["max_z_over_beta"] >= max(float(r["z"]) for r in rows) / 1000.0
    x_last = np.array([float(rows[-1][n]) for n in ("theta1", "theta2", "dtheta1", "dtheta2", "q1", "q2", "dq1", "dq2")])
    assert np.abs(x_last - robot_target()).max() > 0.1  # 0.1 s is not enough to arrive: converged must say so
    assert summary["converged"] is False
    for name in ("fig3_q", "fig4_theta", "fig5_dq", "fig6_dtheta", "fig7_z_over_beta", "fig8_u"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "max z/beta" in printed and "converged" in printed


def test_robot_command_reports_bad_settings_cleanly(tmp_path, capsys):
    code, _ = _run(tmp_path, "--beta", "-1")
    assert code == 2
    assert "beta=-1.0 must be finite and > 0" in capsys.readouterr().err


def test_robot_command_rejects_unknown_options(tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["robot", "--horizont", "3"])


def test_robot_command_with_terminal_set_and_tuning(tmp_path):
    code, out = _run(tmp_path, "--terminal-set", "--tune-passivity", "--plant", "nominal")
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    ts, tune = summary["terminal_set"], summary["passivity_tuning"]
    assert ts["invariant"] and ts["inputs_within_bounds"] and ts["level"] > 0
    assert tune["relative_cost"] <= tune["cost_tolerance"] * (1 + 1e-9)
    assert summary["settings"]["beta"] == pytest.approx(tune["beta"])


def test_a_run_with_stageipm_records_the_machines_speed(tmp_path, capsys):
    """summary.json of a run on StageIPM has the machine's speed before and after it (one interior-point
    iteration, `SpeedProbe`), and the printed summary says it; a run on IPOPT has none."""
    code, out = _run(tmp_path, "--plant", "nominal", "--solver", "sqp-ipm-rti", "--no-progress")
    assert code == 0
    speed = json.loads((out / "summary.json").read_text())["ipm_iteration_s"]
    assert 0.0 < speed["before"] < 1.0 and 0.0 < speed["after"] < 1.0
    printed = capsys.readouterr().out
    assert f"one interior-point iteration {speed['before'] * 1e3:.2f} ms before the run" in printed
    cpu = json.loads((out / "summary.json").read_text())["versions"]["cpu"]
    assert cpu.startswith(pm_cpu_model()) and f"machine              {cpu}" in printed
    code, out = _run(tmp_path / "ipopt", "--plant", "nominal")
    assert code == 0 and json.loads((out / "summary.json").read_text())["ipm_iteration_s"] is None
