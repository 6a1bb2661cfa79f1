/* A primal-dual interior-point method for the stage-structured QP of one SQP iteration.
 *
 * Variables (the layout of passivempc's multiple-shooting vector w):
 *   v = [s_0, u_0, s_1, u_1, ..., s_{N-1}, u_{N-1}, s_N],  s_k in R^NX, u_k in R^NU.
 * Problem:
 *   min  sum_k 1/2 [s_k; u_k]' H_k [s_k; u_k] + g_k'[s_k; u_k] + 1/2 s_N' H_N s_N + g_N' s_N
 *   s.t. s_{k+1} = A_k s_k + B_k u_k + c_k          (k = 0..N-1)
 *        s_0 = d0                                   (fixed; its bounds are not used)
 *        s_N[eidx[j]] = e[j]                        (j = 0..NE-1; their bounds are not used)
 *        lb <= v <= ub                              (entries with |bound| >= 1e20 are absent;
 *                                                    lb = ub fixes the entry)
 * where an entry with soft_linear[i] > 0 has soft bounds instead: lb - sl <= v <= ub + su with slacks
 * sl, su >= 0 that cost soft_linear[i] (sl + su) + 1/2 soft_quadratic[i] (sl^2 + su^2).
 *
 * Soft bounds add no stage variables: a slack's Newton row involves only its own bound, so the
 * slack step is eliminated entry by entry (sl = (c - D dt) / F with F = zq + D_t + D_s, as HPIPM
 * does), which leaves the bound's barrier term D_t (1 - D_t / F) on the diagonal of the Riccati
 * sweep and a correction of its right-hand side; the cost per iteration hardly changes.
 *
 * Every interior-point iteration solves one Newton system with a Riccati recursion over the
 * stages; the terminal equality is handled by its multiplier nu: the solution is affine in nu
 * and the NE x NE Schur complement S = E dx_N/dnu = -sum_k G_k' Fuu_k^{-1} G_k (G_k = B_k' Pi_{k+1},
 * Pi_k = (A_k + B_k K_k)' Pi_{k+1}, Pi_N = E') is accumulated in the same backward sweep.
 * Mehrotra's predictor-corrector reuses the factorisation for both right-hand sides. With
 * settings->centred_first a call's first iteration is instead a centred Newton step: its target
 * enters the factorisation sweep's right-hand side, so the step is that sweep's backward
 * substitution and one forward sweep (no affine step, no corrector; the real-time QPs after one
 * that took a single iteration, where it is 0.79-0.82 of a feedback's time, BENCHMARKS.md "A
 * centred first step after one-iteration QPs"). With
 * settings->threads = 2 every sweep is split at m = 0.44 N and a helper thread takes the stages
 * before m ("The horizon split" below).
 *
 * A real-time step may split one solve in two calls (pmpc_ipm_prepare, pmpc_ipm_feedback): s_0 = d0
 * has no bounds and enters the first iteration only through stage 0's right-hand side (its share of
 * H_0 v and the first interval's residual), so the set-up and the first factorisation sweep but its
 * last backward-substitution stage are done before the measurement; the feedback finishes the
 * solve with the same instructions as a one-call solve (the result is identical to the bit).
 *
 * NX, NU and NE are compile-time constants (-D flags) so that the small dense loops unroll.
 * Matrices are column-major (as CasADi stores them); Pi_k and G_k are stored transposed (NE x NX,
 * NE x NU), so that their products, like all the sweeps' small products (mac), run down contiguous
 * columns on 4-wide vectors (8-wide first where the compiler targets AVX-512; GCC/Clang vector
 * extensions, plain loops with other compilers). Each stage of a backward or forward sweep
 * prefetches the next stage's lines. Both are measured in BENCHMARKS.md ("A cheaper iteration"). The caller owns all memory: the work
 * array has pmpc_ipm_work_size(N) doubles. The interface (settings, info, status) is in
 * _stage_ipm.h.
 */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "_stage_ipm.h"

#if !defined(NX) || !defined(NU) || !defined(NE)
#error "compile with -DNX=<states incl. z> -DNU=<inputs> -DNE=<fixed terminal states>"
#endif
#if NX < 1 || NU < 1 || NE < 0 || NE > NX
#error "need NX >= 1, NU >= 1 and 0 <= NE <= NX"
#endif
#define NS (NX + NU)
#if defined(__GNUC__)
#define PMPC_INLINE inline __attribute__((always_inline))
#define PMPC_NOINLINE __attribute__((noinline))
#else
#define PMPC_INLINE inline
#define PMPC_NOINLINE
#endif

/* max/min without libm calls (fmax/fmin are not inlined without -ffast-math); NaN propagates from b */
static inline double dmax(double a, double b) { return a > b ? a : b; }
static inline double dmin(double a, double b) { return a < b ? a : b; }

/* column-major element (i, j) of a matrix with ld rows */
#define EL(M, i, j, ld) ((M)[(i) + (j) * (ld)])

static long nv_of(long N) { return N * NS + NX; }

/* A sweep that finds the clock past the time limit gives up its iteration (see ipm): ABANDONED, an
 * internal code (never a status). It reads the clock every ABANDON_STRIDE stages (about 30 ns a
 * read, against some 20-40 us of work between them on the arm at N = 1750), only under a limit. */
#define ABANDONED (-1)
#define ABANDON_STRIDE 64

/* seconds on the monotonic clock */
static double monotonic_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* the solver's clock (time limits, the times it reports) */
#ifndef PMPC_TEST_CLOCK
static double now_s(void) { return monotonic_s(); }
#define TEST_CLOCK_START()
#else
/* For tests only (-DPMPC_TEST_CLOCK=R): a clock counting its own readings since the call began,
 * exp(n / R) - 1 at the n-th, so that each iteration takes many times the time of those before it
 * and a time limit falls at a reproducible point of a sweep. Not reentrant. */
static long test_clock_reads;
static double now_s(void) { return expm1((double)test_clock_reads++ / (double)(PMPC_TEST_CLOCK)); }
#define TEST_CLOCK_START() (test_clock_reads = 0)
#endif

/* whether a sweep at stage k gives up its iteration: every ABANDON_STRIDE stages, the clock against
 * the limit (out of line and cold, so that the sweeps' own code stays as it was) */
#if defined(__GNUC__)
static __attribute__((noinline, cold)) int clock_past(double at) { return now_s() > at; }
#define ABANDON(k, at) (((k) & (ABANDON_STRIDE - 1)) == 0 && (at) < INFINITY && __builtin_expect(clock_past(at), 0))
#else
static int clock_past(double at) { return now_s() > at; }
#define ABANDON(k, at) (((k) & (ABANDON_STRIDE - 1)) == 0 && (at) < INFINITY && clock_past(at))
#endif

void pmpc_ipm_dims(int *nx, int *nu, int *ne)
{
    if (nx) *nx = NX;
    if (nu) *nu = NU;
    if (ne) *ne = NE;
}

void pmpc_ipm_struct_sizes(long *settings_bytes, long *info_bytes)
{
    if (settings_bytes) *settings_bytes = (long)sizeof(pmpc_ipm_settings);
    if (info_bytes) *info_bytes = (long)sizeof(pmpc_ipm_info);
}

void pmpc_ipm_default_settings(pmpc_ipm_settings *st)
{
    st->tol = 1e-8;
    st->optimality_tol = 1e-8;
    st->max_iter = 100;
    st->slack_min = 1e-2;
    st->multiplier_min = 1e-2;
    st->verbose = 0;
    st->split_steps = 1;
    st->infinity = 1e20;
    /* measured on the arm's infeasible QPs, which otherwise take 20-30 iterations */
    st->divergence_factor = 1e12;
    st->stall_step = 1e-3;
    st->stall_iterations = 5;
    /* 0.9 rather than 0.99 while mu > 0.01: over 47 real-time QPs of the arm's closed loop 294
     * iterations (the longest 9) against 305 before and 311 (the longest 14) with the centring
     * change alone */
    st->boundary_fraction_min = 0.9;
    st->slack_width_min = 1e-6;
    st->slack_width_max = 1e3;
    st->centering_exponent = 3.0;
    st->centering_max = 1.0;
    /* do not drive complementarity far below the tolerance: the barrier Hessian would blow up */
    st->mu_target_fraction = 0.1;
    st->mu_start_min = 1.0;
    st->time_limit = 0.0;
    st->ahead_iterations = 0;
    st->threads = 1;
    st->centred_first = 0;
    st->prepare_limit = 0.0;
}

/* per-stage storage of the factorisation */
#define SZ_P (NX * NX)
#define SZ_K (NU * NX)
#define SZ_L (NU * NU)
#define SZ_G (NU * NE)
#define SZ_PI (NX * NE)

/* What pmpc_ipm_prepare leaves at the end of the work array for pmpc_ipm_feedback: the set-up and
 * the first iteration's factorisation, none of which depends on d0 (s_0 has no bounds, and its
 * value enters the first iteration only through stage 0's right-hand side: see first_back). */
typedef struct {
    long magic, N;
    int status;              /* the factorisation's: 0, 2, 3, or 4 (data not finite: not factorised) */
    int fixed, soft;
    long ncon;
    double tlsum, gscale;
    double res_rest;         /* the max residual without the first interval's dynamics */
    double seconds;          /* the factorisation's time (for the feedback's time-limit estimate; 0: left to it) */
    double fact_seconds;     /* the last preparation's factorisation time, the next one's estimate: kept where a
                                preparation left it to the feedback, the time it ran where it was given up */
    int factored;            /* 1: the factorisation is done; 0: settings->prepare_limit left it to the feedback */
    double res_start_rest;   /* the max residual of the zero step without the first interval's dynamics */
    int ahead;               /* the iterations taken at the predicted state d0 = 0 (settings->ahead_iterations) */
    double csmu;             /* the centring target of the factorisation's right-hand side (0: Mehrotra's step) */
    double iteration_seconds; /* the mean time of an iteration: of the last call with a time limit that took one, a
                                 preparation's iterations ahead or a feedback's or solve's (0: none yet) */
    double et[NE > 0 ? NE : 1], esn[NE > 0 ? NE : 1];
    long split_m;            /* the horizon split's (0: none) */
    double esnl[NX];         /* its lower half's s_m^0 */
} prep_t;
#define PREP_MAGIC 0x70726570L
enum { PHASE_SOLVE = 0, PHASE_PREPARE = 1, PHASE_FEEDBACK = 2 };

static long split_work(long N);

long pmpc_ipm_work_size(long N)
{
    long nv = nv_of(N);
    /* P, Pi for k = 1..N; K, L, G for k = 0..N-1; ten per-variable arrays, six per soft bound (2 nv each),
     * three per-state, the bound mask (one byte per variable) */
    return (N + 1) * (SZ_P + SZ_PI) + N * (SZ_K + SZ_L + SZ_G) + 10 * nv + 12 * nv + 3 * (N + 1) * NX + nv / 8 + 1 + NE * NE + 64 + split_work(N) + (long)(sizeof(prep_t) / sizeof(double)) + 1;
}

/* in-place lower Cholesky of an n x n column-major matrix; 0 on success */
static PMPC_INLINE int chol(double *M, int n)
{
    for (int j = 0; j < n; ++j) {
        double d = EL(M, j, j, n);
        for (int k = 0; k < j; ++k) d -= EL(M, j, k, n) * EL(M, j, k, n);
        if (!(d > 0.0)) return 1;
        d = sqrt(d);
        EL(M, j, j, n) = d;
        for (int i = j + 1; i < n; ++i) {
            double s = EL(M, i, j, n);
            for (int k = 0; k < j; ++k) s -= EL(M, i, k, n) * EL(M, j, k, n);
            EL(M, i, j, n) = s / d;
        }
        for (int i = 0; i < j; ++i) EL(M, i, j, n) = 0.0;
    }
    return 0;
}

/* solve (L L') X = X in place for ncol right-hand sides (columns of length n) */
static void chol_solve(const double *L, int n, double *X, int ncol)
{
    for (int c = 0; c < ncol; ++c) {
        double *x = X + c * n;
        for (int i = 0; i < n; ++i) {
            double s = x[i];
            for (int k = 0; k < i; ++k) s -= EL(L, i, k, n) * x[k];
            x[i] = s / EL(L, i, i, n);
        }
        for (int i = n - 1; i >= 0; --i) {
            double s = x[i];
            for (int k = i + 1; k < n; ++k) s -= EL(L, k, i, n) * x[k];
            x[i] = s / EL(L, i, i, n);
        }
    }
}

/* The inverse of the lower Cholesky factor of an SPD n x n matrix, in place; 0 on success. With it,
 * the per-stage solves with Fuu are multiplications (a division per entry cost about an eighth of
 * an interior-point iteration at NU = 2). */
static PMPC_INLINE int chol_inv(double *M, int n)
{
    if (chol(M, n)) return 1;
    for (int j = 0; j < n; ++j) {
        EL(M, j, j, n) = 1.0 / EL(M, j, j, n);
        for (int i = j + 1; i < n; ++i) {
            double t = 0.0;
            for (int k = j; k < i; ++k) t += EL(M, i, k, n) * EL(M, k, j, n);
            EL(M, i, j, n) = -t / EL(M, i, i, n);
        }
    }
    return 0;
}

/* X = (Li' Li) X in place for ncol columns of length NU: Li is the inverse Cholesky factor of Fuu */
static PMPC_INLINE void fuu_solve(const double *Li, double *X, int ncol)
{
    for (int c = 0; c < ncol; ++c) {
        double *x = X + c * NU;
        for (int i = NU - 1; i >= 0; --i) {
            double t = 0.0;
            for (int k = 0; k <= i; ++k) t += EL(Li, i, k, NU) * x[k];
            x[i] = t;
        }
        for (int i = 0; i < NU; ++i) {
            double t = 0.0;
            for (int k = i; k < NU; ++k) t += EL(Li, k, i, NU) * x[k];
            x[i] = t;
        }
    }
}

typedef struct {
    long N;
    /* factorisation (L: the inverse Cholesky factor of Fuu); Pi and G are stored transposed, NE x NX and
     * NE x NU, so that their products run over NE-long contiguous columns */
    double *P, *Pi, *K, *L, *G;
    double *S;                   /* NE x NE, Cholesky of -S */
} fact_t;

/* the interior-point iterate and its per-variable arrays */
typedef struct {
    const unsigned char *bm;        /* bit 0: the lower bound exists, bit 1: the upper one; bits 2, 3: they are soft */
    double *v, *tl, *tu, *ll, *lu;  /* primal, slacks, multipliers */
    double *rl, *ru;                /* bound residuals (times the scale factor rs) */
    double *itl, *itu;              /* 1 / slack, per iteration */
    double *al, *au;                /* affine products dt dlambda, for the corrector */
    double *q;                      /* right-hand side of the reduced Newton system */
    double *dv;                     /* the step */
    /* soft bounds, 2 nv entries each (lower bounds at i, upper at nv + i; used where bit 2 or 3 is set):
     * slack sg >= 0, its multiplier sm, 1 / sg, the affine product dsg dsm, 1 / F, and cz = -(zq sg + zl) */
    long nv;
    const double *zl, *zq;          /* weights per variable (linear, quadratic) */
    double *sg, *sm, *isg, *sa, *ifs, *cz;
    /* a centred step (settings->centred_first): its target csmu > 0 enters the factorisation's
     * right-hand side and the step is that sweep's alone, without affine products (0: none) */
    double csmu;
} iter_t;

