/* passivempc's stage-structured interior-point QP solver: the public interface.
 *
 * A primal-dual (Mehrotra predictor-corrector; with settings->centred_first a call's first iteration
 * a centred Newton step) interior point for the QP of one SQP iteration on
 * a multiple-shooting NLP, over v = [s_0, u_0, s_1, u_1, ..., s_{N-1}, u_{N-1}, s_N]
 * (s_k in R^nx, u_k in R^nu, nv = N (nx + nu) + nx variables):
 *
 *   min  sum_k 1/2 [s_k; u_k]' H_k [s_k; u_k] + g_k'[s_k; u_k] + 1/2 s_N' H_N s_N + g_N' s_N
 *   s.t. s_{k+1} = A_k s_k + B_k u_k + c_k          (k = 0..N-1)
 *        s_0 = d0                                   (fixed; its bounds are not used)
 *        s_N[eidx[j]] = e[j]                        (j = 0..ne-1; their bounds are not used)
 *        lb <= v <= ub                              (entries with |bound| >= infinity are absent)
 *
 * Soft bounds: an entry i with soft_linear[i] > 0 has lb[i] - sl <= v[i] <= ub[i] + su instead, with
 * slacks sl, su >= 0 costing soft_linear[i] (sl + su) + 1/2 soft_quadratic[i] (sl^2 + su^2); the
 * slacks are eliminated inside the solver (pass NULL for both arrays: every bound is hard).
 *
 * The sizes nx, nu and ne are fixed when the library is compiled (-DNX, -DNU, -DNE);
 * pmpc_ipm_dims reports them, and a caller must check them against its problem before the first
 * solve. N is a run-time size. All matrices are column-major, stacked stage after stage:
 *
 *   H    N (nx+nu)^2 + nx^2   H_0 .. H_{N-1} ((nx+nu) x (nx+nu)), then H_N (nx x nx)
 *   g    nv                   A  N nx^2      B  N nx nu     c  N nx
 *   lb   nv                   ub nv          d0 nx          eidx, e  ne
 *   soft_linear, soft_quadratic   nv each, or both NULL
 *   v    nv (out: the solution)
 *   lam  2 nv (in: the warm start, lower- then upper-bound multipliers, floored at
 *        settings->multiplier_min; out: the multipliers of the solution)
 *   pi   N nx (out: the multipliers of the dynamics)       nu  ne (out: of the terminal equality)
 *   work pmpc_ipm_work_size(N) doubles, owned by the caller (no allocation inside)
 *
 * The solver is reentrant: all state lives in the arguments (but the one helper thread per process
 * of settings->threads = 2, which serves one call at a time: a call that finds it taken sweeps both
 * halves of its horizon itself, to the same results).
 */
#ifndef PMPC_STAGE_IPM_H
#define PMPC_STAGE_IPM_H

