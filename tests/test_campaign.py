"""Robustness campaigns (passivempc.campaign): reproducible draws, Dask equals serial, nothing lost."""

import json
import os
import signal

import numpy as np
import pytest

pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import passivempc as pm  # noqa: E402
from passivempc import campaign as cp  # noqa: E402
from passivempc import cli  # noqa: E402
from passivempc.examples import EXAMPLES  # noqa: E402

VARIANTS = (cp.Variant("passive"), cp.Variant("standard", passivity=None))
# dc-motor, 1 s (20 sampling instants) per run, IPOPT: a fraction of a second each
SPEC = cp.CampaignSpec("dc-motor", samples=3, seed=7, variants=VARIANTS, duration=1.0, passivity_samples=300,
                       passivity_trajectories=2)


def outcome(frame):
    """The columns that must agree between runs (not timings, not the worker's name)."""
    return frame[list(cp.RESULT_COLUMNS)].sort_values(["index", "variant"]).reset_index(drop=True)


def plant_outcome(frame):
    return frame[list(cp.PLANT_COLUMNS)].sort_values("index").reset_index(drop=True)


def stored_files(out):
    return sorted(p.relative_to(out).as_posix() for p in out.glob("samples/*/*.parquet")) + sorted(
        p.relative_to(out).as_posix() for p in out.glob("plants/*.parquet"))


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return cp.run_campaign(SPEC, out, workers=0, progress=False)


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client

    with cp._local_cluster(2) as c, Client(c) as client:
        yield client


def test_draws_are_reproducible_per_sample_and_sample_0_is_the_example_plant():
    spec = cp.CampaignSpec("robot", samples=5, seed=3, intervals=175, sampling_period=0.02)
    more = cp.CampaignSpec("robot", samples=50, seed=3, intervals=175, sampling_period=0.02)
    assert cp.draw_sample(spec, 4) == cp.draw_sample(more, 4)  # independent of the campaign's size
    assert cp.draw_samples(spec)[0].params == dict(EXAMPLES["robot"].plant().params)  # the paper's real arm
    assert cp.draw_sample(spec, 1) != cp.draw_sample(cp.CampaignSpec("robot", samples=5, seed=4, intervals=175), 1)
    nominal = cp.nominal_params(spec)
    for s in cp.draw_samples(more)[1:]:
        for k in ("me", "de", "lce", "k1", "k2", "b1", "b2"):
            assert abs(s.params[k] / nominal[k] - 1) <= cp.DEFAULT_SPREAD
        assert s.params["m1"] == nominal["m1"]  # not spread
    logn = cp.CampaignSpec("dc-motor", samples=20, seed=1,
                           distribution=cp.ParameterDistribution(spread={"R": 2.0}, kind="lognormal"))
    assert all(s.params["R"] > 0 for s in cp.draw_samples(logn))
    box = cp.CampaignSpec("dc-motor", samples=6, seed=2, initial_state=pm.Box([-1, -1, 0.5], [1, 1, 1.5]))
    x0s = np.array([s.x0 for s in cp.draw_samples(box)])
    assert np.all(x0s[0] == 0) and np.all((x0s[1:, 2] >= 0.5) & (x0s[1:, 2] <= 1.5))


def test_settings_are_checked_and_name_the_fix(tmp_path):
    with pytest.raises(pm.InvalidArgumentError, match="not in the gallery"):
        cp.CampaignSpec("arm")
    with pytest.raises(pm.InvalidArgumentError, match="kind='lognormal'"):
        cp.ParameterDistribution(spread={"R": 1.5})
    with pytest.raises(pm.InvalidArgumentError, match="used twice"):
        cp.CampaignSpec("dc-motor", variants=(cp.Variant("a"), cp.Variant("a", passivity=None)))
    with pytest.raises(pm.InvalidArgumentError, match="solver"):
        cp.Variant("x", solver="fast")
    with pytest.raises(pm.InvalidArgumentError, match="not parameters"):
        cp.draw_sample(cp.CampaignSpec("dc-motor", distribution=cp.ParameterDistribution(spread={"Q": 0.1})), 1)
    with pytest.raises(pm.InvalidArgumentError, match="omit samples"):
        cp.CampaignSpec("dc-motor", samples=5, distribution=cp.ParameterDistribution(parameter_sets=({"R": 2.0},)))
    (tmp_path / "p.csv").write_text("R,J\n1.5,0.03\n2.0,\n")
    (tmp_path / "p.json").write_text(json.dumps([{"R": 1.5, "J": 0.03}, {"R": 2.0}]))
    assert cp.load_parameter_sets(tmp_path / "p.csv") == cp.load_parameter_sets(tmp_path / "p.json")
    spec = cp.CampaignSpec("dc-motor", distribution=cp.ParameterDistribution(parameter_sets=cp.load_parameter_sets(tmp_path / "p.csv")))
    assert spec.samples == 3 and cp.draw_sample(spec, 2).params["R"] == 2.0
    v = cp.parse_variant("beta5:beta=5,solver=sqp-ipm-rti", "dc-motor")
    assert v.passivity.beta == 5.0 and v.passivity.gamma == 0.01 and v.solver == "sqp-ipm-rti"
    assert cp.parse_variant("pw:rho=0.1", "dc-motor").passivity == pm.PointwisePassivity(rho=0.1)