/* A soft bound's share of the predictor (bound j = i or nv + i with barrier term r = lambda / t):
 * the eliminated slack's terms; adds the diagonal entry to *d and the right-hand side (times sign:
 * +1 lower, -1 upper; rres = rs times the bound residual) to *t. */
static PMPC_INLINE void soft_prep(iter_t *s, long i, long j, double r, double rres, double sign, double *d, double *t)
{
    const double isg = 1.0 / s->sg[j], fs = s->zq[i] + r + s->sm[j] * isg, ifs = 1.0 / fs, rho = r * ifs;
    s->isg[j] = isg;
    s->ifs[j] = ifs;
    s->cz[j] = -(s->zq[i] * s->sg[j] + s->zl[i]);
    *d += r * (1.0 - rho);
    *t += sign * ((1.0 - rho) * r * rres + rho * s->cz[j]);
}

/* The slack step of a soft bound from the step dt0 = (+-dv + rs residual) of its bound without the
 * slack: dsg = (cz + a_t + a_s - r dt0) / F, with the corrector's targets a_t = (smu - al) / t and
 * a_s = (smu - sa) / sg (zero for the predictor). */
static PMPC_INLINE double soft_step(const iter_t *s, long j, double r, double dt0, double at, double as)
{
    return s->ifs[j] * (s->cz[j] + at + as - r * dt0);
}

/* out(:, j) += M(:, l) X(l, j) for j < cols, l < inner: a small product written column by column,
 * so that the inner loop runs over a contiguous column with independent accumulators (a dot-product
 * loop is one chain of dependent multiply-adds). out has ld rows; the three must not overlap
 * (restrict, and inlined so the sizes are constants: without both it ran 15 % slower). Each entry
 * sums its l terms in order, in a register: a column's chunks of four rows as one vector (unaligned
 * loads: the columns are 9 doubles apart), the rest one by one. The compiler's own vectorisation of
 * the plain loops unrolled the constant sizes into scalar code and shuffles; these vectors took the
 * time per iteration to 0.92 (BENCHMARKS.md, "A cheaper iteration"); where the compiler targets
 * AVX-512 (-march=native on such a CPU), chunks of eight first: 0.93 again. */
#if defined(__GNUC__)
typedef double v4d __attribute__((vector_size(32), aligned(8), may_alias));
typedef double v8d __attribute__((vector_size(64), aligned(8), may_alias));
#endif

static PMPC_INLINE void mac(double *restrict out, int rows, int cols, const double *restrict M, int ldm, int inner, const double *restrict X, int ldx)
{
    for (int j = 0; j < cols; ++j) {
        double *o = out + j * rows;
        int i = 0;
#if defined(__GNUC__) && defined(__AVX512F__)
        for (; i + 8 <= rows; i += 8) {
            v8d acc = *(const v8d *)(o + i);
            for (int l = 0; l < inner; ++l) acc += *(const v8d *)(M + l * ldm + i) * X[l + j * ldx];
            *(v8d *)(o + i) = acc;
        }
#endif
#if defined(__GNUC__)
        for (; i + 4 <= rows; i += 4) {
            v4d acc = *(const v4d *)(o + i);
            for (int l = 0; l < inner; ++l) acc += *(const v4d *)(M + l * ldm + i) * X[l + j * ldx];
            *(v4d *)(o + i) = acc;
        }
#endif
        for (; i < rows; ++i) {
            double acc = o[i];
            for (int l = 0; l < inner; ++l) acc += M[l * ldm + i] * X[l + j * ldx];
            o[i] = acc;
        }
    }
}

/* mac for a symmetric n x n result of which only the upper triangle is wanted: column j's rows
 * 0 .. j (in whole vectors, so a few rows below the diagonal too), the rest left as they are. For
 * the factorisation's A' P A and Fux' K, in place of full products and a symmetrisation: 0.92-0.93
 * of the time per iteration on the captured QPs (BENCHMARKS.md, "Half of the symmetric products").
 * mac's loops with a bound at the diagonal: both written as one column helper took 1.03 of the time
 * (the same bits), so the two stay apart. */
static PMPC_INLINE void mac_upper(double *restrict out, int n, const double *restrict M, int ldm, int inner, const double *restrict X, int ldx)
{
    for (int j = 0; j < n; ++j) {
        double *o = out + j * n;
        int i = 0;
#if defined(__GNUC__) && defined(__AVX512F__)
        for (; i <= j && i + 8 <= n; i += 8) {
            v8d acc = *(const v8d *)(o + i);
            for (int l = 0; l < inner; ++l) acc += *(const v8d *)(M + l * ldm + i) * X[l + j * ldx];
            *(v8d *)(o + i) = acc;
        }
#endif
#if defined(__GNUC__)
        for (; i <= j && i + 4 <= n; i += 4) {
            v4d acc = *(const v4d *)(o + i);
            for (int l = 0; l < inner; ++l) acc += *(const v4d *)(M + l * ldm + i) * X[l + j * ldx];
            *(v4d *)(o + i) = acc;
        }
#endif
        for (; i <= j; ++i) {
            double acc = o[i];
            for (int l = 0; l < inner; ++l) acc += M[l * ldm + i] * X[l + j * ldx];
            o[i] = acc;
        }
    }
}

/* out[i] += sum_l M(l, i) x[l] for i < cols, l < inner: the dot products of M's contiguous columns
 * (ld ldm) with x (M' x), four terms at a time in a vector and then summed across it. In place of
 * scalar loops of one dependent chain per entry (the costates' Pi' nu, the backward substitution's
 * A' h and B' h, the forward sweep's G' nu, the stationarity's A' pi and B' pi) these took the time
 * per iteration to 0.95 on the transient's QPs (BENCHMARKS.md, "Dot products in vectors"). */
static PMPC_INLINE void tmac(double *restrict out, int cols, const double *restrict M, int ldm, int inner, const double *restrict x)
{
    for (int i = 0; i < cols; ++i) {
        const double *m = M + i * ldm;
        int l = 0;
        double t = out[i];
#if defined(__GNUC__)
        if (inner >= 4) {
            v4d acc = *(const v4d *)m * *(const v4d *)x;
            for (l = 4; l + 4 <= inner; l += 4) acc += *(const v4d *)(m + l) * *(const v4d *)(x + l);
            t += (acc[0] + acc[2]) + (acc[1] + acc[3]);
        }
#endif
        for (; l < inner; ++l) t += m[l] * x[l];
        out[i] = t;
    }
}

/* The costates (multipliers of the dynamics) after the last step: pi_k moves by the dual step
 * length api towards the costate of the last corrector's Newton system, p_{k+1} + P_{k+1} ds_{k+1}
 * + Pi_{k+1} nu. The Newton step does not use them, so they are applied lazily: stage by stage in
 * the next factorisation sweep just before that stage's P and Pi are overwritten (the memory is
 * read there anyway), or in one pass when convergence is checked or the solve ends. */
typedef struct { int pending; double api; double nu[NE > 0 ? NE : 1]; double nul[NX]; } costate_t;

/* stage k's costate from the factorisation f of its half (ne: NE, or NX for a split's lower half, whose
 * terminal multiplier is nuv = cs->nul) */
static PMPC_INLINE void costate_stage(const fact_t *f, const double *pvec, const double *dv, double api, const double *nuv,
                                      const int ne, long k, double *pi)
{
    double o[NX];
    for (int i = 0; i < NX; ++i) o[i] = pvec[(k + 1) * NX + i];
    mac(o, NX, 1, f->P + (k + 1) * SZ_P, NX, NX, dv + (k + 1) * NS, NX);
    tmac(o, NX, f->Pi + (k + 1) * NX * ne, ne, ne, nuv);
    for (int i = 0; i < NX; ++i) pi[k * NX + i] += api * (o[i] - pi[k * NX + i]);
}

/* The variables of one stage (i0 .. i0 + ns - 1): 1/slacks, the barrier diagonal sg and the
 * predictor's right-hand side q = H v + g + barrier terms of the (scaled) bound residuals. */
static PMPC_INLINE void prep_stage(iter_t *s, long i0, int ns, const double *Hk, const double *gk, double rs, double *sg)
{
    double hv[NS];
    const double csmu = s->csmu;  /* a local: the stores below are doubles too */
    for (int i = 0; i < ns; ++i) hv[i] = gk[i];
    mac(hv, ns, 1, Hk, ns, ns, s->v + i0, ns);
    for (int i = 0; i < ns; ++i) {
        const long ii = i0 + i;
        const unsigned char b = s->bm[ii];
        double t = hv[i], d = 0.0;
        if (b & 1) {
            const double it = 1.0 / s->tl[ii], r = s->ll[ii] * it;
            s->itl[ii] = it;
            if (b & 4) soft_prep(s, ii, ii, r, rs * s->rl[ii], 1.0, &d, &t);
            else {
                d += r;
                t += r * rs * s->rl[ii];
                if (csmu > 0.0) t -= csmu * it;
            }
        }
        if (b & 2) {
            const double it = 1.0 / s->tu[ii], r = s->lu[ii] * it;
            s->itu[ii] = it;
            if (b & 8) soft_prep(s, ii, s->nv + ii, r, rs * s->ru[ii], -1.0, &d, &t);
            else {
                d += r;
                t -= r * rs * s->ru[ii];
                if (csmu > 0.0) t += csmu * it;
            }
        }
        sg[i] = d;
        s->q[ii] = t;
    }
}

/* One stage of the backward substitution, given h = p_{k+1} + rs P_{k+1} c_k: the input step's
 * feedforward -Fuu^{-1} fu (into dvk), E s_N^0 += Pi_{k+1}' (B k0 + rs c_k) (the terminal value of
 * the nu = 0 solution, so that one forward sweep suffices) and, for k > 0, p_k. */
static PMPC_INLINE void back_stage(long k, const double *Ak, const double *Bk, const double *Kk, const double *Lk,
                                   const double *PiT1, const double *qk, const double *h, const double *ck, double rs,
                                   double *dvk, double *esn, double *pk, const int ne)
{
    double fu[NU], k0[NU], bk[NX];
    for (int i = 0; i < NU; ++i) fu[i] = qk[NX + i];
    tmac(fu, NU, Bk, NX, NX, h);
    for (int i = 0; i < NU; ++i) k0[i] = -fu[i];
    fuu_solve(Lk, k0, 1);
    for (int i = 0; i < NU; ++i) dvk[NX + i] = k0[i];
    for (int i = 0; i < NX; ++i) bk[i] = rs * ck[i];
    mac(bk, NX, 1, Bk, NX, NU, k0, NU);
    double t[NX];
    for (int j = 0; j < ne; ++j) t[j] = 0.0;
    mac(t, ne, 1, PiT1, ne, NX, bk, NX);
    for (int j = 0; j < ne; ++j) esn[j] += t[j];
    if (k == 0) return;
    for (int i = 0; i < NX; ++i) {
        double t = qk[i];
        for (int l = 0; l < NU; ++l) t += EL(Kk, l, i, NU) * fu[l];
        pk[i] = t;
    }
    tmac(pk, NX, Ak, NX, NX, h);
}

/* Stage 0's share of the predictor's backward substitution, the only part of the factorisation
 * sweep that depends on the initial state s_0 = d0 (through H_0's coupling of s_0 and u_0 and the
 * residual of the first interval): q_0 (prep_stage again, which recomputes its barrier terms to the
 * same values), P_1 c_0 and the input step's feedforward. Not inlined, like dynamics_residual. */
static PMPC_INLINE void first_back_n(const fact_t *f, iter_t *s, const double *H, const double *g, const double *A,
                                     const double *B, const double *ct, double rs, double *pvec, double *pck, double *esn,
                                     const int ne)
{
    double sg[NS], h[NX];
    prep_stage(s, 0, NS, H, g, rs, sg);
    for (int i = 0; i < NX; ++i) pck[i] = 0.0;
    mac(pck, NX, 1, f->P + SZ_P, NX, NX, ct, NX);
    for (int i = 0; i < NX; ++i) h[i] = pvec[NX + i] + rs * pck[i];
    back_stage(0, A, B, f->K, f->L, f->Pi + NX * ne, s->q, h, ct, rs, s->dv, esn, pvec, ne);
}
static PMPC_NOINLINE void first_back(const fact_t *f, iter_t *s, const double *H, const double *g, const double *A, const double *B,
                       const double *ct, double rs, double *pvec, double *pck, double *esn)
{
    first_back_n(f, s, H, g, A, B, ct, rs, pvec, pck, esn, NE);
}
/* the same for a split's lower half (its own P_1, Pi_1 of NX columns, p and s_m^0) */
static PMPC_NOINLINE void first_back_lower(const fact_t *f, iter_t *s, const double *H, const double *g, const double *A,
                                           const double *B, const double *ct, double rs, double *pvec, double *pck, double *esn)
{
    first_back_n(f, s, H, g, A, B, ct, rs, pvec, pck, esn, NX);
}

/* Prefetching: the sweeps stream a dozen arrays at once, more than the hardware prefetchers follow
 * well (the backward sweeps run against the addresses); each stage asks for the next one's lines
 * while it computes. On the arm at N = 1750 this took the time per iteration to 0.79 (BENCHMARKS.md,
 * "A cheaper iteration"); the ascending sweeps of the checks (residuals, stationarity, costates)
 * gained nothing from it. */
#if defined(__GNUC__)
static PMPC_INLINE void prefetch(const void *p, long bytes)
{
    for (long b = 0; b < bytes; b += 64) __builtin_prefetch((const char *)p + b);
}
static PMPC_INLINE void prefetch_w(const void *p, long bytes)
{
    for (long b = 0; b < bytes; b += 64) __builtin_prefetch((const char *)p + b, 1);
}
#else
static PMPC_INLINE void prefetch(const void *p, long bytes) { (void)p; (void)bytes; }
static PMPC_INLINE void prefetch_w(const void *p, long bytes) { (void)p; (void)bytes; }
#endif
#define DB (long)sizeof(double)

/* stage k's interval data (A_k, B_k, the residual c_k) and its entries of per-variable arrays */
static PMPC_INLINE void prefetch_interval(const double *A, const double *B, const double *ct, long k)
{
    prefetch(A + k * NX * NX, NX * NX * DB);
    prefetch(B + k * NX * NU, NX * NU * DB);
    prefetch(ct + k * NX, NX * DB);
}
static PMPC_INLINE void prefetch_entries(const double *const *arrays, int count, long k)
{
    for (int a = 0; a < count; ++a) prefetch(arrays[a] + k * NS, NS * DB);
}

/* what the factorisation sweep reads and writes at stage k */
static PMPC_INLINE void prefetch_factor_stage(const fact_t *f, const iter_t *s, const double *H, const double *g,
                                              const double *A, const double *B, const double *ct, long k, const int ne)
{
    const double *entries[] = {g, s->v, s->tl, s->tu, s->ll, s->lu, s->rl, s->ru};
    prefetch(H + k * NS * NS, NS * NS * DB);
    prefetch_interval(A, B, ct, k);
    prefetch_entries(entries, 8, k);
    prefetch_w(f->P + k * SZ_P, SZ_P * DB);
    prefetch_w(f->Pi + k * NX * ne, NX * ne * DB);
    prefetch_w(f->K + k * SZ_K, SZ_K * DB);
}

