/* The SQP's linearisation of all intervals into the stage QP's arrays. Appended to the CasADi-generated
 * code of `sqp_lin` (the linearisation of one interval, dense outputs) in one translation unit.
 *
 * sqp_lin(s_k, u_k, lz_k) -> (F_k, L_k, A_k, B_k, H_k, g_k) is evaluated for each interval with its
 * outputs written straight into the QP's arrays (the layout of _stage_ipm.c: the H_k, A_k, B_k and
 * g_k blocks one after the other), PMPC_SIMD_WIDTH intervals per call where passivempc._simd emitted
 * its SIMD form before this file (at N = 1750 0.34-0.43 against 0.80-0.92 ms alone, 0.60 against
 * 0.79-1.11 ms in the closed loop: BENCHMARKS "The linearisation across intervals"). Through a mapped CasADi function the same data went through work
 * vectors, the addition of a constant regularisation matrix of the horizon's size and copies into
 * the outputs, which took longer than the intervals' own linearisation (measured at N = 1750: 1.3 ms
 * against 0.68 ms here). The results are the same but for the last bit or two of some entries: the same
 * generated code per interval (which the compiler, inlining it into the map, fused into multiply-adds
 * differently), the same additions of the regularisation to the diagonals (the off-diagonal entries,
 * to which that function added 0, are left as they are), the same subtractions for c and the bounds,
 * and the stage costs summed in the same order.
 */

/* Where the SIMD form of sqp_lin and sqp_ev (passivempc._simd, emitted before this file with the
 * strides of the layouts below: s_k and u_k every nx + nu doubles, lz_k every one; F_k every nx in a
 * buffer of PMPC_LIN_LANES x nx doubles, L_k every one, A_k, B_k, H_k and g_k every block) exists,
 * the drivers evaluate PMPC_SIMD_WIDTH intervals per call. */
#if defined(PMPC_SIMD_SQP_LIN_SIMD) || defined(PMPC_SIMD_SQP_EV_SIMD)
#define PMPC_LIN_LANES PMPC_SIMD_WIDTH
#else
#define PMPC_LIN_LANES 1
#endif

/* intervals per evaluation (1: the scalar generated code) */
int pmpc_lin_lanes(void) { return PMPC_LIN_LANES; }

/* the intervals of the block that starts at interval k0 of N */
static inline int pmpc_block_lanes(long N, long k0) { return (int)(N - k0 < PMPC_LIN_LANES ? N - k0 : PMPC_LIN_LANES); }

/* The drivers' loops over the intervals run in chunks of PMPC_LIN_GRAIN intervals (a multiple of the
 * lanes: the same blocks as one loop), through a runner where one is given: the stage IPM's
 * pmpc_ipm_run_chunks (StageIPM(threads=2)), which hands the chunks to its helper thread (part 0,
 * from the front) and to the caller (part 1, from the back). Each part has its own work (sqp_lin's
 * arguments, results and work, and its F buffer); everything else a chunk writes belongs to its own
 * intervals, and what sums over the horizon is summed after the loop, in order, so the results are
 * the same to the bit with either thread count. */
typedef void (*pmpc_chunk_fn)(void *ctx, int part, long lo, long hi);
typedef int (*pmpc_chunk_runner)(pmpc_chunk_fn fn, void *ctx, long n, long grain);
/* chunks of 16 intervals with the SIMD form (two blocks of 8 lanes, or four of 4), 2 without */
#define PMPC_LIN_GRAIN (PMPC_LIN_LANES > 1 ? 16 : 2)
#define PMPC_LIN_PARTS 2

static void pmpc_run_chunks(void *runner, pmpc_chunk_fn fn, void *ctx, long n)
{
    if (runner) ((pmpc_chunk_runner)runner)(fn, ctx, n, PMPC_LIN_GRAIN);
    else fn(ctx, 1, 0, n);
}

/* one part's work in the arrays of a driver's *_work_size (PMPC_LIN_PARTS parts, then shared doubles) */
typedef struct {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w, *F;
} pmpc_part_work_t;

