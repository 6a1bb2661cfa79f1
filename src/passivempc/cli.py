"""Command line: `passivempc robot` runs the paper's example and writes results and figures."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
from pathlib import Path

from ._errors import InvalidArgumentError
from ._threads import limit_threads
from .controller import CYCLE_MARGIN
from .registry import SOLVER_NAMES, solver_from_name

DEFAULT_DURATION = 25.0  # seconds: the real arm settles (error < 1e-2) at about 19.9 s (see README)


class Progress:
    """A live progress line on a terminal; a line every 5 % otherwise (logs)."""

    def __init__(self, stream=None, width: int = 30):
        self.stream, self.width = (sys.stderr if stream is None else stream), width
        self.tty = self.stream.isatty()
        self.start = time.perf_counter()
        self._last_pct = -1

    def __call__(self, k, K, t, step):
        frac = (k + 1) / K
        pct = int(100 * frac)
        sol = step.solution
        eta = (time.perf_counter() - self.start) / frac * (1 - frac)
        fb = " FALLBACK" if step.fallback else ""
        what = ("local feedback (no solve)          " if sol is None else
                f"solve {sol.solve_time * 1e3:7.1f} ms  {sol.iterations:3d} it  {sol.status.value}{fb}")
        line = f"[{'#' * int(self.width * frac):<{self.width}}] t={t:7.3f} s  step {k + 1}/{K}  {what}  eta {eta:5.0f} s"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if k + 1 == K else ""))
            self.stream.flush()
        elif pct // 5 != self._last_pct // 5 or k + 1 == K:
            self.stream.write(line + "\n")
            self.stream.flush()
        self._last_pct = pct


def _number_or_word(word: str, word_value, convert, valid, hint: str, *, also: tuple[str, ...] = ()):
    """An argparse type: `word` (giving `word_value`), one of the words `also` (giving themselves) or a
    number that `convert` reads and `valid` accepts."""

    def parse(text: str):
        if text == word:
            return word_value
        if text in also:
            return text
        try:
            value = convert(text)
        except ValueError:
            value = None
        if value is None or not valid(value):
            words = " or ".join(f"'{w}'" for w in (word, *also))
            raise argparse.ArgumentTypeError(f"{text!r}: give {hint} or {words}")
        return value

    return parse


_deadline = _number_or_word("period", "period", float, lambda v: math.isfinite(v) and v > 0, "a positive number of seconds (such as 0.01)",
                            also=("cycle",))
# what --deadline cycle leaves the step (argparse help: "%%" for a percent sign)
_CYCLE_HELP = f"cycle: the period minus the preparation and a {CYCLE_MARGIN * 100:g} %% margin"
_recover_after = _number_or_word("none", None, int, lambda v: v >= 1, "a whole number of failed steps >= 1")


def _soft_bounds(text: str):
    """An argparse type: LINEAR or LINEAR,QUADRATIC, the weights of SoftBounds (checked by it)."""
    from .sets import SoftBounds

    try:
        weights = [float(v) for v in text.split(",")]
        if len(weights) not in (1, 2):
            raise ValueError
        return SoftBounds(*weights)
    except (ValueError, InvalidArgumentError) as exc:
        detail = f" ({exc})" if isinstance(exc, InvalidArgumentError) else ""
        raise argparse.ArgumentTypeError(f"{text!r}: give LINEAR or LINEAR,QUADRATIC weights, such as 1e5 or 1e5,10{detail}") from None


def _add_soft_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--soft-state-bounds", type=_soft_bounds, default=None, metavar="LINEAR[,QUADRATIC]",
                   help="soften X by an exact penalty with these weights (default: hard X, as in the paper)")


def _add_run_options(p: argparse.ArgumentParser, *, duration=None, intervals=None, horizon=None, sampling_period=None,
                     beta=None, gamma=None, out=None):
    """Options shared by `robot` and `run`; a None default means "the example's own"."""
    p.add_argument("--deadline", type=_deadline, default=None, metavar="SECONDS|period|cycle",
                   help=f"a deadline per real-time step's feedback ({_CYCLE_HELP}; default: none, "
                        "so results do not depend on the machine's speed)")
    _add_soft_option(p)
    p.add_argument("--recover-after", type=_recover_after, default=1, metavar="N|none",
                   help="re-try cold after N consecutive failed solves (default %(default)s; none: only once the plan has run out)")
    p.add_argument("--duration", type=float, default=duration, metavar="SECONDS", help="simulated time (default %(default)s)")
    p.add_argument("--intervals", type=int, default=intervals, metavar="N", help="shooting intervals N over the horizon (default %(default)s)")
    p.add_argument("--horizon", type=float, default=horizon, metavar="SECONDS", help="prediction horizon T (default %(default)s)")
    p.add_argument("--sampling-period", type=float, default=sampling_period, metavar="SECONDS", help="delta, a whole number of intervals (default %(default)s)")
    p.add_argument("--plant", choices=["real", "nominal"], default="real", help="the simulated plant: mismatched or the model itself (default %(default)s)")
    p.add_argument("--solver", choices=list(SOLVER_NAMES), default="ipopt", help="NLP solver (default %(default)s)")
    p.add_argument("--z-update", choices=["measured", "predicted"], default="measured", help="how z is carried between solves (default %(default)s)")
    p.add_argument("--beta", type=float, default=beta, help="passivity bound beta (default %(default)s)")
    p.add_argument("--gamma", type=float, default=gamma, help="passivity weight gamma (default %(default)s)")
    kind = p.add_mutually_exclusive_group()
    kind.add_argument("--no-passivity", action="store_true", help="drop the passivity constraint (standard MPC)")
    kind.add_argument("--pointwise-passivity", type=float, default=None, metavar="RHO",
                   help="instead of the integral constraint, du'dy <= -RHO dy'dy at every node (for comparison)")
    p.add_argument("--tune-passivity", action="store_true",
                   help="choose beta by P0 (eq. 8): the smallest beta within --cost-tolerance of the best cost, for --gamma")
    p.add_argument("--cost-tolerance", type=float, default=0.01, help="relative cost allowed by --tune-passivity (default %(default)s)")
    p.add_argument("--tolerance", type=float, default=1e-2, help="max abs state error counted as converged (default %(default)s)")
    p.add_argument("--out", type=Path, default=out, metavar="DIR", help="output folder (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress output")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="passivempc", description="Passive nonlinear MPC (\"Model predictive control: a passive scheme\").")
    sub = parser.add_subparsers(dest="command", required=True)
    robot = sub.add_parser("robot", help="the paper's flexible-joint arm (section 5)")
    _add_run_options(robot, duration=DEFAULT_DURATION, intervals=1750, horizon=3.5, sampling_period=0.01,
                     beta=1000.0, gamma=0.01, out=Path("results/robot"))
    robot.add_argument("--terminal-set", action="store_true",
                       help="end in the PD terminal set of Remark 1 instead of x(T) = x_bar (its level and checks are reported)")
    robot.add_argument("--local-feedback", action="store_true",
                       help="with --terminal-set: switch to the PD law once the arm is in the set (else keep the MPC)")
    from .examples import EXAMPLES

    run = sub.add_parser("run", help="an example of the gallery against its mismatched plant",
                         description="; ".join(f"{k}: {v.description}" for k, v in EXAMPLES.items()))
    run.add_argument("example", choices=sorted(EXAMPLES))
    _add_run_options(run)
    bench = sub.add_parser("bench", help="the paper's closed loop for each solver side by side (timings, cost, constraints)")
    bench.add_argument("--solvers", default="ipopt,sqp-ipm-rti,sqp-ipm-rti2", help=f"comma-separated: {', '.join(SOLVER_NAMES)} (default %(default)s)")
    bench.add_argument("--steps", type=int, default=300, help="sampling instants per fast solver (default %(default)s)")
    bench.add_argument("--ipopt-steps", type=int, default=30, help="sampling instants for IPOPT (default %(default)s)")
    bench.add_argument("--intervals", type=int, default=1750, metavar="N", help="shooting intervals (default %(default)s)")
    bench.add_argument("--sampling-period", type=float, default=0.01, metavar="SECONDS", help="delta (default %(default)s)")
    bench.add_argument("--plant", choices=["real", "nominal"], default="real", help="the simulated arm (default %(default)s)")
    bench.add_argument("--scaling", action="store_true", help="per-step time for N in 175, 350, 875, 1750, 3500 at T = 3.5 s (delta 0.02 s)")
    bench.add_argument("--out", type=Path, default=Path("bench.json"), metavar="FILE", help="JSON output (default %(default)s)")
    bench.add_argument("--no-progress", action="store_true", help="no progress output")
    _add_soft_option(bench)
    bench.add_argument("--deadline", type=_deadline, default=None, metavar="SECONDS|period|cycle",
                       help=f"a deadline per real-time step's feedback ({_CYCLE_HELP}; default: none); "
                            "a stopped QP's plan is applied if it is feasible enough (truncated), else the shifted plan")
    from .campaign import add_parser as add_campaign_parser

    add_campaign_parser(sub)
    return parser


def passivity_from_args(args, default):
    """The passivity constraint the options ask for; `default` supplies beta/gamma not given."""
    from .ocp import Passivity, PointwisePassivity

    if args.no_passivity:
        return None
    if args.pointwise_passivity is not None:
        return PointwisePassivity(rho=args.pointwise_passivity)
    return Passivity(
        beta=default.beta if args.beta is None else args.beta,
        gamma=default.gamma if args.gamma is None else args.gamma,
    )


def tuned(ocp, x0, args):
    """P0 (an offline step, solved with IPOPT): the problem with beta chosen by
    `passivempc.tuning.tune_passivity`, and a report."""
    import dataclasses

    from .tuning import tune_passivity

    gamma = ocp.passivity.gamma if ocp.passivity.beta is not None else args.gamma
    t = tune_passivity(ocp, x0, cost_tolerance=args.cost_tolerance, gamma=gamma)
    report = {"beta": t.beta, "gamma": t.gamma, "cost": t.cost, "best_cost": t.best_cost,
              "relative_cost": t.relative_cost, "cost_tolerance": t.cost_tolerance,
              "unconstrained_max_z": t.unconstrained_max_z, "trials": t.trials}
    print(f"P0: beta = {t.beta:.6g} (gamma = {t.gamma}) costs {100 * t.relative_cost:.3f} % above the best {t.best_cost:.6g}", file=sys.stderr)
    return dataclasses.replace(ocp, passivity=t.passivity), report


def run_example(args):
    """Run `args.example` (or the arm for `robot`) as `args` say; write the files; return (summary, certificate)."""
    import numpy as np

    from .certificates import certify
    from .controller import PassiveMPC
    from .examples import EXAMPLES
    from .plots import save_figures, standard_figures
    from .report import summarize, write_csv, write_summary
    from .simulate import simulate

    threads = limit_threads()
    name = getattr(args, "example", "robot")
    ex = EXAMPLES[name]
    sizes = {"intervals": ex.intervals if args.intervals is None else args.intervals}
    if args.horizon is not None:
        sizes["horizon"] = args.horizon
    default = ex.problem(**sizes).passivity
    if default.beta is None:
        from .ocp import Passivity

        default = Passivity()
    ocp = ex.problem(**sizes, passivity=passivity_from_args(args, default))
    if args.soft_state_bounds is not None:
        import dataclasses

        ocp = dataclasses.replace(ocp, soft_state_bounds=args.soft_state_bounds)
    extra = {"example": name}
    if getattr(args, "terminal_set", False):
        import dataclasses

        from .models.robot import robot_terminal_set

        tset = robot_terminal_set(ocp.model)
        ocp = dataclasses.replace(ocp, terminal=tset)
        extra["terminal_set"] = dataclasses.asdict(tset.report)
        print(f"terminal set: {tset.report.message}", file=sys.stderr)
    plant = ex.plant() if args.plant == "real" else ocp.model
    delta = ex.sampling_period if args.sampling_period is None else args.sampling_period
    duration = ex.duration if args.duration is None else args.duration
    out = prepare_out_dir(Path(f"results/{name}") if args.out is None else Path(args.out))
    if not math.isfinite(args.tolerance) or args.tolerance <= 0:
        raise InvalidArgumentError(f"--tolerance {args.tolerance}: give a positive distance to the target, such as 0.01")
    args.sampling_period = delta
    x0 = np.array(ex.x0, dtype=float)
    solver = solver_from_name(args.solver)
    if args.tune_passivity:
        ocp, extra["passivity_tuning"] = tuned(ocp, x0, args)
    t0 = time.perf_counter()
    mpc = PassiveMPC(ocp, sampling_period=delta, solver=solver, z_update=args.z_update,
                     local_feedback=getattr(args, "local_feedback", False), deadline=args.deadline,
                     recover_after=args.recover_after)
    build = time.perf_counter() - t0
    from .bench import SpeedProbe

    # the machine's speed before and after the run (one StageIPM interior-point iteration; None without StageIPM)
    probe = SpeedProbe(mpc)
    speed_before = probe.measure()
    compiled = mpc.problem.compile_summary
    if not compiled["compiled"]:
        print(f"passivempc: warning: {compiled['message']}", file=sys.stderr)  # said once, before the run
    progress = None if args.no_progress else Progress()

    def after_step(k, K, t, step):
        if progress is not None:
            progress(k, K, t, step)
        check_interrupt()

    stopped = None
    try:
        with interrupt_between_steps() as check_interrupt:
            result = simulate(mpc, plant, x0, duration, progress=after_step)
    except BaseException as exc:
        result = getattr(exc, "partial_result", None)
        if result is None or result.steps == 0:
            raise
        stopped = exc
    speed = probe.reading(speed_before)
    certificate = certify(result, ocp, plant)
    summary = summarize(
        result, ocp, solver=solver, tolerance=args.tolerance, certificate=certificate,
        extra={**extra, "build_time_s": build, "threads": threads, "plant_kind": args.plant, "command": " ".join(sys.argv),
               "completed": result.completed, "stop_reason": result.stop_reason, "compile": compiled,
               "ipm_iteration_s": speed},
    )
    write_csv(result, out / "results.csv")
    write_summary(summary, out / "summary.json")
    if name == "robot":
        from .models.robot import paper_figures

        figures = paper_figures(result, ocp)
    else:
        figures = standard_figures(result, ocp)
    save_figures(figures, out)
    summary["_out"] = str(out)
    if stopped is not None:
        raise RunStopped(result.stop_reason, out) from stopped
    return summary, certificate


@contextlib.contextmanager
def interrupt_between_steps():
    """Ctrl-C during a run stops it at the end of the current step: yields a check that raises
    KeyboardInterrupt once SIGINT has arrived (call it between steps); a second Ctrl-C interrupts at once.

    Python's own handler raises KeyboardInterrupt wherever the signal lands. Inside a CasADi call (IPOPT
    polls for signals) the exception was either turned into a SystemError or lost, so a run ignored
    Ctrl-C or stopped with the wrong error; a flag read between steps cannot be lost."""
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # started ignoring it (nohup, a background job)
    if ignored or threading.current_thread() is not threading.main_thread():  # signals reach only the main thread
        yield lambda: None
        return
    received = []

    def on_sigint(signum, frame):
        received.append(signum)
        signal.signal(signal.SIGINT, previous)  # the next Ctrl-C interrupts at once

    def check():
        if received:
            raise KeyboardInterrupt("Ctrl-C: the run stopped after the step in progress")

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield check
    finally:
        signal.signal(signal.SIGINT, previous)


class RunStopped(Exception):
    """A run that stopped early after its partial results were written."""

    def __init__(self, reason: str, out: Path):
        super().__init__(reason)
        self.out = out


def prepare_out_dir(out: Path) -> Path:
    """Create the output folder before anything runs, so that a bad path costs no simulation."""
    if out.exists() and not out.is_dir():
        raise InvalidArgumentError(f"--out {out}: a file of that name exists; name a folder (it is created if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".passivempc-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InvalidArgumentError(f"--out {out}: cannot write there ({exc.strerror}); name a writable folder") from None
    return out


def print_summary(summary: dict, out: Path, certificate=None, stream=None) -> None:
    stream = sys.stdout if stream is None else stream
    st = summary["solve_time_s"]
    zb = summary["max_z_over_beta"]
    lines = [
        f"converged            {summary['converged']} (final error {summary['final_error']:.3g}, tolerance {summary['tolerance']})",
        f"settle time          {summary['settle_time_s']} s",
        f"first cost V(x0, 0)  {summary['first_cost']:.6g}",
        f"applied cost         {summary['applied_cost']:.6g}",
        f"max z/beta           {'n/a' if zb is None else f'{zb:.6f}'}",
        f"max violation        state {summary['max_state_violation']:.3g}, input {summary['max_input_violation']:.3g}",
        f"first solve          {summary['first_solve_time_s']:.3f} s, {summary['first_solve_iterations']} iterations",
        f"solve time           median {st['median'] * 1e3:.1f} ms, p95 {st['p95'] * 1e3:.1f} ms, max {st['max'] * 1e3:.1f} ms",
    ]
    lat = summary.get("latency_s") or {}
    if lat.get("median") is not None:
        lines.append(f"step latency         median {lat['median'] * 1e3:.1f} ms, p99 {lat['p99'] * 1e3:.1f} ms, max {lat['max'] * 1e3:.1f} ms "
                     "(measurement to inputs)")
    cyc, over = summary.get("cycle_time_s") or {}, summary.get("cycles_over_period")
    if cyc.get("median") is not None and over is not None:
        lines.append(f"cycle                median {cyc['median'] * 1e3:.1f} ms, max {cyc['max'] * 1e3:.1f} ms, {over} of "
                     f"{summary['steps'] - 1} over the sampling period (a step and the preparation after it)")
    from .bench import SpeedProbe

    speed = SpeedProbe.describe(summary.get("ipm_iteration_s"))
    if speed:
        lines.append(f"machine speed        {speed}")
    cpu = (summary.get("versions") or {}).get("cpu")
    if cpu:
        lines.append(f"machine              {cpu}")
    lines += [
        f"steps                {summary['steps']} ({summary['failed_solves']} failed solves, {summary['deadline_steps']} "
        f"stopped by the deadline, {summary.get('truncated_steps', 0)} truncated by it, {summary['fallbacks']} fallbacks)",
        f"written to           {out}/ (results.csv, summary.json, figures as PNG)",
    ]
    if certificate is not None:
        lines += ["", "certificate", *("  " + line for line in certificate.lines())]
    stream.write("\n".join(lines) + "\n")


def _interrupted(exc: BaseException | None) -> bool:
    """Whether exc is a Ctrl-C, or an error it caused: a SIGINT that lands inside a C extension's call
    (CasADi's DM conversion) surfaces as a SystemError chained to the KeyboardInterrupt."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def main(argv: list[str] | None = None) -> int:
    limit_threads()
    args = build_parser().parse_args(argv)
    from ._errors import PassiveMPCError

    try:
        if args.command == "bench":
            from .bench import main as bench_main

            return bench_main(args)
        if args.command == "campaign":
            from .campaign import main_from_args

            return main_from_args(args)
        if args.command in ("robot", "run"):
            summary, certificate = run_example(args)
    except PassiveMPCError as exc:
        print(f"passivempc: error: {exc}", file=sys.stderr)
        return 2
    except RunStopped as exc:
        print(f"passivempc: run {exc}; partial results written to {exc.out}/ (summary.json has \"completed\": false)",
              file=sys.stderr)
        return 130 if _interrupted(exc.__cause__) else 1
    print_summary(summary, Path(summary.pop("_out")), certificate)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