/* what the corrector's backward substitution reads at stage k */
static PMPC_INLINE void prefetch_correct_stage(const fact_t *f, const iter_t *s, const double *A, const double *B,
                                               const double *ct, const double *pck, long k, const int ne)
{
    const double *entries[] = {s->q, s->al, s->au, s->itl, s->itu};
    prefetch_interval(A, B, ct, k);
    prefetch(pck + k * NX, NX * DB);
    prefetch(f->Pi + (k + 1) * NX * ne, NX * ne * DB);
    prefetch(f->K + k * SZ_K, SZ_K * DB);
    prefetch_entries(entries, 5, k);
}

/* what the forward sweep (with its ratio test) reads and writes at stage k */
static PMPC_INLINE void prefetch_forward_stage(const fact_t *f, const iter_t *s, const double *A, const double *B,
                                               const double *ct, long k, const int ne)
{
    const double *entries[] = {s->tl, s->tu, s->ll, s->lu, s->itl, s->itu, s->rl, s->ru};
    prefetch_interval(A, B, ct, k);
    prefetch(f->K + k * SZ_K, SZ_K * DB);
    prefetch(f->G + k * NU * ne, NU * ne * DB);
    prefetch_entries(entries, 8, k);
    prefetch_w(s->dv + k * NS, NS * DB);
    prefetch_w(s->al + k * NS, NS * DB);
    prefetch_w(s->au + k * NS, NS * DB);
}

/* S -= G' Fuu^{-1} G = W' W with W = Li G (one stage's share of the terminal Schur complement) */
static PMPC_INLINE void terminal_schur(fact_t *f, const double *Lk, const double *Gk, const int ne)
{
    /* W' (ne x NU, its columns contiguous) and -W (NU x ne): S += W' (-W), vectors down S's columns */
    double Wt[NU * NX], Wn[NU * NX];
    for (int i = 0; i < NU; ++i)
        for (int j = 0; j < ne; ++j) {
            double t = 0.0;
            for (int l = 0; l <= i; ++l) t += EL(Lk, i, l, NU) * EL(Gk, j, l, ne);
            EL(Wt, j, i, ne) = t;
            EL(Wn, i, j, NU) = -t;
        }
    mac(f->S, ne, ne, Wt, ne, NU, Wn, NU);
}

/* The part of the factorisation sweep's stage k that follows from K_k, L_k and P_{k+1} without
 * feeding back into the Riccati recursion: G_k = B'
 * Pi_{k+1} (stored as G' = Pi_{k+1}' B) and its share of S; for k > 0 the predictor's backward
 * substitution (h = p_{k+1} + rs P_{k+1} c_k, P_{k+1} c_k kept in pck) and Pi_k = (A + B K)' Pi_{k+1}
 * (stored as Pi_k' = Pi_{k+1}' (A + B K)). s_0 is fixed: P_0 and Pi_0 are not needed, and stage 0's
 * backward substitution, the one part of the sweep that depends on s_0, is first_back's. */
static PMPC_INLINE void stage_share(fact_t *f, const iter_t *s, const double *A, const double *B, const double *ct,
                                    double rs, double *esn, double *pvec, double *pck, long k, const int ne)
{
    const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *ck = ct + k * NX;
    const double *PiT1 = f->Pi + (k + 1) * NX * ne, *Kk = f->K + k * SZ_K, *Lk = f->L + k * SZ_L;
    double *Gk = f->G + k * NU * ne;
    memset(Gk, 0, sizeof(double) * NU * ne);
    mac(Gk, ne, NU, PiT1, ne, NX, Bk, NX);
    terminal_schur(f, Lk, Gk, ne);
    if (k == 0) return;
    double h[NX];
    double *pc = pck + k * NX;
    for (int i = 0; i < NX; ++i) pc[i] = 0.0;
    mac(pc, NX, 1, f->P + (k + 1) * SZ_P, NX, NX, ck, NX);
    for (int i = 0; i < NX; ++i) h[i] = pvec[(k + 1) * NX + i] + rs * pc[i];
    back_stage(k, Ak, Bk, Kk, Lk, PiT1, s->q + k * NS, h, ck, rs, s->dv + k * NS, esn, pvec + k * NX, ne);
    /* Pi_k' = Pi_{k+1}' (A + B K) = Pi_{k+1}' A + G' K, with G' = Pi_{k+1}' B from above: no A + B K
     * (with the symmetric halves 0.90-0.91 of the time per iteration, BENCHMARKS.md, "Half of the
     * symmetric products") */
    double *PiTk = f->Pi + k * NX * ne;
    memset(PiTk, 0, sizeof(double) * NX * ne);
    mac(PiTk, ne, NX, PiT1, ne, NX, Ak, NX);
    mac(PiTk, ne, NX, Gk, ne, NU, Kk, NU);
}

/* whether a sweep at stage k gives up its iteration: on the caller, the clock (ABANDON); on the
 * helper thread, the caller's request (every 8 stages: the helper never reads the clock, whose test
 * version counts its readings) */
#define GIVE_UP(k, at, on_helper) ((on_helper) ? (((k) & 7) == 0 && helper_cancelled()) : ABANDON(k, at))
static int helper_cancelled(void);

/* One factorisation sweep over the stages hi-1 .. lo: per stage the barrier terms (prep_stage), the
 * Riccati factorisation with that diagonal added to H, and the backward substitution of the
 * predictor's right-hand side (stage_share). P_{k+1} c_k is kept in pck for the corrector's sweep.
 * The whole horizon is lo = 0, hi = N, ne = NE, from the terminal stage: P_N = H_N + diag(sg_N),
 * p_N = q_N, Pi_N = E' (stored as E). A split's halves (threads = 2, see "The horizon split") are
 * [m, N) the same way and [0, m) with ne = NX from P_m = 0, p_m = 0 and Pi_m = I (its own arrays):
 * the lower half's solution is affine in the multiplier of s_m = xi. The last step's costates of
 * the half (pending in cs, its terminal multiplier nuv) are applied stage by stage on the way, just
 * before that stage's P and Pi are overwritten. 0 on success, 2 if some Fuu is not positive
 * definite, ABANDONED if the clock passed abandon_at (on the helper: the caller asked it to stop);
 * the half's pending costates are applied then, nothing else is of use. */
static PMPC_INLINE int factor_range(fact_t *f, iter_t *s, const double *H, const double *g, const double *A, const double *B,
                                    const double *ct, double rs, const int *eidx, double *pvec, double *pck, double *esn,
                                    const costate_t *cs, const double *nuv, double *pi, long lo, long hi, const int ne,
                                    double abandon_at, int on_helper)
{
    const long N = f->N;
    const int lazy = cs->pending;
    if (lazy) costate_stage(f, pvec, s->dv, cs->api, nuv, ne, hi - 1, pi);
    double Fxx[NX * NX], FuxT[NX * NU], Fuu[NU * NU], PA[NX * NX], PB[NX * NU], At[NX * NX], sg[NS];
    double *Phi = f->P + hi * SZ_P, *PiT = f->Pi + hi * NX * ne;
    for (int j = 0; j < ne * ne; ++j) f->S[j] = 0.0;
    for (int j = 0; j < ne; ++j) esn[j] = 0.0;
    for (int j = 0; j < NX * ne; ++j) PiT[j] = 0.0;
    if (hi == N) {
        const double *HN = H + N * NS * NS;
        prep_stage(s, N * NS, NX, HN, g + N * NS, rs, sg);
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NX; ++i) EL(Phi, i, j, NX) = EL(HN, i, j, NX) + (i == j ? sg[i] : 0.0);
        for (int i = 0; i < NX; ++i) pvec[N * NX + i] = s->q[N * NS + i];
        for (int j = 0; j < ne; ++j) EL(PiT, j, eidx[j], ne) = 1.0;
    } else {
        for (int j = 0; j < SZ_P; ++j) Phi[j] = 0.0;
        for (int i = 0; i < NX; ++i) pvec[hi * NX + i] = 0.0;
        for (int j = 0; j < ne; ++j) EL(PiT, j, j, ne) = 1.0;
    }
    for (long k = hi - 1; k >= lo; --k) {
        if (GIVE_UP(k, abandon_at, on_helper)) {
            /* the last step's costates of stages k-1 .. lo (their P and Pi are the last sweep's still):
             * as if the sweep had not begun */
            if (lazy)
                for (long j = k - 1; j >= lo; --j) costate_stage(f, pvec, s->dv, cs->api, nuv, ne, j, pi);
            return ABANDONED;
        }
        const double *Hk = H + k * NS * NS, *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *P1 = f->P + (k + 1) * SZ_P;
        double *Kk = f->K + k * SZ_K, *Lk = f->L + k * SZ_L;
        if (k > lo) prefetch_factor_stage(f, s, H, g, A, B, ct, k - 1, ne);
        if (lazy && k > lo) costate_stage(f, pvec, s->dv, cs->api, nuv, ne, k - 1, pi);
        prep_stage(s, k * NS, NS, Hk, g + k * NS, rs, sg);
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NX; ++i) EL(At, j, i, NX) = EL(Ak, i, j, NX);
        /* PA = P A, PB = P B */
        memset(PA, 0, sizeof(PA));
        memset(PB, 0, sizeof(PB));
        mac(PA, NX, NX, P1, NX, NX, Ak, NX);
        mac(PB, NX, NU, P1, NX, NX, Bk, NX);
        /* Fxx = Hxx + A' PA, FuxT = Hxu + A' PB (= Fux'), Fuu = Huu + B' PB */
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NX; ++i) EL(Fxx, i, j, NX) = EL(Hk, i, j, NS);
        for (int j = 0; j < NU; ++j)
            for (int i = 0; i < NX; ++i) EL(FuxT, i, j, NX) = EL(Hk, i, NX + j, NS);
        mac_upper(Fxx, NX, At, NX, NX, PA, NX);  /* symmetric: the upper triangle */
        mac(FuxT, NX, NU, At, NX, NX, PB, NX);
        for (int j = 0; j < NU; ++j)
            for (int i = 0; i < NU; ++i) {
                double t = 0.5 * (EL(Hk, NX + i, NX + j, NS) + EL(Hk, NX + j, NX + i, NS)) + (i == j ? sg[NX + i] : 0.0);
                double t1 = 0.0, t2 = 0.0;
                for (int l = 0; l < NX; ++l) {
                    t1 += EL(Bk, l, i, NX) * EL(PB, l, j, NX);
                    t2 += EL(Bk, l, j, NX) * EL(PB, l, i, NX);
                }
                EL(Fuu, i, j, NU) = t + 0.5 * (t1 + t2);
            }
        memcpy(Lk, Fuu, sizeof(Fuu));
        if (chol_inv(Lk, NU)) return 2;
        /* K = -Fuu^{-1} Fux (NU x NX), and its transpose */
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NU; ++i) EL(Kk, i, j, NU) = -EL(FuxT, j, i, NX);
        fuu_solve(Lk, Kk, NX);
        if (k == 0) {  /* no P_0: stage 0 ends with its share */
            stage_share(f, s, A, B, ct, rs, esn, pvec, pck, 0, ne);
            break;
        }
        /* P_k = Fxx + diag(sg_x) + Fux' K: its upper triangle, mirrored (Fxx's is all that was computed) */
        double *Pk = f->P + k * SZ_P;
        memcpy(Pk, Fxx, sizeof(Fxx));
        for (int j = 0; j < NX; ++j) EL(Pk, j, j, NX) += sg[j];
        mac_upper(Pk, NX, FuxT, NX, NU, Kk, NU);
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < j; ++i) EL(Pk, j, i, NX) = EL(Pk, i, j, NX);
        stage_share(f, s, A, B, ct, rs, esn, pvec, pck, k, ne);
    }
    return 0;
}

/* the one-thread sweep over the whole horizon (see factor_predict) */
static int factor_whole(fact_t *f, iter_t *s, const double *H, const double *g, const double *A, const double *B,
                        const double *ct, double rs, const int *eidx, double *pvec, double *pck, double *esn,
                        costate_t *cs, double *pi, double *nu, int with_first, double abandon_at)
{
    if (cs->pending)
        for (int j = 0; j < NE; ++j) nu[j] += cs->api * (cs->nu[j] - nu[j]);
    const int r = factor_range(f, s, H, g, A, B, ct, rs, eidx, pvec, pck, esn, cs, cs->nu, pi, 0, f->N, NE, abandon_at, 0);
    if (r == ABANDONED) cs->pending = 0;
    if (r) return r;
    cs->pending = 0;
    /* -S is positive definite when the terminal constraint is controllable */
    for (int j = 0; j < NE * NE; ++j) f->S[j] = -f->S[j];
    if (NE > 0 && chol(f->S, NE)) return 3;
    if (with_first) first_back(f, s, H, g, A, B, ct, rs, pvec, pck, esn);
    return 0;
}

/* Mehrotra's corrector: the complementarity target smu - dt_aff dlambda_aff enters the right-hand
 * side (q, in place) and the backward substitution is redone with the same factorisation. */
static PMPC_INLINE void correct_q(iter_t *s, long i0, int n, double smu)
{
    for (int i = 0; i < n; ++i) {
        const long ii = i0 + i;
        const unsigned char b = s->bm[ii];
        if (b & 1) {
            if (b & 4) {
                const long j = ii;
                const double rho = s->ll[ii] * s->itl[ii] * s->ifs[j];
                s->q[ii] -= (1.0 - rho) * (smu - s->al[ii]) * s->itl[ii] - rho * (smu - s->sa[j]) * s->isg[j];
            } else s->q[ii] -= (smu - s->al[ii]) * s->itl[ii];
        }
        if (b & 2) {
            if (b & 8) {
                const long j = s->nv + ii;
                const double rho = s->lu[ii] * s->itu[ii] * s->ifs[j];
                s->q[ii] += (1.0 - rho) * (smu - s->au[ii]) * s->itu[ii] - rho * (smu - s->sa[j]) * s->isg[j];
            } else s->q[ii] += (smu - s->au[ii]) * s->itu[ii];
        }
    }
}

/* The corrector's backward substitution over the stages hi-1 .. lo with the factorisation of their
 * half (the whole horizon: lo = 0, hi = N, ne = NE; a split's lower half: p_m = 0, ne = NX). */
static PMPC_INLINE int correct_range(const fact_t *f, iter_t *s, const double *A, const double *B, const double *ct,
                                     double rs, double smu, double *pvec, const double *pck, double *esn, long lo, long hi,
                                     const int ne, double abandon_at, int on_helper)
{
    double h[NX];
    if (hi == f->N) {
        correct_q(s, hi * NS, NX, smu);
        for (int i = 0; i < NX; ++i) pvec[hi * NX + i] = s->q[hi * NS + i];
    }
    for (int j = 0; j < ne; ++j) esn[j] = 0.0;
    for (long k = hi - 1; k >= lo; --k) {
        if (GIVE_UP(k, abandon_at, on_helper)) return ABANDONED;
        const double *p1 = pvec + (k + 1) * NX, *pc = pck + k * NX;
        if (k > lo) prefetch_correct_stage(f, s, A, B, ct, pck, k - 1, ne);
        correct_q(s, k * NS, NS, smu);
        for (int i = 0; i < NX; ++i) h[i] = p1[i] + rs * pc[i];
        back_stage(k, A + k * NX * NX, B + k * NX * NU, f->K + k * SZ_K, f->L + k * SZ_L, f->Pi + (k + 1) * NX * ne,
                   s->q + k * NS, h, ct + k * NX, rs, s->dv + k * NS, esn, pvec + k * NX, ne);
    }
    return 0;
}