static pmpc_part_work_t pmpc_part_work(int part, casadi_int sz_arg, casadi_int sz_res, casadi_int sz_iw, casadi_int sz_w,
                                       long nx, void **ptrs, casadi_int *ints, casadi_real *reals)
{
    pmpc_part_work_t p;
    void **pp = ptrs + part * (sz_arg + sz_res);
    p.arg = (const casadi_real **)pp;
    p.res = (casadi_real **)(pp + sz_arg);
    p.iw = ints + part * sz_iw;
    p.w = reals + part * (sz_w + PMPC_LIN_LANES * nx);
    p.F = p.w + sz_w;
    return p;
}

/* the work of one driver call: pointers (sqp_lin's arguments and results), integers and doubles
 * (sqp_lin's work and one F buffer), for each of the PMPC_LIN_PARTS parts */
void pmpc_lin_work_size(long nx, long *n_ptr, long *n_int, long *n_real)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_lin_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    *n_ptr = PMPC_LIN_PARTS * (long)(sz_arg + sz_res);
    *n_int = PMPC_LIN_PARTS * (long)sz_iw;
    *n_real = PMPC_LIN_PARTS * ((long)sz_w + PMPC_LIN_LANES * nx);
}

typedef struct {
    long nx, nu;
    const double *w, *lz, *qlb, *qub;
    double reg;
    double *H, *g, *A, *B, *c, *lb, *ub, *L;
    pmpc_part_work_t part[PMPC_LIN_PARTS];
    int err[PMPC_LIN_PARTS];
} pmpc_lin_job_t;

/* the QP's bounds of entries i0 .. i1-1: lb = qlb - w, ub = qub - w */
static void pmpc_lin_bounds(const pmpc_lin_job_t *j, long i0, long i1)
{
    for (long i = i0; i < i1; ++i) {
        j->lb[i] = j->qlb[i] - j->w[i];
        j->ub[i] = j->qub[i] - j->w[i];
    }
}

/* intervals lo .. hi-1 of the linearisation, and the bounds of their nodes */
static void pmpc_lin_chunk(void *ctx, int part, long lo, long hi)
{
    pmpc_lin_job_t *j = (pmpc_lin_job_t *)ctx;
    const pmpc_part_work_t *pw = &j->part[part];
    const long nx = j->nx, nu = j->nu, ns = nx + nu;
    const double *w = j->w, reg = j->reg;
    double *F = pw->F;
#ifdef PMPC_SIMD_SQP_LIN_SIMD
    for (long k0 = lo; k0 < hi; k0 += PMPC_SIMD_WIDTH) {
        const int lanes = pmpc_block_lanes(hi, k0);
        const double *vin[3] = {w + k0 * ns, w + k0 * ns + nx, j->lz + k0};
        double *vout[6] = {F, j->L + k0, j->A + k0 * nx * nx, j->B + k0 * nx * nu, j->H + k0 * ns * ns, j->g + k0 * ns};
        pmpc_simd_sqp_lin_lanes(vin, vout, lanes);
        for (int l = 0; l < lanes; ++l) {
            const long k = k0 + l;
            double *Hk = j->H + k * ns * ns;
            for (long i = 0; i < ns; ++i) Hk[i + i * ns] += reg;
            for (long i = 0; i < nx; ++i) j->c[k * nx + i] = F[l * nx + i] - w[k * ns + ns + i];
        }
    }
#else
    for (long k = lo; k < hi; ++k) {
        const double *wk = w + k * ns;
        double *Hk = j->H + k * ns * ns;
        pw->arg[0] = wk;
        pw->arg[1] = wk + nx;
        pw->arg[2] = j->lz + k;
        pw->res[0] = F;
        pw->res[1] = j->L + k;
        pw->res[2] = j->A + k * nx * nx;
        pw->res[3] = j->B + k * nx * nu;
        pw->res[4] = Hk;
        pw->res[5] = j->g + k * ns;
        if (sqp_lin(pw->arg, pw->res, pw->iw, pw->w, 0)) j->err[part] = 1;
        for (long i = 0; i < ns; ++i) Hk[i + i * ns] += reg;
        for (long i = 0; i < nx; ++i) j->c[k * nx + i] = F[i] - wk[ns + i];
    }
#endif
    pmpc_lin_bounds(j, lo * ns, hi * ns);
}

