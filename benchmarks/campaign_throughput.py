"""Campaign throughput: samples per minute with 1 and 2 local Dask workers, and where a sample's time goes.

    .venv/bin/python benchmarks/campaign_throughput.py --samples 6 --workers 1,2 --out campaign_throughput.json

Default scenario: the arm at N = 175, delta = 0.02 s, 24 s per run, IPOPT, the passive variant only.
For each worker count a fresh campaign runs into a temporary folder (the controllers' compiled code
is cached on disk, so only the first build of all compiles). Reported per worker count:

- ``rate_per_min``: samples per minute end to end (cluster start included), and
  ``steady_rate_per_min`` without the cluster start;
- the per-sample split: ``build`` (the worker's controller, once per worker), ``controller``
  (the solver's time), ``plant`` (the plant's CVODES integration and the loop around the solver),
  ``analysis`` (certificate and summary), ``write`` (the driver's Parquet file);
- ``overhead``: 1 - (time spent inside the tasks) / (workers x wall time after the cluster
  started): scheduling, transfer, idle workers at the end, and writing, as a share of the
  workers' time. The target is < 5 %; 2 workers should give >= 1.8x one.

Results depend on the machine's load: on a shared machine say so (``load_average`` is recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def run(workers: int, args) -> dict:
    from passivempc import campaign as cp

    spec = cp.CampaignSpec(
        args.example, samples=args.samples, seed=args.seed, variants=(cp.Variant("passive", solver=args.solver),),
        intervals=args.intervals, sampling_period=args.sampling_period, duration=args.duration,
    )
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="campaign-bench-") as tmp:
        t0 = time.perf_counter()
        res = cp.run_campaign(spec, Path(tmp) / "c", workers=workers, progress=not args.no_progress, report=False)
        elapsed = time.perf_counter() - t0
    s, p = res.samples, res.plants
    t = res.timings
    busy = float(s["wall_time_s"].sum() + p["wall_time_s"].sum())
    after_start = elapsed - t["cluster_start_s"] - t["preflight_s"]  # the driver's build of each controller, once
    n = len(s)
    split = {k: float(s[f"{k}_time_s"].sum() / n) for k in ("build", "controller", "plant", "analysis")}
    split["write"] = t["write_s"] / n
    split["passivity_check"] = float(p["wall_time_s"].sum() / n)
    return {
        "workers": workers, "samples": n, "elapsed_s": elapsed, "cluster_start_s": t["cluster_start_s"],
        "preflight_s": t["preflight_s"],
        "rate_per_min": 60 * n / elapsed, "steady_rate_per_min": 60 * n / after_start,
        "sample_wall_s": {"mean": float(s["wall_time_s"].mean()), "min": float(s["wall_time_s"].min()),
                          "max": float(s["wall_time_s"].max())},
        "split_per_sample_s": split,
        "overhead": 1 - busy / (workers * after_start),
        # CPU time / wall time inside the runs: below 1 when the worker had to wait for a core (shared machine)
        "cpu_share": float(s["cpu_time_s"].sum() / s["wall_time_s"].sum()),
        "statuses": s["status"].value_counts().to_dict(), "converged": int(s["converged"].sum()),
        "load_average_before": load_before, "load_average_after": os.getloadavg(),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--example", default="robot")
    ap.add_argument("--samples", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default %(default)s)")
    ap.add_argument("--solver", default="ipopt")
    ap.add_argument("--intervals", type=int, default=175)
    ap.add_argument("--sampling-period", type=float, default=0.02)
    ap.add_argument("--duration", type=float, default=24.0)
    ap.add_argument("--out", type=Path, default=Path("campaign_throughput.json"))
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    from passivempc._threads import limit_threads
    from passivempc.campaign import _versions

    limit_threads()
    rows = []
    for w in (int(x) for x in args.workers.split(",")):
        r = run(w, args)
        rows.append(r)
        sp = r["split_per_sample_s"]
        print(f"{w} worker(s): {r['samples']} samples in {r['elapsed_s']:.1f} s (cluster start {r['cluster_start_s']:.1f} s, driver's builds {r['preflight_s']:.1f} s): "
              f"{r['rate_per_min']:.2f} samples/min ({r['steady_rate_per_min']:.2f} after the start); per sample "
              f"{r['sample_wall_s']['mean']:.2f} s = build {sp['build']:.2f} + controller {sp['controller']:.2f} + plant "
              f"{sp['plant']:.2f} + analysis {sp['analysis']:.3f}; write {sp['write'] * 1e3:.1f} ms; overhead "
              f"{100 * r['overhead']:.1f} %; cpu share {r['cpu_share']:.2f}; load {r['load_average_before'][0]:.1f}",
              file=sys.stderr)
    out = {"settings": vars(args) | {"out": str(args.out)}, "runs": rows, "versions": _versions(), "cpus": os.cpu_count()}
    if len(rows) >= 2 and rows[0]["workers"] == 1:
        base = rows[0]
        out["speedup"] = {f"{r['workers']}": r["steady_rate_per_min"] / base["steady_rate_per_min"] for r in rows[1:]}
        # what the speedup would be had every worker had its own core: scaled by the CPU shares
        out["speedup_per_cpu_share"] = {f"{r['workers']}": out["speedup"][f"{r['workers']}"] * base["cpu_share"] / r["cpu_share"]
                                        for r in rows[1:]}
        print(f"speedup (after the cluster start): {out['speedup']}; scaled by the CPU shares: "
              f"{out['speedup_per_cpu_share']}", file=sys.stderr)
    args.out.write_text(json.dumps(out, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