def test_two_dask_workers_give_exactly_the_serial_results(serial, tmp_path):
    dist = cp.run_campaign(SPEC, tmp_path / "dask", workers=2, progress=False)
    pd.testing.assert_frame_equal(outcome(dist.samples), outcome(serial.samples))
    pd.testing.assert_frame_equal(plant_outcome(dist.plants), plant_outcome(serial.plants))
    assert len(set(dist.samples["worker"])) >= 1 and set(serial.samples["status"]) == {"ok"}
    # every variant saw the identical plant, initial state and duration
    s = serial.samples
    for _, rows in s.groupby("index"):
        assert len(rows) == len(VARIANTS)
        for col in ("plant_digest", "params", "x0", "duration"):
            assert rows[col].nunique() == 1, col
        assert rows["plant_digest"].iloc[0] == cp.draw_sample(SPEC, int(rows["index"].iloc[0])).digest
    assert s.loc[s["index"] == 0, "param_R"].iloc[0] == EXAMPLES["dc-motor"].plant().params["R"]
    # the report, from the stored samples alone
    summary = json.loads((serial.out_dir / "summary.json").read_text())
    assert summary["complete"] and summary["variants"]["passive"]["stored"] == 3
    assert summary["settings"]["seed"] == 7 and "dask" in summary["report_versions"]
    p1 = summary["proposition1"]
    assert p1["strictly_output_passive"] == 3  # the motor: rho = R > 0
    assert p1["variants"]["passive"]["hypotheses_hold"] == 3 and "standard" not in p1["variants"]
    assert (serial.out_dir / "mismatch_outcome.png").exists() and (serial.out_dir / "report.md").exists()


def test_a_killed_worker_loses_and_repeats_nothing(serial, cluster, tmp_path):
    killed = []

    def kill_one(done, total, failed, record):
        busy = [addr for addr, keys in cluster.processing().items() if keys]
        if not killed and busy:  # a worker with a run in flight
            pids = cluster.run(os.getpid, workers=busy[:1])
            for pid in pids.values():
                os.kill(pid, signal.SIGKILL)  # a worker process of this test's own cluster
                killed.append(pid)

    out = tmp_path / "killed"
    res = cp.run_campaign(SPEC, out, client=cluster, progress=kill_one, report=False)
    assert killed
    assert len(stored_files(out)) == SPEC.samples * (len(VARIANTS) + 1)
    pd.testing.assert_frame_equal(outcome(res.samples), outcome(serial.samples))


def test_an_interrupted_campaign_resumes_without_losing_or_repeating(serial, cluster, tmp_path):
    out = tmp_path / "interrupted"

    def interrupt(done, total, failed, record):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign(SPEC, out, client=cluster, progress=interrupt)
    first = stored_files(out)
    assert 2 <= len([f for f in first if f.startswith("samples/")]) < SPEC.samples * len(VARIANTS)
    (out / "samples" / "passive").mkdir(parents=True, exist_ok=True)  # absent if the first runs back were all 'standard'
    (out / "samples" / "passive" / ".000002.parquet.123.tmp").write_text("half a file")  # killed mid-write
    with pytest.raises(pm.InvalidArgumentError, match="resume"):
        cp.run_campaign(SPEC, out, workers=0, progress=False)
    with pytest.raises(pm.InvalidArgumentError, match="other settings"):
        cp.run_campaign(cp.CampaignSpec("dc-motor", samples=3, seed=8, variants=VARIANTS, duration=1.0), out,
                        workers=0, resume=True, progress=False)
    res = cp.run_campaign(SPEC, out, client=cluster, resume=True, progress=False)
    assert len(stored_files(out)) == SPEC.samples * (len(VARIANTS) + 1)
    assert not list(out.glob("samples/*/.*.tmp"))
    assert res.timings["tasks"] == SPEC.samples * (len(VARIANTS) + 1) - len(first)
    pd.testing.assert_frame_equal(outcome(res.samples), outcome(serial.samples))
    runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert [r["interrupted"] for r in runs if r["tasks"]] == [True, False]


