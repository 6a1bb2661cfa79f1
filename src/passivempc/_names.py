"""Names of the solver strategies the command line and the benchmark offer (no heavy imports here)."""

SOLVER_NAMES = ("ipopt", "sqp-rti", "sqp-rti2", "sqp", "sqp-ipm-rti", "sqp-ipm-rti2", "sqp-ipm")