static PMPC_NOINLINE int correct_backward(const fact_t *f, iter_t *s, const double *A, const double *B, const double *ct, double rs,
                            double smu, double *pvec, const double *pck, double *esn, double abandon_at)
{
    return correct_range(f, s, A, B, ct, rs, smu, pvec, pck, esn, 0, f->N, NE, abandon_at, 0);
}

/* step lengths to the boundary (fraction 1) and, for the predictor, the sums that give the
 * complementarity of the affine step */
typedef struct { double ap, ad, s_tdl, s_ldt, s_dd; } ratio_t;

/* the corrector's multiplier step of one bound: slack t (1/t = it), multiplier l, slack step dt,
 * a = the affine step's product dt dl */
static PMPC_INLINE double corrector_dl(double smu, double a, double it, double l, double dt)
{
    return (smu - a) * it - l * it * dt - l;
}

/* The target of a call's first step with settings->centred_first, from the complementarity mu at its
 * start (0: Mehrotra's predictor-corrector; also without bounds or with soft ones) */
#define CENTRED_SIGMA 0.1
static double centred_target(const pmpc_ipm_settings *st, int soft, double mu, double tol_opt)
{
    if (!st->centred_first || soft || !(mu > 0.0)) return 0.0;
    return dmax(CENTRED_SIGMA * mu, dmin(mu, st->mu_target_fraction * tol_opt));
}

/* The mean time of an iteration after `it` of them: `all` seconds for the `it`, `after_first` for
 * those after the first. A centred first step (`first_centred`) is cheaper than the Mehrotra
 * iterations after it: the mean is then theirs, or, after the centred step alone, at least the
 * `estimate` of an iteration the solver kept from an earlier call (0: none). */
static double mean_iteration(double all, double after_first, int it, int first_centred, double estimate)
{
    if (!first_centred) return all / it;
    if (it > 1) return after_first / (it - 1);
    return dmax(all, estimate);
}

/* One bound's multiplier step (the predictor's, whose product dt dl is kept in *a, the corrector's,
 * or with corrector = 2 a centred step's, which has no affine product) and the ratio test of its
 * slack and multiplier. */
static PMPC_INLINE void bound_step(double t, double l, double it, double dt, double *a, int corrector, double smu, ratio_t *r)
{
    double dl;
    if (corrector) dl = corrector_dl(smu, corrector == 2 ? 0.0 : *a, it, l, dt);
    else {
        dl = -l - l * it * dt;
        *a = dt * dl;
        r->s_tdl += t * dl; r->s_ldt += l * dt; r->s_dd += dt * dl;
    }
    if (t + r->ap * dt < 0) r->ap = -t / dt;
    if (l + r->ad * dl < 0) r->ad = -l / dl;
}

/* The steps of a variable with a soft bound: per bound, the eliminated slack's step first (the
 * corrector's targets from the affine products), then the bound's and the slack's own ratio tests. */
static void soft_ratio(iter_t *s, long ii, double rs, int corrector, double smu, ratio_t *r)
{
    const unsigned char b = s->bm[ii];
    for (int side = 0; side < 2; ++side) {
        if (!(b & (1 << side))) continue;
        const long j = side ? s->nv + ii : ii;
        double *t = side ? &s->tu[ii] : &s->tl[ii], *l = side ? &s->lu[ii] : &s->ll[ii];
        double *a = side ? &s->au[ii] : &s->al[ii];
        const double it = side ? s->itu[ii] : s->itl[ii];
        const double dt0 = (side ? -s->dv[ii] : s->dv[ii]) + rs * (side ? s->ru[ii] : s->rl[ii]);
        if (!(b & (4 << side))) {
            bound_step(*t, *l, it, dt0, a, corrector, smu, r);
            continue;
        }
        const double at = corrector ? (smu - *a) * it : 0.0, as = corrector ? (smu - s->sa[j]) * s->isg[j] : 0.0;
        const double dsg = soft_step(s, j, *l * it, dt0, at, as);
        bound_step(*t, *l, it, dt0 + dsg, a, corrector, smu, r);
        bound_step(s->sg[j], s->sm[j], s->isg[j], dsg, &s->sa[j], corrector, smu, r);
    }
}

/* The slack and multiplier steps of the variables i0 .. i0 + n - 1 from dv: the predictor's
 * (affine: the products dt dlambda are kept for the corrector) or the corrector's. The ratio test
 * divides only where the current length would cross the boundary: the same minimum, without a
 * division per entry. */
static PMPC_INLINE void ratio_stage(iter_t *s, long i0, int n, double rs, int corrector, double smu, ratio_t *r)
{
    for (int i = 0; i < n; ++i) {
        const long ii = i0 + i;
        const unsigned char b = s->bm[ii];
        if (b & 12) {
            soft_ratio(s, ii, rs, corrector, smu, r);
            continue;
        }
        if (b & 1) bound_step(s->tl[ii], s->ll[ii], s->itl[ii], s->dv[ii] + rs * s->rl[ii], &s->al[ii], corrector, smu, r);
        if (b & 2) bound_step(s->tu[ii], s->lu[ii], s->itu[ii], -s->dv[ii] + rs * s->ru[ii], &s->au[ii], corrector, smu, r);
    }
}

/* The forward sweep over the stages lo .. hi-1 with its half's terminal multiplier nuv known (the
 * whole horizon: lo = 0, hi = N, ne = NE; a split's halves: [0, m) with ne = NX and nuv its
 * multiplier of s_m = xi, [m, N) from x = xi): states and inputs of the step (s_0 = 0), and per stage
 * the step lengths of its slacks and multipliers (ratio_stage), the terminal stage's too where hi =
 * N; 0, or ABANDONED. */
static PMPC_INLINE int forward_range(const fact_t *f, iter_t *s, const double *A, const double *B, const double *ct,
                                     double rs, const double *nuv, const double *x0, long lo, long hi, const int ne,
                                     int corrector, double smu, ratio_t *r, double abandon_at, int on_helper)
{
    const long N = f->N;
    double x[NX], xn[NX];
    for (int i = 0; i < NX; ++i) x[i] = x0 ? x0[i] : 0.0;
    for (long k = lo; k < hi; ++k) {
        if (GIVE_UP(k, abandon_at, on_helper)) return ABANDONED;
        const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *ck = ct + k * NX;
        const double *Kk = f->K + k * SZ_K, *Lk = f->L + k * SZ_L, *Gk = f->G + k * NU * ne;
        double *dvk = s->dv + k * NS;
        double u[NU], gn[NU];
        if (k + 1 < hi) prefetch_forward_stage(f, s, A, B, ct, k + 1, ne);
        for (int i = 0; i < NU; ++i) gn[i] = 0.0;
        tmac(gn, NU, Gk, ne, ne, nuv);
        if (ne > 0) fuu_solve(Lk, gn, 1);
        for (int i = 0; i < NU; ++i) {
            double t = dvk[NX + i] - (ne > 0 ? gn[i] : 0.0);
            for (int l = 0; l < NX; ++l) t += EL(Kk, i, l, NU) * x[l];
            u[i] = t;
        }
        for (int i = 0; i < NX; ++i) dvk[i] = x[i];
        for (int i = 0; i < NU; ++i) dvk[NX + i] = u[i];
        ratio_stage(s, k * NS, NS, rs, corrector, smu, r);
        for (int i = 0; i < NX; ++i) xn[i] = rs * ck[i];
        mac(xn, NX, 1, Ak, NX, NX, x, NX);
        mac(xn, NX, 1, Bk, NX, NU, u, NU);
        memcpy(x, xn, sizeof(x));
    }
    if (hi == N) {
        for (int i = 0; i < NX; ++i) s->dv[N * NS + i] = x[i];
        ratio_stage(s, N * NS, NX, rs, corrector, smu, r);
    }
    return 0;
}

/* The one-thread forward sweep. Inlined into ipm, and correct_backward not, by attribute: left to
 * the compiler, the choice flipped with ipm's size (the time-limit checks), and with it the
 * rounding of the results. */
static PMPC_INLINE int forward(const fact_t *f, iter_t *s, const double *A, const double *B, const double *ct, double rs,
                   const double *nu, int corrector, double smu, ratio_t *r, double abandon_at)
{
    return forward_range(f, s, A, B, ct, rs, nu, NULL, 0, f->N, NE, corrector, smu, r, abandon_at, 0);
}

/* one bound's step by the corrector's direction; returns the new t lambda */
static PMPC_INLINE double bound_update(double *t, double *l, double it, double dt, double a, double ap, double ad, double smu)
{
    const double dl = corrector_dl(smu, a, it, *l, dt);
    *t += ap * dt;
    *l += ad * dl;
    return *t * *l;
}

/* The update of a variable's bounds when one is soft (v itself is updated by the caller); returns
 * the new sum of t lambda, the slacks' sg sm included. */
static double soft_update(iter_t *s, long ii, double ap, double ad, double rs, double smu)
{
    const unsigned char b = s->bm[ii];
    const double d = s->dv[ii];
    double m = 0.0;
    for (int side = 0; side < 2; ++side) {
        if (!(b & (1 << side))) continue;
        const long j = side ? s->nv + ii : ii;
        double *t = side ? &s->tu[ii] : &s->tl[ii], *l = side ? &s->lu[ii] : &s->ll[ii];
        const double a = side ? s->au[ii] : s->al[ii], it = side ? s->itu[ii] : s->itl[ii];
        const double dt0 = (side ? -d : d) + rs * (side ? s->ru[ii] : s->rl[ii]);
        if (!(b & (4 << side))) {
            m += bound_update(t, l, it, dt0, a, ap, ad, smu);
            continue;
        }
        const double dsg = soft_step(s, j, *l * it, dt0, (smu - a) * it, (smu - s->sa[j]) * s->isg[j]);
        m += bound_update(t, l, it, dt0 + dsg, a, ap, ad, smu);
        m += bound_update(&s->sg[j], &s->sm[j], s->isg[j], dsg, s->sa[j], ap, ad, smu);
    }
    return m;
}

/* The step: v += ap dv, slacks by ap, multipliers by ad (the corrector's steps, recomputed from dv);
 * returns the new sum of t lambda. */
static double update_range(iter_t *s, long i0, long i1, double ap, double ad, double rs, double smu)
{
    const int centred = s->csmu > 0.0;  /* a centred step has no affine products */
    double m = 0.0;
    for (long ii = i0; ii < i1; ++ii) {
        const unsigned char b = s->bm[ii];
        const double d = s->dv[ii];
        s->v[ii] += ap * d;
        if (b & 12) {
            m += soft_update(s, ii, ap, ad, rs, smu);
            continue;
        }
        if (b & 1) m += bound_update(&s->tl[ii], &s->ll[ii], s->itl[ii], d + rs * s->rl[ii], centred ? 0.0 : s->al[ii], ap, ad, smu);
        if (b & 2) m += bound_update(&s->tu[ii], &s->lu[ii], s->itu[ii], -d + rs * s->ru[ii], centred ? 0.0 : s->au[ii], ap, ad, smu);
    }
    return m;
}

/* The horizon split (settings->threads = 2). The Riccati recursion is sequential in k, so a second
 * core cannot share one sweep's stages; it can take part of the horizon. Stages [m, N) are
 * factorised as before, from the terminal stage; stages [0, m) as a QP of their own whose end s_m is
 * fixed to an unknown xi by a multiplier nul (its own terminal sensitivity of NX columns, Pi_m = I,
 * P_m = 0, p_m = 0, and S_L = -sum G_k' Fuu_k^{-1} G_k: the lower part's s_m = esn_L + S_L nul). The
 * parts meet in 2 NX + NE equations: nul is the upper part's costate at m, p_m + P_m xi + Pi_m nu,
 * the lower part's end is xi, and the terminal equality reads E s_N = esn_U + Pi_m' xi + S_U nu = e:
 *
 *   [ -P_m    I    -Pi_m ] [ xi  ]   [ p_m         ]
 *   [  I     -S_L    0   ] [ nul ] = [ esn_L       ]
 *   [  Pi_m'  0     S_U  ] [ nu  ]   [ e - esn_U   ]
 *
 * (dense, NC = 2 NX + NE, LU with partial pivoting, factorised once per sweep and solved, with one
 * step of iterative refinement, for the predictor and the corrector; eliminating nul first, with
 * the product S_L P_m, lost accuracy where the barrier terms make P_m large). The forward sweeps of
 * the parts then run from s_0 = 0 and from s_m = xi, the costates of the lower part from its own P,
 * p and Pi with nul; the set-up, the update and the checks (residuals, costates, stationarity) are
 * split at the same stage. It is the same Newton step, computed in another order: the results equal the
 * one-thread solver's to its tolerances, not to the bit. The caller takes the upper part while the
 * helper thread takes the lower one; where the helper is taken (another thread's call) the caller
 * does both, one after the other, to the same results to the bit. */
#define NC (2 * NX + NE)
typedef struct {
    long m;              /* the lower half is stages 0 .. m-1 (0: no split) */
    int par;             /* the helper is this call's */
    fact_t f;            /* the lower half's factorisation: its own P, Pi (NX x NX per stage), G (NX x NU) and
                          * S (NX x NX); K and L are the upper half's arrays (stages < m) */
    double *pvec;        /* its p_k, k = 0..m (p_m = 0) */
    double *lu;          /* the coupling system's LU factors (NC x NC), row swaps in piv, then the matrix */
    int *piv;
    double esn[NX];      /* the lower half's s_m of nul = 0 */
    double xi[NX];       /* s_m of the step */
} split_t;

/* Where the horizon is split: the helper's part has fewer stages. With m = N / 2 the caller waited
 * for the helper at the end of most sweeps (on the first second's 99 QPs at N = 1750 about 0.12 ms
 * per iteration, 13 % of the solve); against m = N / 2, 0.47 N took 0.969 of the time and 0.44 N
 * 0.929-0.989 in five comparisons, 0.41 N 0.979 of 0.44 N's (BENCHMARKS.md "Two threads: the
 * horizon split"). 0: no split. */
static long split_at(long N) { return N * 44 / 100; }

/* the doubles of the work array a split of N stages takes (0 if there is none) */
static long split_work(long N)
{
    const long m = split_at(N);
    if (m < 1) return 0;
    return (m + 1) * (SZ_P + NX * NX + NX) + m * NU * NX + NX * NX + 2 * NC * NC + NC / 2 + 1 + 8;
}