def test_a_sample_that_raises_is_recorded_and_the_campaign_finishes(tmp_path):
    # L < 0: the plant's current runs away and CVODES gives up after a few sampling instants
    dist = cp.ParameterDistribution(parameter_sets=({"L": -1e-3}, {"R": 1.2}), include_reference=False)
    spec = cp.CampaignSpec("dc-motor", distribution=dist, variants=VARIANTS[:1], duration=0.5,
                           passivity_samples=200, passivity_trajectories=1)
    res = cp.run_campaign(spec, tmp_path / "fail", workers=0, progress=False)
    bad, good = res.samples.iloc[0], res.samples.iloc[1]
    assert bad["status"] == "stopped" and bad["steps"] > 0 and "plant" in bad["error"] and not bad["converged"]
    assert np.isfinite(bad["applied_cost"])  # the summary of the completed steps (exc.partial_result)
    assert good["status"] == "ok"
    assert len(res.plants) == 2 and res.plants.iloc[0]["passivity_message"]  # its plant was analysed too
    report = (tmp_path / "fail" / "report.md").read_text()
    assert "sample 0, passive (stopped" in report
    assert res.summary["variants"]["passive"]["stopped"] == 1


def test_command_line_campaign_and_report(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["campaign", "dc-motor", "--samples", "2", "--seed", "1", "--workers", "0", "--variants", "passive",
            "--duration", "0.5", "--out", str(out), "--no-progress"]
    assert cli.main(argv) == 0
    assert "Proposition 1 (passive)" in capsys.readouterr().out
    (out / "report.md").unlink()
    assert cli.main(["campaign", "--report", str(out)]) == 0
    assert (out / "report.md").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == 2 and summary["settings"]["variants"][0]["name"] == "passive"
    assert cli.main(argv) == 2  # the folder holds a campaign: --resume or another folder
    assert "resume" in capsys.readouterr().err


def test_a_driver_killed_mid_campaign_resumes_to_the_same_results(serial, tmp_path):
    import subprocess
    import sys
    import time

    out = tmp_path / "sigkill"
    cmd = [sys.executable, "-m", "passivempc", "campaign", "dc-motor", "--samples", "3", "--seed", "7", "--workers", "0",
           "--variants", "passive,standard", "--duration", "1.0", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("samples/*/*.parquet"))) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        proc.kill()  # SIGKILL: no clean-up of any kind (this test's own child process)
        proc.wait()
    written = stored_files(out)
    assert 2 <= len([f for f in written if f.startswith("samples/")]) < 6
    spec = cp.CampaignSpec("dc-motor", samples=3, seed=7, variants=VARIANTS, duration=1.0)  # what the command line ran
    res = cp.run_campaign(spec, out, workers=0, resume=True, progress=False)
    assert len(stored_files(out)) == 3 * (len(VARIANTS) + 1)
    assert res.timings["tasks"] == 3 * (len(VARIANTS) + 1) - len(written)
    pd.testing.assert_frame_equal(outcome(res.samples), outcome(serial.samples))


def _start(cmd, log):
    """A child process of this test in its own process group (so that it and its children can be stopped together)."""
    import subprocess

    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _stop(proc):
    import subprocess

    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)  # the group this test started: the process and its own children
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    except ProcessLookupError:  # it ended on its own meanwhile
        proc.wait()