#ifdef __cplusplus
extern "C" {
#endif

/* The outcome of pmpc_ipm_solve (also its return value). */
typedef enum pmpc_ipm_status {
    PMPC_IPM_CONVERGED = 0,             /* residuals <= tol, complementarity and stationarity <= optimality_tol */
    PMPC_IPM_MAX_ITER = 1,              /* max_iter iterations without convergence */
    PMPC_IPM_FACTORIZATION_FAILED = 2,  /* a Riccati stage's Fuu is not positive definite (Hessian not convex) */
    PMPC_IPM_TERMINAL_UNREACHABLE = 3,  /* the terminal Schur complement is not positive definite */
    PMPC_IPM_NOT_FINITE = 4,            /* NaN or infinity in the iterate (or in the data) */
    PMPC_IPM_INFEASIBLE = 5,            /* complementarity grows by divergence_factor while the residuals stay */
    PMPC_IPM_STALLED = 6,               /* stall_iterations primal steps below stall_step in a row, residuals above tol */
    PMPC_IPM_TIME_LIMIT = 7,            /* stopped before an iteration that would end after time_limit, or gave
                                           up one still running when it passed (info->abandoned_at) */
    PMPC_IPM_NOT_PREPARED = 8           /* pmpc_ipm_feedback without a preparation of this work array */
} pmpc_ipm_status;

/* Settings: fill with pmpc_ipm_default_settings, then change fields. */
typedef struct pmpc_ipm_settings {
    double tol;                    /* equality and bound residuals (absolute, max norm) */
    double optimality_tol;         /* complementarity (mean t lambda); stationarity relative to max(1, max |g|) */
    int max_iter;                  /* interior-point iterations */
    double slack_min;              /* floor of the starting slacks, relative to the box width (see below) */
    double multiplier_min;         /* floor of the starting bound multipliers */
    int verbose;                   /* nonzero: one line per iteration on stderr */
    int split_steps;               /* nonzero: separate primal and dual step lengths */
    double infinity;               /* bounds with value >= infinity (or <= -infinity) are absent */
    double divergence_factor;      /* INFEASIBLE when mu > divergence_factor * max(mu_0, mu_start_min) */
    double stall_step;             /* a primal step length below this counts towards STALLED */
    int stall_iterations;          /* so many such steps in a row: STALLED */
    double boundary_fraction_min;  /* fraction to the boundary: max(boundary_fraction_min, 1 - mu) */
    double slack_width_min;        /* the box width scaling slack_min is clamped to */
    double slack_width_max;        /*   [slack_width_min, slack_width_max] (one-sided bounds: width 1) */
    double centering_exponent;     /* sigma = min(centering_max, (mu_aff / mu)^centering_exponent) */
    double centering_max;
    double mu_target_fraction;     /* the centring target is at least min(mu, mu_target_fraction * optimality_tol) */
    double mu_start_min;           /* the reference for divergence: max(mu_0, mu_start_min) */
    double time_limit;             /* seconds for the solve, 0: none; before each iteration the solver stops if the
                                      time so far plus the mean iteration time would pass it, and an iteration
                                      still running when it passes is given up, the iterate left as before it
                                      (the sweeps read the clock every 64 stages; not the first iteration of a
                                      solve or feedback, which takes d0 in; CLOCK_MONOTONIC) */
    int ahead_iterations;          /* pmpc_ipm_prepare only: iterations at the predicted state d0 = 0 before the
                                      factorisation it leaves for the feedback (0, the default: none) */
    int threads;                   /* 1 (the default), or 2: each sweep is split at m = 0.44 N, a helper thread
                                      takes the stages before m (the results equal one thread's to the
                                      tolerances, not to the bit; pmpc_ipm_max_threads: 1 where the library
                                      has no helper); a preparation and its feedback must agree on it */
    int centred_first;             /* nonzero: the first iteration of a solve, of a preparation's iterations ahead
                                      and of a feedback is a centred Newton step (one backward and one forward
                                      sweep towards the centring target max(0.1 mu, min(mu, mu_target_fraction *
                                      optimality_tol)), no affine predictor, no corrector); not with soft
                                      bounds. A feedback follows its preparation's choice (0, the default:
                                      Mehrotra's predictor-corrector in every iteration) */
    double prepare_limit;          /* pmpc_ipm_prepare only: seconds from the call's start by which it ends (0, the
                                      default: none). The factorisation it leaves for the feedback is not begun
                                      where the clock has passed it, and is given up where the clock passes it
                                      (read every 64 stages); the feedback then does that factorisation
                                      itself, its first iteration a whole one as in pmpc_ipm_solve (the result the
                                      same to the bit). The set-up, and iterations ahead within time_limit, are
                                      not bounded by it */
} pmpc_ipm_settings;

/* What the solve did. */
typedef struct pmpc_ipm_info {
    int iterations;        /* interior-point iterations taken */
    int status;            /* a pmpc_ipm_status */
    double mu;             /* final complementarity (mean t lambda) */
    double stationarity;   /* final max |H v + g - ll + lu + C' pi| over the free variables; -1 if not evaluated */
    double residual;       /* final max residual of the equalities and bounds */
    double gradient_scale; /* max(1, max |g|) over the free variables: stationarity is relative to it */
    long constraints;      /* the number of bounds present */
    double initial_residual; /* the max residual of the equalities and bounds at the start (the zero step) */
    double last_iteration_end; /* seconds from the call's start to the end of its last iteration (0: none taken);
                                  what the call spent after it (convergence check, costates) is the rest */
    double abandoned_at;   /* seconds from the call's start at which an iteration still running when the
                              time limit passed was given up (0: none); its start's iterate is the result */
    int factorisation_left; /* pmpc_ipm_prepare: 1 where settings->prepare_limit left the factorisation to the
                               feedback (not begun, or given up), else 0; 0 for the other calls */
} pmpc_ipm_info;

/* The sizes the library was compiled for. */
void pmpc_ipm_dims(int *nx, int *nu, int *ne);

/* The largest settings->threads this library uses (2 with POSIX threads, else 1). */
int pmpc_ipm_max_threads(void);

/* A loop of n independent items on both threads: fn(ctx, part, lo, hi) is called for chunks [lo, hi) of
 * grain items (the last may be shorter) until every item is done, by the helper thread with part = 0,
 * taking chunks from the front, and by the caller with part = 1, from the back. fn must not depend on
 * which part does a chunk, nor on their order, except through per-part work (such as a buffer per
 * part) of its own. Where the helper is taken (another thread's solve) or there is none, the caller
 * does every chunk; a helper that has not begun when the caller has taken the last chunk is not
 * waited for. Returns 1 if the helper was free (it may have found every chunk taken), else 0. The
 * SQP's linearisation and its step after a QP run on both threads this way with
 * StageIPM(threads=2). */
typedef void (*pmpc_ipm_chunk_fn)(void *ctx, int part, long lo, long hi);
int pmpc_ipm_run_chunks(pmpc_ipm_chunk_fn fn, void *ctx, long n, long grain);

/* sizeof(pmpc_ipm_settings) and sizeof(pmpc_ipm_info): a binding checks its mirror of the structs. */
void pmpc_ipm_struct_sizes(long *settings_bytes, long *info_bytes);

/* The defaults (the values the library used before they became settings). */
void pmpc_ipm_default_settings(pmpc_ipm_settings *settings);

/* The number of doubles of the work array for N intervals. */
long pmpc_ipm_work_size(long N);

/* Solve the QP (see above for the arrays and their sizes); settings must not be NULL, info may be.
 * Returns the pmpc_ipm_status, also stored in info->status. */
int pmpc_ipm_solve(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                   const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
                   const double *d0, const int *eidx, const double *e,
                   double *v, double *lam, double *pi, double *nu,
                   const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work);

/* The same solve in two calls, for a real-time step whose QP data are known before its initial
 * state d0 (the measurement). pmpc_ipm_prepare does the set-up and the first interior-point
 * iteration's Riccati factorisation, with everything of the iteration that does not depend on d0
 * (d0 is not read but by iterations ahead; NULL: zeros); it returns 0, or the status the solve will have (a factorisation
 * failure, or NOT_FINITE). pmpc_ipm_feedback then takes d0 and finishes the solve; its result is
 * identical to pmpc_ipm_solve's. Between the two calls nothing may change: the same data, v, lam,
 * settings (time_limit and ahead_iterations aside) and work array; each preparation serves one
 * feedback (NOT_PREPARED otherwise).
 * With settings->ahead_iterations = m > 0 the preparation first takes up to m interior-point
 * iterations on the QP at the predicted state d0 (given; NULL: zeros), stopping early once complementarity and the
 * residuals are below the tolerances or before an iteration and the factorisation would pass
 * time_limit (the first iteration priced at the mean of the last time-limited call's iterations on
 * this work array, a preparation's or a feedback's, and at least what an iteration given up by the
 * last preparation had run), then factorises at that iterate; info->iterations counts them. The feedback then
 * starts from it, so that after the measurement only the work that d0 changes is left: its result
 * solves the same QP to the same tolerances, not to the bit like a one-call solve. A preparation
 * that fails on the way (NOT_FINITE, INFEASIBLE, STALLED, a factorisation) returns that status,
 * which its feedback reports. */
int pmpc_ipm_prepare(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                     const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
                     const double *d0, const int *eidx, const double *e,
                     double *v, double *lam, double *pi, double *nu,
                     const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work);
int pmpc_ipm_feedback(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                      const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
                      const double *d0, const int *eidx, const double *e,
                      double *v, double *lam, double *pi, double *nu,
                      const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work);

#ifdef __cplusplus
}
#endif

#endif /* PMPC_STAGE_IPM_H */