/* the coupling system's matrix and its LU factors; 0, or 3 if it is singular (or not finite) */
static int coupling_factor(const fact_t *f, split_t *sp)
{
    const long m = sp->m;
    const double *SL = sp->f.S, *Pm = f->P + m * SZ_P, *PiT = f->Pi + m * SZ_PI;
    double *M = sp->lu;
    for (int j = 0; j < NC * NC; ++j) M[j] = 0.0;
    for (int j = 0; j < NX; ++j)
        for (int i = 0; i < NX; ++i) {
            EL(M, i, j, NC) = -EL(Pm, i, j, NX);
            EL(M, NX + i, NX + j, NC) = -EL(SL, i, j, NX);
        }
    for (int i = 0; i < NX; ++i) {
        EL(M, i, NX + i, NC) = 1.0;
        EL(M, NX + i, i, NC) = 1.0;
        for (int j = 0; j < NE; ++j) {
            EL(M, i, 2 * NX + j, NC) = -EL(PiT, j, i, NE);
            EL(M, 2 * NX + j, i, NC) = EL(PiT, j, i, NE);
        }
    }
    for (int j = 0; j < NE; ++j)
        for (int i = 0; i < NE; ++i) EL(M, 2 * NX + i, 2 * NX + j, NC) = EL(f->S, i, j, NE);
    memcpy(M + NC * NC, M, sizeof(double) * NC * NC);
    for (int c = 0; c < NC; ++c) {
        int p = c;
        double big = fabs(EL(M, c, c, NC));
        for (int r = c + 1; r < NC; ++r)
            if (fabs(EL(M, r, c, NC)) > big) {
                big = fabs(EL(M, r, c, NC));
                p = r;
            }
        if (!(big > 0.0) || !isfinite(big)) return 3;
        sp->piv[c] = p;
        if (p != c)
            for (int j = 0; j < NC; ++j) {
                const double t = EL(M, c, j, NC);
                EL(M, c, j, NC) = EL(M, p, j, NC);
                EL(M, p, j, NC) = t;
            }
        const double id = 1.0 / EL(M, c, c, NC);
        for (int r = c + 1; r < NC; ++r) EL(M, r, c, NC) *= id;
        for (int j = c + 1; j < NC; ++j) {
            const double a = EL(M, c, j, NC);
            if (a != 0.0)
                for (int r = c + 1; r < NC; ++r) EL(M, r, j, NC) -= EL(M, r, c, NC) * a;
        }
    }
    return 0;
}

/* r = M^{-1} r with the coupling system's LU factors */
static void lu_solve(const split_t *sp, double *r)
{
    const double *M = sp->lu;
    for (int c = 0; c < NC; ++c) {
        const int p = sp->piv[c];
        if (p != c) {
            const double t = r[c];
            r[c] = r[p];
            r[p] = t;
        }
    }
    for (int c = 0; c < NC; ++c)
        for (int i = c + 1; i < NC; ++i) r[i] -= EL(M, i, c, NC) * r[c];
    for (int c = NC - 1; c >= 0; --c) {
        double t = r[c];
        for (int j = c + 1; j < NC; ++j) t -= EL(M, c, j, NC) * r[j];
        r[c] = t / EL(M, c, c, NC);
    }
}

/* xi (into sp->xi), nu and the lower half's multiplier nul of one right-hand side: the upper half's
 * E s_N^0 (esn) and p (pvec), the lower half's s_m^0 (sp->esn), the terminal target ets; with one
 * step of iterative refinement on the unfactorised matrix (kept beside its factors): on the arm's
 * "transient15" QP at tolerance 1e-8 the split took 15 iterations with it, 20 without (one thread
 * 10), at 5e-9 24 against none within 100 (one thread 13) */
static void coupling_solve(const fact_t *f, split_t *sp, const double *esn, const double *pvec, const double *ets,
                           double *nu, double *nul)
{
    const double *pm = pvec + sp->m * NX, *M0 = sp->lu + NC * NC;
    double b[NC], r[NC], w[NC];
    (void)f;
    for (int i = 0; i < NX; ++i) {
        b[i] = pm[i];
        b[NX + i] = sp->esn[i];
    }
    for (int j = 0; j < NE; ++j) b[2 * NX + j] = ets[j] - esn[j];
    for (int i = 0; i < NC; ++i) w[i] = b[i];
    lu_solve(sp, w);
    for (int i = 0; i < NC; ++i) {
        double t = b[i];
        for (int j = 0; j < NC; ++j) t -= EL(M0, i, j, NC) * w[j];
        r[i] = t;
    }
    lu_solve(sp, r);
    for (int i = 0; i < NC; ++i) w[i] += r[i];
    for (int i = 0; i < NX; ++i) {
        sp->xi[i] = w[i];
        nul[i] = w[NX + i];
    }
    for (int j = 0; j < NE; ++j) nu[j] = w[2 * NX + j];
}

static double residuals_range(long N, const double *A, const double *B, const double *c, const double *lb,
                              const double *ub, const double *e, const int *eidx, const iter_t *s, double *ct, double *et,
                              int with_first, long k0, long k1);
static double stationarity_range(long N, const double *H, const double *g, const double *v, const double *A,
                                 const double *B, const int *eidx, double *ll, double *lu, const double *pi,
                                 const double *nu, const unsigned char *bm, int fix, long k0, long k1);

/* the set-up of entries lo .. hi-1 (setup_range): which flags it found, its bounds, the largest
 * gradient entry (from 1) and the sum of t lambda */
typedef struct {
    int fixed, soft;
    long ncon;
    double gscale, tlsum;
} setup_t;
static void setup_range(iter_t *s, long N, const double *g, const double *lb, const double *ub, const int *eidx,
                        const pmpc_ipm_settings *st, long lo, long hi, setup_t *out);

/* the lower half's share of a sweep or pass: on the helper thread, or on the caller after its own
 * half (the passes over the variables and stages that are not sweeps, the set-up, the update and
 * the checks, split at the same stage); JOB_CHUNKS: pmpc_ipm_run_chunks's loop */
enum { JOB_FACTOR = 0, JOB_FORWARD = 1, JOB_CORRECT = 2, JOB_UPDATE = 3, JOB_RESIDUALS = 4, JOB_COSTATES = 5,
       JOB_STATIONARITY = 6, JOB_CHUNKS = 7, JOB_SETUP = 8 };

/* pmpc_ipm_run_chunks's loop: the chunks of grain items of n, which the helper (part 0) takes from
 * the front and the caller (part 1) from the back, one claim of the shared count each, until all are
 * taken; since each claim takes one of the chunks left, the two ends never meet on one */
typedef struct {
    pmpc_ipm_chunk_fn fn;
    void *ctx;
    long n, grain, chunks;
    long taken;  /* claims so far (atomic where there is a helper) */
} chunks_t;

static void chunks_take(chunks_t *c, int part)
{
    for (long own = 0;; ++own) {
#if defined(__GNUC__)
        const long t = __atomic_fetch_add(&c->taken, 1, __ATOMIC_RELAXED);
#else
        const long t = c->taken++;
#endif
        if (t >= c->chunks) return;
        const long i = part == 0 ? own : c->chunks - 1 - own;
        const long lo = i * c->grain, hi = lo + c->grain < c->n ? lo + c->grain : c->n;
        c->fn(c->ctx, part, lo, hi);
    }
}
typedef struct {
    int kind;
    split_t *sp;
    iter_t *s;
    const double *H, *g, *A, *B, *ct;
    double rs;
    double *pck;
    const costate_t *cs;  /* JOB_FACTOR: the pending costates */
    double *pi;
    const double *nuv;    /* JOB_FORWARD: the lower half's multiplier */
    int corrector;
    double smu;
    ratio_t r;            /* JOB_FORWARD: the ratio test's start, then its result */
    double abandon_at;
    int result;
    /* the passes: the update's step lengths, the residuals' and the stationarity's arrays */
    double ap, ad;
    const double *c, *lb, *ub, *e, *nu;
    const int *eidx;
    double *ctw, *et, *ll, *lu;
    int with_first, fix;
    double out;           /* the pass's max (residuals, stationarity) or sum (update) */
    chunks_t *chunks;     /* JOB_CHUNKS */
    const pmpc_ipm_settings *st;  /* JOB_SETUP: the settings, and the set-up's result */
    setup_t su;
} lower_job_t;

/* one copy for the helper and the caller (no clone per value of on_helper: its arithmetic would be
 * compiled, and rounded, apart) */
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((noinline, noclone))
#else
PMPC_NOINLINE
#endif
static int lower_run(lower_job_t *j, int on_helper)
{
    static const int no_terminal[NX];  /* the lower half's boundary is s_m, not s_N */
    split_t *sp = j->sp;
    switch (j->kind) {
    case JOB_FACTOR:
        return factor_range(&sp->f, j->s, j->H, j->g, j->A, j->B, j->ct, j->rs, no_terminal, sp->pvec, j->pck, sp->esn, j->cs,
                            j->cs->nul, j->pi, 0, sp->m, NX, j->abandon_at, on_helper);
    case JOB_FORWARD:
        return forward_range(&sp->f, j->s, j->A, j->B, j->ct, j->rs, j->nuv, NULL, 0, sp->m, NX, j->corrector, j->smu,
                             &j->r, j->abandon_at, on_helper);
    case JOB_CORRECT:
        return correct_range(&sp->f, j->s, j->A, j->B, j->ct, j->rs, j->smu, sp->pvec, j->pck, sp->esn, 0, sp->m, NX,
                             j->abandon_at, on_helper);
    case JOB_UPDATE:
        j->out = update_range(j->s, 0, sp->m * NS, j->ap, j->ad, j->rs, j->smu);
        return 0;
    case JOB_RESIDUALS:
        j->out = residuals_range(sp->f.N, j->A, j->B, j->c, j->lb, j->ub, j->e, j->eidx, j->s, j->ctw, j->et,
                                 j->with_first, 0, sp->m);
        return 0;
    case JOB_CHUNKS:
        chunks_take(j->chunks, 0);
        return 0;
    case JOB_SETUP:
        setup_range(j->s, sp->f.N, j->g, j->lb, j->ub, j->eidx, j->st, 0, sp->m * NS, &j->su);
        return 0;
    case JOB_COSTATES:
        for (long k = 0; k < sp->m; ++k) costate_stage(&sp->f, sp->pvec, j->s->dv, j->cs->api, j->cs->nul, NX, k, j->pi);
        return 0;
    default:
        j->out = stationarity_range(sp->f.N, j->H, j->g, j->s->v, j->A, j->B, j->eidx, j->ll, j->lu, j->pi, j->nu,
                                    j->s->bm, j->fix, 0, sp->m);
        return 0;
    }
}

/* The helper thread: one per process, started on first use (again in a forked child). A call with
 * threads = 2 takes it for its whole solve (a call that finds it taken sweeps both halves itself);
 * meanwhile it spins between the call's sweeps, and after the call about 50 us more, then sleeps
 * on a condition variable. Waking it costs about 0.16 ms per solve on the development VM; a 2 ms
 * spin after each call saved that on one-iteration QPs (0.891 of the time) but in the closed loop
 * the process was held off the core more often (BENCHMARKS.md "Two threads: the horizon split"). */
#if defined(__GNUC__) && (defined(__unix__) || defined(__APPLE__)) && !defined(__STDC_NO_ATOMICS__)
#define PMPC_HELPER 1
#include <pthread.h>
#include <stdatomic.h>
#include <unistd.h>

#if defined(__x86_64__) || defined(__i386__)
#define CPU_RELAX() __builtin_ia32_pause()
#elif defined(__aarch64__)
#define CPU_RELAX() __asm__ __volatile__("yield")
#else
#define CPU_RELAX() __asm__ __volatile__("" ::: "memory")
#endif

enum { HELPER_IDLE = 0, HELPER_POSTED = 1, HELPER_RUNNING = 2 };
typedef struct {
    _Atomic pid_t started;     /* the process that started the thread (0: none) */
    pthread_t thread;
    pthread_mutex_t busy;      /* held by the call that uses the helper */
    pthread_mutex_t mu;
    pthread_cond_t cv;
    _Atomic long generation;   /* a new job */
    _Atomic int cancel, state, held;  /* state: HELPER_IDLE, HELPER_POSTED (a job not begun) or HELPER_RUNNING */
    lower_job_t *job;
} helper_t;
static helper_t helper;
static pthread_mutex_t helper_start = PTHREAD_MUTEX_INITIALIZER;  /* two first calls at once start one */

static int helper_cancelled(void) { return atomic_load_explicit(&helper.cancel, memory_order_relaxed); }

static void *helper_main(void *arg)
{
    (void)arg;
    long seen = 0;
    for (;;) {
        long g;
        double spin_end = 0.0;
        for (long spins = 0; (g = atomic_load_explicit(&helper.generation, memory_order_acquire)) == seen; ++spins) {
            if ((spins & 255) == 0 && !atomic_load_explicit(&helper.held, memory_order_relaxed)) {
                const double t = monotonic_s();  /* the real clock, also under PMPC_TEST_CLOCK */
                if (spin_end == 0.0) spin_end = t + 50e-6;
                else if (t > spin_end) {
                    pthread_mutex_lock(&helper.mu);
                    while (atomic_load(&helper.generation) == seen) pthread_cond_wait(&helper.cv, &helper.mu);
                    pthread_mutex_unlock(&helper.mu);
                    continue;
                }
            }
            CPU_RELAX();
        }
        seen = g;
        /* the job posted, unless the caller took it back (helper_take_back) before it began; a job
         * posted after that one is the one run here (its pointer is read after the claim) */
        int expect = HELPER_POSTED;
        if (atomic_compare_exchange_strong_explicit(&helper.state, &expect, HELPER_RUNNING, memory_order_acquire,
                                                    memory_order_relaxed)) {
            lower_job_t *j = helper.job;
            j->result = lower_run(j, 1);
            atomic_store_explicit(&helper.state, HELPER_IDLE, memory_order_release);
        }
    }
    return NULL;
}

/* the helper for one call, started if need be; 0 if taken (another thread's call) or not started */
static int helper_acquire(void)
{
    const pid_t pid = getpid();
    if (atomic_load(&helper.started) != pid) {  /* none yet, or the parent's (a forked child has no thread) */
        pthread_mutex_lock(&helper_start);
        if (atomic_load(&helper.started) != pid) {
            helper_t fresh = {0};
            helper = fresh;
            pthread_mutex_init(&helper.busy, NULL);
            pthread_mutex_init(&helper.mu, NULL);
            pthread_cond_init(&helper.cv, NULL);
            atomic_store(&helper.state, HELPER_IDLE);
            pthread_attr_t attr;
            pthread_attr_init(&attr);
            pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
            const int failed = pthread_create(&helper.thread, &attr, helper_main, NULL);
            pthread_attr_destroy(&attr);
            if (!failed) atomic_store(&helper.started, pid);
        }
        pthread_mutex_unlock(&helper_start);
        if (atomic_load(&helper.started) != pid) return 0;
    }
    if (pthread_mutex_trylock(&helper.busy)) return 0;
    atomic_store(&helper.held, 1);
    return 1;
}

static void helper_release(void)
{
    atomic_store(&helper.held, 0);
    pthread_mutex_unlock(&helper.busy);
}

/* give the helper a job (it must be idle) */
static void helper_post(lower_job_t *j)
{
    helper.job = j;
    atomic_store(&helper.cancel, 0);
    atomic_store_explicit(&helper.state, HELPER_POSTED, memory_order_release);
    atomic_fetch_add_explicit(&helper.generation, 1, memory_order_release);
    pthread_mutex_lock(&helper.mu);
    pthread_cond_signal(&helper.cv);
    pthread_mutex_unlock(&helper.mu);
}

/* wait for the helper's job to end (cancel: ask it to stop where it is) */
static void helper_wait(int cancel)
{
    if (cancel) atomic_store(&helper.cancel, 1);
    while (atomic_load_explicit(&helper.state, memory_order_acquire) != HELPER_IDLE) CPU_RELAX();
}

/* end the helper's job: taken back if it has not begun (the helper then never touches it), else
 * waited for */