/* The QP data at plan w (N intervals of nx states and nu inputs) with z-multipliers lz (N values):
 * H (N blocks of (nx + nu)^2 with reg added to their diagonals, then the terminal block reg I of
 * nx^2), g (0 at the terminal node), A, B, c_k = F(s_k, u_k) - s_{k+1}, lb = qlb - w, ub = qub - w
 * and *f, the sum of the stage costs L (N doubles, filled). ptrs, ints, reals: the work of
 * pmpc_lin_work_size's sizes; runner: pmpc_ipm_run_chunks of a stage IPM library, or NULL (one
 * thread). Returns 0, or 1 if sqp_lin reported an error. */
int pmpc_lin_dense(long N, long nx, long nu, const double *w, const double *lz, double reg, const double *qlb,
                   const double *qub, double *H, double *g, double *A, double *B, double *c, double *lb, double *ub,
                   double *f, double *L, void **ptrs, casadi_int *ints, casadi_real *reals, void *runner)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_lin_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const long ns = nx + nu, nv = N * ns + nx;
    pmpc_lin_job_t j = {.nx = nx, .nu = nu, .w = w, .lz = lz, .qlb = qlb, .qub = qub, .reg = reg, .H = H, .g = g, .A = A,
                        .B = B, .c = c, .lb = lb, .ub = ub, .L = L};
    for (int p = 0; p < PMPC_LIN_PARTS; ++p) j.part[p] = pmpc_part_work(p, sz_arg, sz_res, sz_iw, sz_w, nx, ptrs, ints, reals);
    pmpc_run_chunks(runner, pmpc_lin_chunk, &j, N);
    if (j.err[0] || j.err[1]) return 1;
    double *HN = H + N * ns * ns;
    for (long k = 0; k < nx * nx; ++k) HN[k] = 0.0;
    for (long i = 0; i < nx; ++i) HN[i + i * nx] = reg;
    for (long i = 0; i < nx; ++i) g[N * ns + i] = 0.0;
    pmpc_lin_bounds(&j, N * ns, nv);  /* the terminal node's */
    double s = 0.0;
    for (long k = 0; k < N; ++k) s += L[k];
    *f = s;
    return 0;
}

/* ------------------------------------------------------------------------------------------------
 * The SQP's step after a QP (the post-processing), for all intervals. Appended, like the
 * linearisation above, to the generated code of `sqp_ev` (one interval's F_k and L_k, dense).
 *
 * The same numbers as the mapped CasADi function `sqp_post` (linearization.py), which remains the
 * definition and the virtual machine's path: w1 = min(max(w + dw, lbw), ubw); F_k, L_k = sqp_ev at
 * w1's interval k; z replaced by the nonlinear z~ (z~_0 = p_z, z~_{k+1} = p_z + cumsum of
 * dz_k = F_k[z] - s_k[z]); and the report. Through that function the post-processing took 0.78 ms at
 * N = 1750, in the controller's latency, of which the intervals' own evaluation is about half.
 * The projection and the maxima propagate NaN (CasADi's fmax and mmax drop it), so a NaN in the step
 * reaches the report (the SQP then fails the step) instead of becoming a bound. */

static double pmpc_max_nan(double m, double a) { return (a > m || a != a) ? a : m; }

void pmpc_post_work_size(long N, long nx, long *n_ptr, long *n_int, long *n_real)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_ev_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    *n_ptr = PMPC_LIN_PARTS * (long)(sz_arg + sz_res);
    *n_int = PMPC_LIN_PARTS * (long)sz_iw;
    *n_real = PMPC_LIN_PARTS * ((long)sz_w + PMPC_LIN_LANES * nx) + 2 * N;
}

static inline double pmpc_project(const double *w, const double *dw, const double *lbw, const double *ubw, long i)
{
    double v = w[i] + dw[i];
    v = v < lbw[i] ? lbw[i] : v;  /* a NaN stays NaN (CasADi's fmax, fmin would put the bound there) */
    return v > ubw[i] ? ubw[i] : v;
}

typedef struct {
    long nx, nu;
    const double *w, *dw, *lbw, *ubw;
    double *w2, *dz, *L;
    pmpc_part_work_t part[PMPC_LIN_PARTS];
    int err[PMPC_LIN_PARTS];
    /* each part's maxima: the gaps, the bound violations and |w2 - w|, |w2| over the entries but z's */
    double gap[PMPC_LIN_PARTS], viol[PMPC_LIN_PARTS], dmax[PMPC_LIN_PARTS], wmax[PMPC_LIN_PARTS];
} pmpc_post_job_t;

