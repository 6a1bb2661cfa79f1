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
    head, _, short, long_ = format_scaling(rows).splitlines()
    assert _column_ends(short)[2:] == _column_ends(long_)[2:]
    assert _column_ends(short)[-1] == _column_ends(head)[-1]