static void helper_take_back(void)
{
    int expect = HELPER_POSTED;
    if (!atomic_compare_exchange_strong_explicit(&helper.state, &expect, HELPER_IDLE, memory_order_acq_rel,
                                                 memory_order_acquire))
        helper_wait(0);
}
#else
static int helper_cancelled(void) { return 0; }
static int helper_acquire(void) { return 0; }
static void helper_release(void) {}
static void helper_post(lower_job_t *j) { (void)j; }
static void helper_wait(int cancel) { (void)cancel; }
static void helper_take_back(void) {}
#endif

int pmpc_ipm_max_threads(void)
{
#if defined(PMPC_HELPER)
    return 2;
#else
    return 1;
#endif
}

/* A loop of n independent items split in chunks of grain between the caller and the helper
 * (_stage_ipm.h); 1 if the helper was free, 0 if the caller ran every chunk */
int pmpc_ipm_run_chunks(pmpc_ipm_chunk_fn fn, void *ctx, long n, long grain)
{
    if (grain < 1) grain = 1;
    chunks_t c = {.fn = fn, .ctx = ctx, .n = n, .grain = grain, .chunks = n > 0 ? (n + grain - 1) / grain : 0, .taken = 0};
    const int par = c.chunks > 1 && helper_acquire();
    lower_job_t j = {.kind = JOB_CHUNKS, .chunks = &c};
    if (par) helper_post(&j);
    chunks_take(&c, 1);
    if (par) {
        helper_take_back();  /* every chunk is taken: a helper that has not begun has nothing left */
        helper_release();
    }
    return par;
}

/* the lower half's job beside the caller's own half (whose result is mine: 0, 2 or ABANDONED);
 * returns the job's */
static int lower_beside(lower_job_t *j, int posted, int mine)
{
    if (posted) {
        helper_wait(mine != 0);
        return j->result;
    }
    return mine ? mine : lower_run(j, 0);
}

/* The factorisation sweep (and, with_first, stage 0's backward substitution): the whole horizon
 * (factor_whole), or a split's halves and their coupling system. 0, 2, 3 or ABANDONED. */
static int factor_predict(fact_t *f, split_t *sp, iter_t *s, const double *H, const double *g, const double *A,
                          const double *B, const double *ct, double rs, const int *eidx, double *pvec, double *pck,
                          double *esn, costate_t *cs, double *pi, double *nu, int with_first, double abandon_at)
{
    if (!sp->m) return factor_whole(f, s, H, g, A, B, ct, rs, eidx, pvec, pck, esn, cs, pi, nu, with_first, abandon_at);
    if (cs->pending)
        for (int j = 0; j < NE; ++j) nu[j] += cs->api * (cs->nu[j] - nu[j]);
    lower_job_t j = {.kind = JOB_FACTOR, .sp = sp, .s = s, .H = H, .g = g, .A = A, .B = B, .ct = ct, .rs = rs, .pck = pck,
                     .cs = cs, .pi = pi, .abandon_at = abandon_at};
    if (sp->par) helper_post(&j);
    const int r = factor_range(f, s, H, g, A, B, ct, rs, eidx, pvec, pck, esn, cs, cs->nu, pi, sp->m, f->N, NE, abandon_at, 0);
    const int rl = lower_beside(&j, sp->par, r);
    if (r == 2 || rl == 2) return 2;
    if (r == ABANDONED || rl == ABANDONED) {
        /* the lower half's costates, where it has not begun (it applies them itself when it stops) */
        if (!sp->par && r == ABANDONED && cs->pending)
            for (long k = sp->m - 1; k >= 0; --k) costate_stage(&sp->f, sp->pvec, s->dv, cs->api, cs->nul, NX, k, pi);
        cs->pending = 0;
        return ABANDONED;
    }
    cs->pending = 0;
    if (with_first) first_back_lower(&sp->f, s, H, g, A, B, ct, rs, sp->pvec, pck, sp->esn);
    return coupling_factor(f, sp);
}

/* the forward sweeps of a split's halves, their ratio tests merged into *r; 0, or ABANDONED */
static int forward_split(const fact_t *f, split_t *sp, iter_t *s, const double *A, const double *B, const double *ct,
                         double rs, const double *nu, const double *nul, int corrector, double smu, ratio_t *r,
                         double abandon_at)
{
    lower_job_t j = {.kind = JOB_FORWARD, .sp = sp, .s = s, .A = A, .B = B, .ct = ct, .rs = rs, .nuv = nul,
                     .corrector = corrector, .smu = smu, .r = *r, .abandon_at = abandon_at};
    if (sp->par) helper_post(&j);
    ratio_t ru = *r;
    const int e = forward_range(f, s, A, B, ct, rs, nu, sp->xi, sp->m, f->N, NE, corrector, smu, &ru, abandon_at, 0);
    if (lower_beside(&j, sp->par, e) || e) return ABANDONED;
    r->ap = dmin(j.r.ap, ru.ap);
    r->ad = dmin(j.r.ad, ru.ad);
    r->s_tdl = j.r.s_tdl + ru.s_tdl;
    r->s_ldt = j.r.s_ldt + ru.s_ldt;
    r->s_dd = j.r.s_dd + ru.s_dd;
    return 0;
}

/* the corrector's backward substitution of a split's halves; 0, or ABANDONED */
static int correct_split(const fact_t *f, split_t *sp, iter_t *s, const double *A, const double *B, const double *ct,
                         double rs, double smu, double *pvec, double *pck, double *esn, double abandon_at)
{
    lower_job_t j = {.kind = JOB_CORRECT, .sp = sp, .s = s, .A = A, .B = B, .ct = ct, .rs = rs, .pck = pck, .smu = smu,
                     .abandon_at = abandon_at};
    if (sp->par) helper_post(&j);
    const int e = correct_range(f, s, A, B, ct, rs, smu, pvec, pck, esn, sp->m, f->N, NE, abandon_at, 0);
    return (lower_beside(&j, sp->par, e) || e) ? ABANDONED : 0;
}

/* all the last step's costates (and the terminal multiplier), where not applied yet */
static void costates(const fact_t *f, split_t *sp, const double *pvec, iter_t *s, costate_t *cs, double *pi, double *nu)
{
    if (!cs->pending) return;
    lower_job_t j = {.kind = JOB_COSTATES, .sp = sp, .s = s, .cs = cs, .pi = pi};
    if (sp->m && sp->par) helper_post(&j);
    for (long k = sp->m; k < f->N; ++k) costate_stage(f, pvec, s->dv, cs->api, cs->nu, NE, k, pi);
    if (sp->m) lower_beside(&j, sp->par, 0);
    for (int j = 0; j < NE; ++j) nu[j] += cs->api * (cs->nu[j] - nu[j]);
    cs->pending = 0;
}

/* the step (update_range) of both halves; the sum of t lambda */
static double update_all(split_t *sp, iter_t *s, long nv, double ap, double ad, double rs, double smu)
{
    if (!sp->m) return update_range(s, 0, nv, ap, ad, rs, smu);
    lower_job_t j = {.kind = JOB_UPDATE, .sp = sp, .s = s, .rs = rs, .smu = smu, .ap = ap, .ad = ad};
    if (sp->par) helper_post(&j);
    const double upper = update_range(s, sp->m * NS, nv, ap, ad, rs, smu);
    lower_beside(&j, sp->par, 0);
    return j.out + upper;
}

/* the exact residuals (residuals_range) of both halves; their max */
static double residuals_all(split_t *sp, long N, const double *A, const double *B, const double *c, const double *lb,
                            const double *ub, const double *e, const int *eidx, iter_t *s, double *ct, double *et,
                            int with_first)
{
    if (!sp->m) return residuals_range(N, A, B, c, lb, ub, e, eidx, s, ct, et, with_first, 0, N + 1);
    lower_job_t j = {.kind = JOB_RESIDUALS, .sp = sp, .s = s, .A = A, .B = B, .c = c, .lb = lb, .ub = ub, .e = e,
                     .eidx = eidx, .ctw = ct, .et = et, .with_first = with_first};
    if (sp->par) helper_post(&j);
    const double upper = residuals_range(N, A, B, c, lb, ub, e, eidx, s, ct, et, with_first, sp->m, N + 1);
    lower_beside(&j, sp->par, 0);
    return (isnan(upper) || isnan(j.out)) ? NAN : dmax(upper, j.out);
}

/* the stationarity (stationarity_range) of both halves; its max */
static double stationarity_all(split_t *sp, long N, const double *H, const double *g, iter_t *s, const double *A,
                               const double *B, const int *eidx, double *pi, const double *nu, int fix)
{
    if (!sp->m) return stationarity_range(N, H, g, s->v, A, B, eidx, s->ll, s->lu, pi, nu, s->bm, fix, 0, N + 1);
    lower_job_t j = {.kind = JOB_STATIONARITY, .sp = sp, .s = s, .H = H, .g = g, .A = A, .B = B, .eidx = eidx,
                     .ll = s->ll, .lu = s->lu, .pi = pi, .nu = nu, .fix = fix};
    if (sp->par) helper_post(&j);
    const double upper = stationarity_range(N, H, g, s->v, A, B, eidx, s->ll, s->lu, pi, nu, s->bm, fix, sp->m, N + 1);
    lower_beside(&j, sp->par, 0);
    return (isnan(upper) || isnan(j.out)) ? NAN : dmax(upper, j.out);
}

/* the dynamics residual of interval k (into ct_k), and r raised to its max. Not inlined: a solve and a
 * feedback (which computes the first interval's alone) must run the same instructions, since the
 * compiler may fuse multiply-adds differently in each inlined copy. */
static PMPC_NOINLINE double dynamics_residual(long k, const double *A, const double *B, const double *c, const double *v,
                                            double *ct, double r)
{
    const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *vk = v + k * NS;
    double t[NX];
    for (int i = 0; i < NX; ++i) t[i] = c[k * NX + i] - vk[NS + i];
    mac(t, NX, 1, Ak, NX, NX, vk, NX);
    mac(t, NX, 1, Bk, NX, NU, vk + NX, NU);
    for (int i = 0; i < NX; ++i) {
        ct[k * NX + i] = t[i];
        r = dmax(r, fabs(t[i]));
    }
    return r;
}

/* exact residuals of the primal iterate: bounds (rl, ru), dynamics (ct), terminal (et); their max
 * (without the first interval's, which depends on s_0, if with_first is 0) */
static double residuals_range(long N, const double *A, const double *B, const double *c, const double *lb,
                              const double *ub, const double *e, const int *eidx, const iter_t *s, double *ct, double *et,
                              int with_first, long k0, long k1)
{
    /* stages k0 .. k1 - 1: their variables and intervals; the terminal stage's where k1 = N + 1 */
    const long nv = nv_of(N), i1 = k1 > N ? nv : k1 * NS;
    const double *v = s->v;
    double r = 0.0;
    for (long i = k0 * NS; i < i1; ++i) {
        const unsigned char b = s->bm[i];
        s->rl[i] = (b & 1) ? v[i] - lb[i] - s->tl[i] + ((b & 4) ? s->sg[i] : 0.0) : 0.0;
        s->ru[i] = (b & 2) ? ub[i] - v[i] - s->tu[i] + ((b & 8) ? s->sg[nv + i] : 0.0) : 0.0;
        r = dmax(r, dmax(fabs(s->rl[i]), fabs(s->ru[i])));
    }
    for (long k = (with_first || k0 > 0) ? k0 : 1; k < (k1 > N ? N : k1); ++k) r = dynamics_residual(k, A, B, c, v, ct, r);
    if (k1 > N)
        for (int j = 0; j < NE; ++j) {
            et[j] = e[j] - v[N * NS + eidx[j]];
            r = dmax(r, fabs(et[j]));
        }
    return r;
}


/* max |H v + g - ll + lu + C' pi| over the free variables (s_0 excluded). A fixed variable (lb = ub,
 * bit 4 of the mask) is an equality: its row holds for the multiplier difference lu - ll alone, which
 * the interior point leaves to drift (both multipliers grow while their slacks vanish), so it is not
 * counted; with fix nonzero its multipliers are set from its row instead (ll, lu >= 0, one of them 0). */
static double stationarity_range(long N, const double *H, const double *g, const double *v, const double *A,
                                 const double *B, const int *eidx, double *ll, double *lu, const double *pi,
                                 const double *nu, const unsigned char *bm, int fix, long k0, long k1)
{
    double r = 0.0;
    for (long k = k0; k < k1; ++k) {
        const int ns = k < N ? NS : NX;
        const double *p1 = pi + k * NX;
        const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU;
        double hv[NS], cp[NS] = {0.0};
        for (int i = 0; i < ns; ++i) hv[i] = g[k * NS + i];
        mac(hv, ns, 1, H + k * NS * NS, ns, ns, v + k * NS, ns);
        if (k < N) {  /* the dynamics' columns: A_k' pi_k, B_k' pi_k */
            tmac(cp, NX, Ak, NX, NX, p1);
            tmac(cp + NX, NU, Bk, NX, NX, p1);
        }
        for (int i = 0; i < ns; ++i) {
            long ii = k * NS + i;
            double t = hv[i] - ll[ii] + lu[ii] + cp[i];
            if (k > 0 && i < NX) t -= pi[(k - 1) * NX + i];
            if (k == N) for (int j = 0; j < NE; ++j) if (eidx[j] == i) t += nu[j];
            if (bm[ii] & 16) {
                if (fix) {
                    const double rest = t + ll[ii] - lu[ii]; /* the row without the multipliers */
                    ll[ii] = dmax(rest, 0.0);
                    lu[ii] = dmax(-rest, 0.0);
                }
                continue;
            }
            if (k > 0 || i >= NX) r = dmax(r, fabs(t));
        }
    }
    return r;
}


/* max over the soft bounds of |zq sg + zl - lambda - sm| / max(1, zl): the slacks' stationarity,
 * relative to their weight */
static double soft_stationarity(const iter_t *s)
{
    double r = 0.0;
    for (long i = 0; i < s->nv; ++i) {
        const unsigned char b = s->bm[i];
        if (!(b & 12)) continue;
        for (int side = 0; side < 2; ++side) {
            if (!(b & (4 << side))) continue;
            const long j = side ? s->nv + i : i;
            const double l = side ? s->lu[i] : s->ll[i];
            r = dmax(r, fabs(s->zq[i] * s->sg[j] + s->zl[i] - l - s->sm[j]) / dmax(1.0, s->zl[i]));
        }
    }
    return r;
}

/* The start of a soft bound whose distance (v - lb or ub - v) is gap: the slack's multiplier from
 * the slack's stationarity (zl - lambda, floored), the slack the violation plus a floor that gives
 * sg sm = tfloor lam_min, the bound's slack from them. Returns sg sm. */
static double soft_start(iter_t *s, long i, long j, double gap, double tfloor, double lam_min, double lambda, double *t)
{
    s->sm[j] = dmax(s->zl[i] - lambda, lam_min);
    s->sg[j] = dmax(-gap, 0.0) + tfloor * lam_min / s->sm[j];
    *t = dmax(gap + s->sg[j], tfloor);
    return s->sg[j] * s->sm[j];
}