/* the projection of entries i0 .. i1-1 into w2, and into the part's maxima the bound violations,
 * |w2 - w| and |w2| of those entries but z's (z is replaced by z~ after the loop) */
static void pmpc_post_project(pmpc_post_job_t *j, int part, long i0, long i1)
{
    const long ns = j->nx + j->nu, n = j->nx - 1;
    const double *w = j->w, *lbw = j->lbw, *ubw = j->ubw;
    double viol = j->viol[part], dmax = j->dmax[part], wmax = j->wmax[part];
    for (long i = i0; i < i1; ++i) {
        const double v = pmpc_project(w, j->dw, lbw, ubw, i);
        j->w2[i] = v;
        if (i % ns != n) {
            viol = pmpc_max_nan(viol, lbw[i] - v);
            viol = pmpc_max_nan(viol, v - ubw[i]);
            dmax = pmpc_max_nan(dmax, fabs(v - w[i]));
            wmax = pmpc_max_nan(wmax, fabs(v));
        }
    }
    j->viol[part] = viol;
    j->dmax[part] = dmax;
    j->wmax[part] = wmax;
}

/* the gap of interval k's states F_k (n of them) to node k+1's: from w2 inside the chunk, which ends
 * at node hi; node hi's states projected again here (the other part writes them) */
static inline double pmpc_post_gap(const pmpc_post_job_t *j, double gap, const double *Fk, long k, long hi)
{
    const long ns = j->nx + j->nu, n = j->nx - 1, i0 = (k + 1) * ns;
    for (long i = 0; i < n; ++i) {
        const double next = k + 1 < hi ? j->w2[i0 + i] : pmpc_project(j->w, j->dw, j->lbw, j->ubw, i0 + i);
        gap = pmpc_max_nan(gap, fabs(Fk[i] - next));
    }
    return gap;
}

/* the projection of nodes lo .. hi-1 (pmpc_post_project); intervals lo .. hi-1's F_k, L_k, dz_k and gaps */
static void pmpc_post_chunk(void *ctx, int part, long lo, long hi)
{
    pmpc_post_job_t *j = (pmpc_post_job_t *)ctx;
    const pmpc_part_work_t *pw = &j->part[part];
    const long nx = j->nx, nu = j->nu, ns = nx + nu, n = nx - 1;
    double *w2 = j->w2, *F = pw->F;
    double gap = j->gap[part];
    pmpc_post_project(j, part, lo * ns, hi * ns);
#ifdef PMPC_SIMD_SQP_EV_SIMD
    for (long k0 = lo; k0 < hi; k0 += PMPC_SIMD_WIDTH) {
        const int lanes = pmpc_block_lanes(hi, k0);
        const double *vin[2] = {w2 + k0 * ns, w2 + k0 * ns + nx};
        double *vout[2] = {F, j->L + k0};
        pmpc_simd_sqp_ev_lanes(vin, vout, lanes);
        for (int l = 0; l < lanes; ++l) {
            const long k = k0 + l;
            const double *sk = w2 + k * ns, *Fk = F + l * nx;
            j->dz[k] = Fk[n] - sk[n];
            gap = pmpc_post_gap(j, gap, Fk, k, hi);
        }
    }
#else
    for (long k = lo; k < hi; ++k) {
        const double *sk = w2 + k * ns;
        pw->arg[0] = sk;
        pw->arg[1] = sk + nx;
        pw->res[0] = F;
        pw->res[1] = j->L + k;
        if (sqp_ev(pw->arg, pw->res, pw->iw, pw->w, 0)) j->err[part] = 1;
        j->dz[k] = F[n] - sk[n];
        gap = pmpc_post_gap(j, gap, F, k, hi);
    }
#endif
    j->gap[part] = gap;
}

/* In: w, dw (nv), lam (N nx, the dynamics' multipliers), p (nx: x and z), the hard bounds lbw, ubw
 * (nv), xbar (the n = nx - 1 states of the terminal equality), beta_cap and scale (z_excess =
 * (max z~ - beta_cap) / scale), and for soft X the soft bounds and weights (nv each; NULL: hard).
 * Out: w2 (nv), lz (N: row z of lam), stats (5: max gap, max bound violation, z_excess, cost,
 * step) and costs (N: each interval's stage cost at w2, with soft X its node k+1's penalty added;
 * their sum is stats[3] up to the order of the additions). runner: as pmpc_lin_dense's. Returns 0,
 * or 1 if sqp_ev reported an error. */