def test_a_separate_dask_cluster_gives_exactly_the_serial_results(serial, tmp_path, capsys):
    """`dask scheduler` + `dask worker --nthreads 1` as their own processes; the campaign only knows the address."""
    import socket
    import sys
    import time

    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    procs = []
    log = (tmp_path / "cluster.log").open("w")
    try:
        procs.append(_start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                             "--no-dashboard", "--scheduler-file", str(sched_file)], log))  # port 0: a free port
        address, deadline = None, time.monotonic() + 60
        while address is None and procs[0].poll() is None and time.monotonic() < deadline:
            try:
                address = json.loads(sched_file.read_text())["address"]
            except (OSError, ValueError, KeyError):  # not written yet, or half written
                time.sleep(0.05)
        assert address is not None, (tmp_path / "cluster.log").read_text()
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(_start([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--nworkers", "1",
                             "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60",
                             "--local-directory", str(tmp_path / "worker")], log))
        with Client(address, timeout=60) as client:
            client.wait_for_workers(1, timeout=60)
            worker_pids = set(client.run(os.getpid).values())
        assert os.getpid() not in worker_pids

        # the Python API: scheduler="tcp://..."
        dist = cp.run_campaign(SPEC, tmp_path / "external", scheduler=address, progress=False)
        pd.testing.assert_frame_equal(outcome(dist.samples), outcome(serial.samples), check_exact=True)  # to the last bit
        pd.testing.assert_frame_equal(plant_outcome(dist.plants), plant_outcome(serial.plants), check_exact=True)
        host = socket.gethostname()
        assert set(dist.samples["worker"]) | set(dist.plants["worker"]) <= {f"{host}:{pid}" for pid in worker_pids}  # ran on that worker
        assert len(stored_files(tmp_path / "external")) == SPEC.samples * (len(VARIANTS) + 1)
        run = json.loads((tmp_path / "external" / "runs.jsonl").read_text().splitlines()[-1])
        assert run["scheduler"] == address and run["tasks"] == SPEC.samples * (len(VARIANTS) + 1)

        # the command line: --scheduler (the cluster outlived the first campaign's client)
        out = tmp_path / "cli"
        argv = ["campaign", "dc-motor", "--samples", "3", "--seed", "7", "--variants", "passive,standard", "--duration", "1.0",
                "--scheduler", address, "--out", str(out), "--no-progress"]
        assert cli.main(argv) == 0
        assert "Proposition 1 (passive)" in capsys.readouterr().out
        samples, _ = cp.load_records(out)
        pd.testing.assert_frame_equal(outcome(samples), outcome(serial.samples), check_exact=True)
        assert all(p.poll() is None for p in procs)  # neither campaign stopped the cluster it was given
    finally:
        for proc in reversed(procs):
            _stop(proc)
        log.close()


def test_a_soft_state_bounds_variant_is_parsed_recorded_and_applied():
    """`--variant soft:soft=1e5` softens X for that variant only; its settings record the weights."""
    from passivempc.campaign import CampaignSpec, _controller, parse_variant

    v = parse_variant("soft:solver=sqp-ipm-rti,soft=1e5,soft_quadratic=2", "dc-motor")
    assert v.soft_state_bounds.linear == 1e5 and v.soft_state_bounds.quadratic == 2
    assert v.settings()["soft_state_bounds"]["linear"] == 1e5
    assert "soft_state_bounds" not in parse_variant("hard:solver=sqp-ipm-rti", "dc-motor").settings()
    with pytest.raises(pm.InvalidArgumentError, match="soft_quadratic needs soft"):
        parse_variant("x:soft_quadratic=1", "dc-motor")
    with pytest.raises(pm.InvalidArgumentError, match="linear"):
        parse_variant("x:soft=0", "dc-motor")
    spec = CampaignSpec("dc-motor", samples=1, variants=(v,))
    ocp, _, _ = _controller(spec, v)
    assert ocp.soft_state_bounds is v.soft_state_bounds


def test_a_campaign_with_the_helper_thread_in_every_worker_is_warned_about(tmp_path, monkeypatch):
    """StageIPM(threads=2) in a campaign's parallel workers: each helper takes another worker's core."""
    class Stop(Exception):
        pass

    def no_cluster(workers):
        raise Stop

    monkeypatch.setattr(cp, "_local_cluster", no_cluster)
    spec = cp.CampaignSpec("dc-motor", samples=1, seed=7, duration=1.0, passivity_samples=300, passivity_trajectories=2,
                           variants=(cp.Variant("threads", solver="sqp-ipm-rti-threads"), cp.Variant("one", solver="sqp-ipm-rti")))
    with pytest.warns(RuntimeWarning, match="variants threads solve with a helper thread"), pytest.raises(Stop):
        cp.run_campaign(spec, tmp_path / "c", workers=2, preflight=False, progress=False)