/* The set-up of entries lo .. hi-1 of the N-stage QP: which bounds exist (not for s_0, which is
 * fixed, nor the fixed terminal entries), zero-width boxes (lb = ub: equalities, see stationarity),
 * soft bounds (where a bound exists and the entry has a linear weight), the largest gradient entry
 * but s_0's (from 1), and the slacks and bound multipliers' start (the slack floors relative to the
 * width of the box, or 1 for a one-sided bound; the multipliers floored). s->v holds s_0 and the
 * primal start, s->ll and s->lu the warm start. */
static void setup_range(iter_t *s, long N, const double *g, const double *lb, const double *ub, const int *eidx,
                        const pmpc_ipm_settings *st, long lo, long hi, setup_t *out)
{
    const double big = st->infinity, t_min = st->slack_min, lam_min = st->multiplier_min;
    const double width_min = st->slack_width_min, width_max = st->slack_width_max;
    const long nv = s->nv;
    const double *v = s->v;
    unsigned char *bm = (unsigned char *)s->bm;  /* the set-up is its one writer (the iterations read it) */
    setup_t r = {0, 0, 0, 1.0, 0.0};
    for (long i = lo; i < hi; ++i) bm[i] = (unsigned char)((lb[i] > -big && i >= NX) | ((ub[i] < big && i >= NX) << 1));
    for (int j = 0; j < NE; ++j)
        if (N * NS + eidx[j] >= lo && N * NS + eidx[j] < hi) bm[N * NS + eidx[j]] = 0;
    for (long i = lo > NX ? lo : NX; i < hi; ++i)
        if (bm[i] == 3 && ub[i] == lb[i]) {
            bm[i] |= 16;
            r.fixed = 1;
        }
    if (s->zl && s->zq)
        for (long i = lo; i < hi; ++i)
            if ((bm[i] & 3) && !(bm[i] & 16) && s->zl[i] > 0.0) {
                bm[i] |= (unsigned char)((bm[i] & 3) << 2);
                r.soft = 1;
            }
    for (long i = lo > NX ? lo : NX; i < hi; ++i) r.gscale = dmax(r.gscale, fabs(g[i]));
    for (long i = lo; i < hi; ++i) {
        const unsigned char b = bm[i];
        double width = (b == 3) ? dmax(dmin(ub[i] - lb[i], width_max), width_min) : 1.0;
        double tfloor = t_min * width;
        if (b & 1) {
            ++r.ncon;
            s->ll[i] = dmax(s->ll[i], lam_min);
            if (b & 4) {
                r.tlsum += soft_start(s, i, i, v[i] - lb[i], tfloor, lam_min, s->ll[i], &s->tl[i]);
                ++r.ncon;
            } else s->tl[i] = dmax(v[i] - lb[i], tfloor);
            r.tlsum += s->tl[i] * s->ll[i];
        } else { s->tl[i] = 1.0; s->ll[i] = 0.0; }
        if (b & 2) {
            ++r.ncon;
            s->lu[i] = dmax(s->lu[i], lam_min);
            if (b & 8) {
                r.tlsum += soft_start(s, i, nv + i, ub[i] - v[i], tfloor, lam_min, s->lu[i], &s->tu[i]);
                ++r.ncon;
            } else s->tu[i] = dmax(ub[i] - v[i], tfloor);
            r.tlsum += s->tu[i] * s->lu[i];
        } else { s->tu[i] = 1.0; s->lu[i] = 0.0; }
    }
    *out = r;
}

/* the set-up (setup_range) of both halves */
static setup_t setup_all(split_t *sp, iter_t *s, long N, const double *g, const double *lb, const double *ub,
                         const int *eidx, const pmpc_ipm_settings *st)
{
    setup_t upper;
    if (!sp->m) {
        setup_range(s, N, g, lb, ub, eidx, st, 0, s->nv, &upper);
        return upper;
    }
    lower_job_t j = {.kind = JOB_SETUP, .sp = sp, .s = s, .g = g, .lb = lb, .ub = ub, .eidx = eidx, .st = st};
    if (sp->par) helper_post(&j);
    setup_range(s, N, g, lb, ub, eidx, st, sp->m * NS, s->nv, &upper);
    lower_beside(&j, sp->par, 0);
    setup_t r = {j.su.fixed | upper.fixed, j.su.soft | upper.soft, j.su.ncon + upper.ncon, dmax(j.su.gscale, upper.gscale),
                 j.su.tlsum + upper.tlsum};
    return r;
}

/* what a call did, into info (which may be NULL) */
static void report(pmpc_ipm_info *info, int iterations, int status, double mu, double stationarity, double residual,
                   double gradient_scale, long constraints, double initial_residual, double last_iteration_end,
                   double abandoned_at)
{
    if (!info) return;
    info->factorisation_left = 0;
    info->abandoned_at = abandoned_at;
    info->iterations = iterations;
    info->status = status;
    info->mu = mu;
    info->stationarity = stationarity;
    info->residual = residual;
    info->gradient_scale = gradient_scale;
    info->constraints = constraints;
    info->initial_residual = initial_residual;
    info->last_iteration_end = last_iteration_end;
}

/* Solve the QP (the arrays and their sizes: _stage_ipm.h). In: H, g, A, B, c, lb, ub, d0, eidx/e, the
 * bound multipliers' warm start lam (2 nv: lower then upper, floored at multiplier_min); the primal
 * start is v on entry with s_0 = d0. Settings: tol for the residuals of the equalities and bounds,
 * optimality_tol for complementarity (mean t lambda) and stationarity (relative to the largest
 * gradient entry). Out: v, lam, pi (N NX costates), nu (NE), info; returns the pmpc_ipm_status:
 * converged, iteration limit, Fuu not positive definite, terminal Schur complement not positive
 * definite, not finite, infeasible (multipliers diverge), stalled (stall_iterations primal steps
 * below stall_step in a row with the residuals above tol: infeasible or nearly so).
 *
 * One iteration is four sweeps over the stages and one pass over the variables: the predictor's
 * factorisation and backward substitution (one sweep), its forward substitution with the affine
 * step lengths, the corrector's backward and forward substitutions (the latter with the step
 * lengths), and the update. The linear residuals (bounds, dynamics, terminal) of the primal
 * iterate shrink by exactly (1 - alpha_primal) per step, so they are tracked by one scale factor
 * and recomputed from scratch only before convergence is declared. */