int pmpc_post(long N, long nx, long nu, const double *w, const double *dw, const double *lam, const double *p,
              const double *lbw, const double *ubw, const double *xbar, double beta_cap, double scale,
              const double *soft_lower, const double *soft_upper, const double *soft_linear,
              const double *soft_quadratic, double *w2, double *lz, double *stats, double *costs, void **ptrs, casadi_int *ints,
              casadi_real *reals, void *runner)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_ev_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const long ns = nx + nu, nv = N * ns + nx, n = nx - 1;
    double *dz = reals + PMPC_LIN_PARTS * (sz_w + PMPC_LIN_LANES * nx), *L = dz + N;
    pmpc_post_job_t j = {.nx = nx, .nu = nu, .w = w, .dw = dw, .lbw = lbw, .ubw = ubw, .w2 = w2, .dz = dz, .L = L};
    for (int q = 0; q < PMPC_LIN_PARTS; ++q) j.part[q] = pmpc_part_work(q, sz_arg, sz_res, sz_iw, sz_w, nx, ptrs, ints, reals);
    pmpc_run_chunks(runner, pmpc_post_chunk, &j, N);
    if (j.err[0] || j.err[1]) return 1;
    pmpc_post_project(&j, 1, N * ns, nv);  /* the terminal node, into the caller's part */
    double gap = pmpc_max_nan(j.gap[0], j.gap[1]), viol = pmpc_max_nan(j.viol[0], j.viol[1]);
    double dmax = pmpc_max_nan(j.dmax[0], j.dmax[1]), wmax = pmpc_max_nan(j.wmax[0], j.wmax[1]);
    for (long i = 0; i < n; ++i) gap = pmpc_max_nan(gap, fabs(w2[i] - p[i]));
    for (long i = 0; i < n; ++i) gap = pmpc_max_nan(gap, fabs(w2[N * ns + i] - xbar[i]));
    /* z~ replaces z at every node (w1's z, clipped, was sqp_ev's input above) */
    double csum = 0.0, zmax = -INFINITY;
    w2[n] = p[n];
    dmax = pmpc_max_nan(dmax, fabs(w2[n] - w[n]));
    wmax = pmpc_max_nan(wmax, fabs(w2[n]));
    for (long k = 0; k < N; ++k) {
        csum += dz[k];
        const double zk = p[n] + csum;
        const long i = (k + 1) * ns + n;
        w2[i] = zk;
        zmax = pmpc_max_nan(zmax, zk);
        dmax = pmpc_max_nan(dmax, fabs(zk - w[i]));
        wmax = pmpc_max_nan(wmax, fabs(zk));
    }
    double cost = 0.0;
    for (long k = 0; k < N; ++k) {
        cost += L[k];
        costs[k] = L[k];
    }
    if (soft_linear) {
        /* node k+1's violations v, priced linear v + 1/2 quadratic v^2, belong to interval k: their
         * sum is added to the cost */
        double pen = 0.0;
        for (long i = ns; i < nv; ++i) {
            if (!(soft_linear[i] > 0.0)) continue;
            double vl = soft_lower[i] - w2[i], vu = w2[i] - soft_upper[i];
            vl = vl > 0.0 ? vl : 0.0;
            vu = vu > 0.0 ? vu : 0.0;
            const double pl = soft_linear[i] * vl + 0.5 * soft_quadratic[i] * vl * vl;
            const double pu = soft_linear[i] * vu + 0.5 * soft_quadratic[i] * vu * vu;
            pen += pl;
            pen += pu;
            costs[i / ns - 1] += pl + pu;  /* entry i sits at node i / ns (the terminal node's: N) */
        }
        cost += pen;
    }
    for (long k = 0; k < N; ++k) lz[k] = lam[k * nx + n];
    stats[0] = gap;
    stats[1] = viol;
    stats[2] = (zmax - beta_cap) / scale;
    stats[3] = cost;
    stats[4] = dmax / (1.0 + wmax);
    return 0;
}