static int ipm(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
               const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
               const double *d0, const int *eidx, const double *e,
               double *v, double *lam, double *pi, double *nu,
               const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work, int phase)
{
    const long nv = nv_of(N);
    const double tol = settings->tol;
    const int max_iter = settings->max_iter;
    const int verbose = settings->verbose != 0, split = settings->split_steps != 0;
    const double tol_opt = settings->optimality_tol;
    const double time_limit = settings->time_limit;
    TEST_CLOCK_START();
    const double t_start = now_s();
    double t_iterations = 0.0; /* when the first iteration began */
    double t_last_end = 0.0;   /* when the last iteration ended, from t_start */
    double t_first_end = 0.0;  /* when the first iteration ended, from t_start */
    int first_centred = 0;     /* the first iteration was a centred step (settings->centred_first): the mean
                                  of an iteration, which the time limits and the next estimate take, is then
                                  of the iterations after it (see mean_iteration) */
    double t_abandoned = 0.0;  /* when an iteration past the time limit was given up, from t_start (0: none) */
    double t_begun = 0.0;      /* when the last iteration began (absolute) */
    fact_t f;
    iter_t s;
    double *w = work;
    f.N = N;
    f.P = w; w += (N + 1) * SZ_P;
    f.Pi = w; w += (N + 1) * SZ_PI;
    f.K = w; w += N * SZ_K;
    f.L = w; w += N * SZ_L;
    f.G = w; w += N * SZ_G;
    f.S = w; w += NE * NE + 8;
    s.v = v;
    s.ll = lam;
    s.lu = lam + nv;
    s.tl = w; w += nv;
    s.tu = w; w += nv;
    s.rl = w; w += nv;
    s.ru = w; w += nv;
    s.itl = w; w += nv;
    s.itu = w; w += nv;
    s.al = w; w += nv;
    s.au = w; w += nv;
    s.q = w; w += nv;
    s.dv = w; w += nv;
    s.nv = nv;
    s.csmu = 0.0;
    s.zl = soft_linear;
    s.zq = soft_quadratic;
    s.sg = w; w += 2 * nv;
    s.sm = w; w += 2 * nv;
    s.isg = w; w += 2 * nv;
    s.sa = w; w += 2 * nv;
    s.ifs = w; w += 2 * nv;
    s.cz = w; w += 2 * nv;
    double *ct = w; w += (N + 1) * NX;
    double *pvec = w; w += (N + 1) * NX;
    double *pck = w; w += (N + 1) * NX;
    unsigned char *bm = (unsigned char *)w; w += nv / 8 + 1;
    s.bm = bm;
    /* the horizon split's arrays (threads = 2) */
    split_t sp;
    sp.m = 0;
    sp.par = 0;
    if (split_at(N) >= 1) {
        const long m = split_at(N);
        double *sw = w;
        sp.f.N = N;
        sp.pvec = sw; sw += (m + 1) * NX;
        sp.f.P = sw; sw += (m + 1) * SZ_P;
        sp.f.Pi = sw; sw += (m + 1) * NX * NX;
        sp.f.G = sw; sw += m * NU * NX;
        sp.f.S = sw; sw += NX * NX;
        sp.lu = sw; sw += 2 * NC * NC;
        sp.piv = (int *)sw;
        sp.f.K = f.K;
        sp.f.L = f.L;
    }
    w += split_work(N);
    prep_t *pr = (prep_t *)w;
    double et[NE > 0 ? NE : 1], esn[NE > 0 ? NE : 1], ets[NE > 0 ? NE : 1], nua[NE > 0 ? NE : 1], nual[NX];
    int fixed = 0, soft = 0;
    long ncon = 0;
    double gscale = 1.0, tlsum = 0.0, res_eq, res_zero = NAN;
    const int ahead = phase == PHASE_PREPARE ? settings->ahead_iterations : 0;
    const double ahead_seconds = (isfinite(pr->iteration_seconds) && pr->iteration_seconds > 0.0) ? pr->iteration_seconds : 0.0;
    const double fact_seconds = (phase == PHASE_PREPARE && isfinite(pr->fact_seconds) && pr->fact_seconds > 0.0) ? pr->fact_seconds : 0.0;
    /* An iteration still running when the clock passes this is given up (a preparation's: before the
     * factorisation it leaves, timed by the last one): its start's iterate, multipliers and costates
     * are the result, as if it had not been begun. The check before each iteration uses the mean
     * iteration time; this bounds what an iteration longer than the mean can add. Not the first
     * iteration of a solve or feedback, which has no mean to be checked against and is the one that
     * takes d0 in: given up, a step on a machine too slow for one iteration in its limit would never
     * take its measurement in (on the arm at N = 1750 with a 5 ms deadline in a slow stretch every
     * step after the first ended on the deadline, BENCHMARKS.md "Giving up an iteration at the limit").
     * A preparation's iterations ahead can all be given up (the feedback takes their work on). */
    const double abandon_at = time_limit > 0.0 ? t_start + time_limit - fact_seconds : INFINITY;
    int prep_status = 0;
    if (phase == PHASE_FEEDBACK) {
        /* the set-up is the preparation's; only s_0 and the first interval's residual are new */
        if (pr->magic != PREP_MAGIC || pr->N != N) {
            report(info, 0, PMPC_IPM_NOT_PREPARED, 0.0, -1.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0);
            return PMPC_IPM_NOT_PREPARED;
        }
        pr->magic = 0; /* a preparation serves one feedback */
        sp.m = pr->split_m;
        if (sp.m) sp.par = helper_acquire();
        fixed = pr->fixed;
        soft = pr->soft;
        ncon = pr->ncon;
        gscale = pr->gscale;
        tlsum = pr->tlsum;
        for (int j = 0; j < NE; ++j) et[j] = pr->et[j];
        for (int i = 0; i < NX; ++i) v[i] = d0[i];
        const double r0 = dynamics_residual(0, A, B, c, v, ct, 0.0);
        res_eq = (isnan(r0) || isnan(pr->res_rest)) ? NAN : dmax(r0, pr->res_rest);
        if (pr->ahead > 0) {
            /* the iterations ahead moved the iterate: the QP's initial residual is the zero step's, whose
             * first interval has the residual c_0 + A_0 d0 */
            double t[NX];
            for (int i = 0; i < NX; ++i) t[i] = c[i];
            mac(t, NX, 1, A, NX, NX, d0, NX);
            double r = pr->res_start_rest;
            for (int i = 0; i < NX; ++i) r = (isnan(t[i]) || isnan(r)) ? NAN : dmax(r, fabs(t[i]));
            res_zero = r;
        }
    } else {
    if (settings->threads > 1) sp.m = split_at(N);
    if (sp.m) sp.par = helper_acquire();
    /* a preparation does not know s_0: it enters through first_back and the first interval's residual;
     * its iterations ahead take the predicted s_0 (d0 if given, else 0) */
    for (int i = 0; i < NX; ++i) v[i] = phase != PHASE_PREPARE ? d0[i] : (ahead > 0 && d0) ? d0[i] : 0.0;
    const setup_t su = setup_all(&sp, &s, N, g, lb, ub, eidx, settings);
    fixed = su.fixed;
    soft = su.soft;
    ncon = su.ncon;
    gscale = su.gscale;
    tlsum = su.tlsum;
    res_eq = residuals_all(&sp, N, A, B, c, lb, ub, e, eidx, &s, ct, et, phase == PHASE_SOLVE);
    }
    /* the zero step's residual without the first interval (a preparation's), then the iterations
     * ahead's with it, at the predicted s_0 */
    const double res_rest0 = res_eq;
    if (ahead > 0) res_eq = dynamics_residual(0, A, B, c, v, ct, res_eq);
    /* the costates start at zero, but after iterations ahead, where they are the preparation's (its
     * last factorisation applied them): the first step then moves them by its dual length too */
    const int costates_kept = phase == PHASE_FEEDBACK && pr->ahead > 0;
    if (!costates_kept) {
        for (long i = 0; i < N * NX; ++i) pi[i] = 0.0;
        for (int j = 0; j < NE; ++j) nu[j] = 0.0;
    }
    int status = PMPC_IPM_MAX_ITER, it = 0, exact = 1, stalled = 0;
    costate_t cst = {0, 1.0, {0.0}, {0.0}};
    double rs = 1.0; /* the true linear residuals are rs * (rl, ru, ct, et) */
    double mu = ncon > 0 ? tlsum / ncon : 0.0, res_stat = -1.0;
    const double mu_start = dmax(mu, settings->mu_start_min), res_start = isnan(res_zero) ? res_eq : res_zero;
    if (phase == PHASE_PREPARE && ahead <= 0) goto prepare_end;
    for (it = 0;; ++it) {
        res_stat = -1.0;
        if (phase == PHASE_PREPARE) {
            /* the iterations ahead, at the predicted state s_0 = 0: no stationarity check (the feedback's) */
            if (it >= ahead || (it > 0 && mu <= tol_opt && res_eq <= tol)) break;
            if (!(isfinite(mu) && isfinite(res_eq))) { prep_status = PMPC_IPM_NOT_FINITE; break; }
            if (mu > settings->divergence_factor * mu_start && res_eq > tol) { prep_status = PMPC_IPM_INFEASIBLE; break; }
            if (stalled >= settings->stall_iterations) { prep_status = PMPC_IPM_STALLED; break; }
            /* stop before an iteration that, with the factorisation after it, would pass the limit (the
             * first one's cost: the last preparation's mean; the factorisation's: the last one's) */
            const double t = now_s();
            if (it == 0) t_iterations = t;
            t_begun = t;
            const double mean = it > 0 ? mean_iteration(t - t_iterations, t - t_start - t_first_end, it, first_centred, ahead_seconds)
                                       : ahead_seconds;
            if (time_limit > 0.0 && t - t_start + mean + (fact_seconds > 0.0 ? fact_seconds : mean) > time_limit) break;
        } else if (it > 0 && mu <= tol_opt && res_eq <= tol) {
            if (!exact) {
                /* confirm with the residuals computed from scratch */
                res_eq = residuals_all(&sp, N, A, B, c, lb, ub, e, eidx, &s, ct, et, 1);
                rs = 1.0;
                exact = 1;
            }
            if (res_eq <= tol) {
                costates(&f, &sp, pvec, &s, &cst, pi, nu);
                res_stat = stationarity_all(&sp, N, H, g, &s, A, B, eidx, pi, nu, 0);
                if (soft) res_stat = dmax(res_stat, soft_stationarity(&s) * gscale);
            }
        } else if (it >= max_iter) {
            costates(&f, &sp, pvec, &s, &cst, pi, nu);
            res_stat = stationarity_all(&sp, N, H, g, &s, A, B, eidx, pi, nu, 0);
            if (soft) res_stat = dmax(res_stat, soft_stationarity(&s) * gscale);
        }
        if (verbose) fprintf(stderr, "ipm %3d mu %.3e res_eq %.3e res_stat %.3e\n", it, mu, res_eq, res_stat);
        if (!(isfinite(mu) && isfinite(res_eq) && isfinite(res_stat))) { status = PMPC_IPM_NOT_FINITE; break; }
        if (res_stat >= 0.0 && res_stat <= tol_opt * gscale && mu <= tol_opt && res_eq <= tol) { status = PMPC_IPM_CONVERGED; break; }
        if (it >= max_iter) { status = PMPC_IPM_MAX_ITER; break; }
        /* multipliers growing without bound while the residuals stay: no feasible point */
        if (mu > settings->divergence_factor * mu_start && res_eq > tol) { status = PMPC_IPM_INFEASIBLE; break; }
        if (stalled >= settings->stall_iterations) { status = PMPC_IPM_STALLED; break; }
        if (time_limit > 0.0 && phase != PHASE_PREPARE) {
            /* stop before an iteration that would end after the limit (its cost: the mean so far) */
            const double t = now_s();
            /* a feedback's first iteration was partly done by the preparation: count its time too */
            if (it == 0) t_iterations = phase == PHASE_FEEDBACK ? t - pr->seconds : t;
            const double mean = it > 0 ? mean_iteration(t - t_iterations, t - t_start - t_first_end, it, first_centred, ahead_seconds)
                                       : 0.0;
            if (t - t_start + mean > time_limit) { status = PMPC_IPM_TIME_LIMIT; break; }
        }

        const double give_up_at = (it > 0 || phase == PHASE_PREPARE) ? abandon_at : INFINITY;
        /* a centred step (settings->centred_first) in a call's first iteration; a feedback's first is
         * its preparation's choice, whose factorisation it finishes */
        s.csmu = it > 0 ? 0.0 : phase == PHASE_FEEDBACK ? pr->csmu : centred_target(settings, soft, mu, tol_opt);
        const int centred = s.csmu > 0.0;
        int fs;
        if (it == 0 && phase == PHASE_FEEDBACK && pr->factored) {
            fs = pr->status;
            if (!fs) {
                for (int j = 0; j < NE; ++j) esn[j] = pr->esn[j];
                if (sp.m) {
                    for (int i = 0; i < NX; ++i) sp.esn[i] = pr->esnl[i];
                    first_back_lower(&sp.f, &s, H, g, A, B, ct, rs, sp.pvec, pck, sp.esn);
                } else first_back(&f, &s, H, g, A, B, ct, rs, pvec, pck, esn);
            }
        } else fs = factor_predict(&f, &sp, &s, H, g, A, B, ct, rs, eidx, pvec, pck, esn, &cst, pi, nu, 1, give_up_at);
        if (fs == ABANDONED) goto abandon;
        if (fs) { status = prep_status = fs; break; }
        for (int j = 0; j < NE; ++j) {
            ets[j] = rs * et[j];
            nua[j] = esn[j] - ets[j];
        }
        if (sp.m) coupling_solve(&f, &sp, esn, pvec, ets, nua, nual);
        else if (NE > 0) chol_solve(f.S, NE, nua, 1);
        double smu, sigma = 0.0;
        if (centred) {
            /* the centred step is the factorisation sweep's solution: its target is in the right-hand side */
            smu = s.csmu;
            for (int j = 0; j < NE; ++j) cst.nu[j] = nua[j];
            if (sp.m)
                for (int i = 0; i < NX; ++i) cst.nul[i] = nual[i];
        } else {
            /* affine step: lengths, and the complementarity it would reach (for the centring) */
            ratio_t ra = {1.0, 1.0, 0.0, 0.0, 0.0};
            if (sp.m ? forward_split(&f, &sp, &s, A, B, ct, rs, nua, nual, 0, 0.0, &ra, give_up_at)
                     : forward(&f, &s, A, B, ct, rs, nua, 0, 0.0, &ra, give_up_at)) goto abandon;
            if (!split) ra.ap = ra.ad = dmin(ra.ap, ra.ad);
            /* the centring from the complementarity of the affine step, taken with the shorter of its two
             * lengths: with the primal length 3e-4 and the dual 0.999 the split lengths predicted a
             * complementarity near zero, the centring vanished and the QP took 20 iterations instead of 8 */
            const double am = dmin(ra.ap, ra.ad);
            const double mu_aff = ncon > 0 ? (tlsum + am * (ra.s_tdl + ra.s_ldt) + am * am * ra.s_dd) / ncon : 0.0;
            sigma = mu > 0 ? pow(dmax(mu_aff, 0.0) / mu, settings->centering_exponent) : 0.0;
            if (sigma > settings->centering_max) sigma = settings->centering_max;
            /* do not drive complementarity far below the tolerance: the barrier Hessian would blow up */
            smu = dmax(sigma * mu, dmin(mu, settings->mu_target_fraction * tol_opt));
            if (sp.m ? correct_split(&f, &sp, &s, A, B, ct, rs, smu, pvec, pck, esn, give_up_at)
                     : correct_backward(&f, &s, A, B, ct, rs, smu, pvec, pck, esn, give_up_at)) goto abandon;
            for (int j = 0; j < NE; ++j) cst.nu[j] = esn[j] - ets[j];
            if (sp.m) coupling_solve(&f, &sp, esn, pvec, ets, cst.nu, cst.nul);
            else if (NE > 0) chol_solve(f.S, NE, cst.nu, 1);
        }
        /* fraction to the boundary; 0.9 rather than 0.99 while mu > 0.01: over 47 real-time QPs of the
         * arm's closed loop 294 iterations (the longest 9) against 305 before both changes and 311
         * (the longest 14) with the centring change alone. The lengths are min(1, tau alpha_max) with
         * alpha_max the longest step to the boundary, searched up to 1 / tau: a step that stays far
         * inside is taken in full (the ratio test from 1 capped every step at tau, so a real-time QP's
         * gaps shrank at most tenfold per iteration while mu > 0.1) */
        const double tau = dmax(settings->boundary_fraction_min, 1.0 - mu);
        ratio_t rc = {1.0 / tau, 1.0 / tau, 0.0, 0.0, 0.0};
        const int corrector = centred ? 2 : 1;
        if (sp.m ? forward_split(&f, &sp, &s, A, B, ct, rs, cst.nu, cst.nul, corrector, smu, &rc, give_up_at)
                 : forward(&f, &s, A, B, ct, rs, cst.nu, corrector, smu, &rc, give_up_at)) goto abandon;
        double ap = dmin(1.0, tau * rc.ap), ad = dmin(1.0, tau * rc.ad);
        if (!split) ap = ad = dmin(ap, ad);
        if (verbose) fprintf(stderr, "    sigma %.2e alpha primal %.3e dual %.3e\n", sigma, ap, ad);
        /* a primal iterate that cannot move (steps below stall_step stall_iterations times in a row)
         * while the residuals stay: measured on the arm's infeasible QPs, which otherwise take 20-30
         * iterations */
        stalled = (ap < settings->stall_step && res_eq > tol) ? stalled + 1 : 0;
        tlsum = update_all(&sp, &s, nv, ap, ad, rs, smu);
        mu = ncon > 0 ? tlsum / ncon : 0.0;
        /* the first iteration's costates: the full-step values (there is no previous estimate, but after
         * iterations ahead) */
        cst.pending = 1;
        cst.api = (it == 0 && !costates_kept) ? 1.0 : ad;
        rs *= 1.0 - ap;
        res_eq *= 1.0 - ap;
        exact = 0;
        t_last_end = now_s() - t_start;
        if (it == 0) {
            t_first_end = t_last_end;
            first_centred = centred;
        }
        continue;
    abandon:
        /* the iterate is still the last iteration's (update is the one writer of v, lam and the
         * slacks); the last step's costates were applied before the factorisation sweep was left */
        t_abandoned = now_s() - t_start;
        status = PMPC_IPM_TIME_LIMIT;
        break;
    }
prepare_end:
    if (phase == PHASE_PREPARE) {
        /* what the feedback needs: the factorisation sweep at the iterate, all but stage 0's backward
         * substitution (after iterations ahead, from the exact residuals, so that rs = 1 again) */
        int fs = prep_status, left = 0;
        pr->seconds = 0.0;
        pr->csmu = 0.0;
        if (!fs) {
            if (it > 0) {
                res_eq = residuals_all(&sp, N, A, B, c, lb, ub, e, eidx, &s, ct, et, 0);
                rs = 1.0;
                if (!first_centred || it > 1)  /* a centred step alone is no estimate of the next (Mehrotra's) */
                    pr->iteration_seconds = mean_iteration(t_start + t_last_end - t_iterations, t_last_end - t_first_end, it,
                                                           first_centred, 0.0);
            } else res_eq = res_rest0; /* none taken: as without iterations ahead */
            /* an iteration given up took at least its time until then: the next preparation's estimate
             * (else a mean from faster minutes would keep beginning iterations that are given up) */
            if (t_abandoned > 0.0) pr->iteration_seconds = dmax(pr->iteration_seconds, t_start + t_abandoned - t_begun);
            const double t0 = now_s();
            fs = PMPC_IPM_NOT_FINITE;
            s.csmu = pr->csmu = centred_target(settings, soft, mu, tol_opt);  /* the feedback's first step */
            if (isfinite(mu) && isfinite(res_eq)) {
                /* settings->prepare_limit: not begun where the clock has passed it (the last step's
                 * costates applied now, as the sweep would have), given up where the clock passes it;
                 * either way the feedback factorises at its own first iteration. Not skipped on an
                 * estimate of its time: on the arm at N = 1750 in a slow stretch that left every
                 * factorisation to the feedback for hundreds of steps (BENCHMARKS.md, "The
                 * preparation's end") */
                const double end = settings->prepare_limit > 0.0 ? t_start + settings->prepare_limit : INFINITY;
                if (t0 > end) {
                    costates(&f, &sp, pvec, &s, &cst, pi, nu);
                    fs = ABANDONED;
                } else fs = factor_predict(&f, &sp, &s, H, g, A, B, ct, 1.0, eidx, pvec, pck, esn, &cst, pi, nu, 0, end);
            }
            const double took = now_s() - t0;
            left = fs == ABANDONED;
            if (left) {
                fs = 0;
                pr->fact_seconds = dmax(fact_seconds, took); /* given up: it takes at least the time it ran */
            } else pr->seconds = pr->fact_seconds = took;
        } else pr->fact_seconds = 0.0;
        pr->factored = !left;
        pr->status = fs;
        pr->fixed = fixed;
        pr->soft = soft;
        pr->ncon = ncon;
        pr->tlsum = tlsum;
        pr->gscale = gscale;
        pr->res_rest = res_eq;
        pr->res_start_rest = res_rest0;
        pr->ahead = it;
        for (int j = 0; j < NE; ++j) {
            pr->et[j] = et[j];
            pr->esn[j] = esn[j];
        }
        pr->split_m = sp.m;
        for (int i = 0; i < NX; ++i) pr->esnl[i] = sp.m ? sp.esn[i] : 0.0;
        if (sp.par) helper_release();
        pr->N = N;
        pr->magic = PREP_MAGIC;
        report(info, it, fs, mu, -1.0, res_eq, gscale, ncon, res_rest0, t_last_end, t_abandoned);
        if (info) info->factorisation_left = left;
        return fs;
    }
    /* The mean time of this call's iterations (a feedback's first counted with the factorisation its
     * preparation did: a whole iteration) is the next preparation's estimate of an iteration ahead.
     * Kept from preparations alone, it could be many periods old, or (after an iteration given up)
     * the part of one that ran, shorter than an iteration: on the arm at N = 1750 in a slow sitting
     * the preparations then kept beginning iterations ahead that were given up at their limit
     * (BENCHMARKS.md, "An iteration's cost from the last feedback"). */
    if (time_limit > 0.0 && it > 0 && t_last_end > 0.0 && (!first_centred || it > 1))
        pr->iteration_seconds = mean_iteration(t_start + t_last_end - t_iterations, t_last_end - t_first_end, it, first_centred, 0.0);
    /* the costates of the last step, if not applied yet (not after a failed factorisation: P, Pi are gone) */
    if (status != 2 && status != 3) costates(&f, &sp, pvec, &s, &cst, pi, nu);
    /* the multipliers of fixed variables from their rows, not the drifted pair */
    if (fixed && status != 2 && status != 3) stationarity_all(&sp, N, H, g, &s, A, B, eidx, pi, nu, 1);
    if (sp.par) helper_release();
    report(info, it, status, mu, res_stat, res_eq, gscale, ncon, res_start, t_last_end, t_abandoned);
    return status;
}

int pmpc_ipm_solve(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                   const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
                   const double *d0, const int *eidx, const double *e,
                   double *v, double *lam, double *pi, double *nu,
                   const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work)
{
    return ipm(N, H, g, A, B, c, lb, ub, soft_linear, soft_quadratic, d0, eidx, e, v, lam, pi, nu, settings, info, work,
               PHASE_SOLVE);
}

int pmpc_ipm_prepare(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                     const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
                     const double *d0, const int *eidx, const double *e,
                     double *v, double *lam, double *pi, double *nu,
                     const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work)
{
    return ipm(N, H, g, A, B, c, lb, ub, soft_linear, soft_quadratic, d0, eidx, e, v, lam, pi, nu, settings, info, work,
               PHASE_PREPARE);
}

int pmpc_ipm_feedback(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                      const double *lb, const double *ub, const double *soft_linear, const double *soft_quadratic,
                      const double *d0, const int *eidx, const double *e,
                      double *v, double *lam, double *pi, double *nu,
                      const pmpc_ipm_settings *settings, pmpc_ipm_info *info, double *work)
{
    return ipm(N, H, g, A, B, c, lb, ub, soft_linear, soft_quadratic, d0, eidx, e, v, lam, pi, nu, settings, info, work,
               PHASE_FEEDBACK);
}
