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

/* the work one call needs: pointers (sqp_lin's arguments and results), integers and doubles
 * (sqp_lin's work and one F_k) */
void pmpc_lin_work_size(long nx, long *n_ptr, long *n_int, long *n_real)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_lin_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    *n_ptr = (long)(sz_arg + sz_res);
    *n_int = (long)sz_iw;
    *n_real = (long)sz_w + PMPC_LIN_LANES * nx;
}

/* The QP data at plan w (N intervals of nx states and nu inputs) with z-multipliers lz (N values):
 * H (N blocks of (nx + nu)^2 with reg added to their diagonals, then the terminal block reg I of
 * nx^2), g (0 at the terminal node), A, B, c_k = F(s_k, u_k) - s_{k+1}, lb = qlb - w, ub = qub - w
 * and *f, the sum of the stage costs L (N doubles, filled). ptrs, ints, reals: the work of
 * pmpc_lin_work_size's sizes. Returns 0, or 1 if sqp_lin reported an error. */
int pmpc_lin_dense(long N, long nx, long nu, const double *w, const double *lz, double reg, const double *qlb,
                   const double *qub, double *H, double *g, double *A, double *B, double *c, double *lb, double *ub,
                   double *f, double *L, void **ptrs, casadi_int *ints, casadi_real *reals)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_lin_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const casadi_real **arg = (const casadi_real **)ptrs;
    casadi_real **res = (casadi_real **)(ptrs + sz_arg);
    casadi_real *F = reals + sz_w;
    const long ns = nx + nu, nv = N * ns + nx;
#ifdef PMPC_SIMD_SQP_LIN_SIMD
    (void)arg;
    (void)res;
    (void)ints;
    for (long k0 = 0; k0 < N; k0 += PMPC_SIMD_WIDTH) {
        const int lanes = pmpc_block_lanes(N, k0);
        const double *vin[3] = {w + k0 * ns, w + k0 * ns + nx, lz + k0};
        double *vout[6] = {F, L + k0, A + k0 * nx * nx, B + k0 * nx * nu, H + k0 * ns * ns, g + k0 * ns};
        pmpc_simd_sqp_lin_lanes(vin, vout, lanes);
        for (int l = 0; l < lanes; ++l) {
            const long k = k0 + l;
            double *Hk = H + k * ns * ns;
            for (long i = 0; i < ns; ++i) Hk[i + i * ns] += reg;
            for (long i = 0; i < nx; ++i) c[k * nx + i] = F[l * nx + i] - w[k * ns + ns + i];
        }
    }
#else
    for (long k = 0; k < N; ++k) {
        const double *wk = w + k * ns;
        double *Hk = H + k * ns * ns;
        arg[0] = wk;
        arg[1] = wk + nx;
        arg[2] = lz + k;
        res[0] = F;
        res[1] = L + k;
        res[2] = A + k * nx * nx;
        res[3] = B + k * nx * nu;
        res[4] = Hk;
        res[5] = g + k * ns;
        if (sqp_lin(arg, res, ints, reals, 0)) return 1;
        for (long i = 0; i < ns; ++i) Hk[i + i * ns] += reg;
        for (long i = 0; i < nx; ++i) c[k * nx + i] = F[i] - wk[ns + i];
    }
#endif
    double *HN = H + N * ns * ns;
    for (long j = 0; j < nx * nx; ++j) HN[j] = 0.0;
    for (long i = 0; i < nx; ++i) HN[i + i * nx] = reg;
    for (long i = 0; i < nx; ++i) g[N * ns + i] = 0.0;
    for (long i = 0; i < nv; ++i) {
        lb[i] = qlb[i] - w[i];
        ub[i] = qub[i] - w[i];
    }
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
    *n_ptr = (long)(sz_arg + sz_res);
    *n_int = (long)sz_iw;
    *n_real = (long)sz_w + PMPC_LIN_LANES * nx + 2 * N;
}

/* In: w, dw (nv), lam (N nx, the dynamics' multipliers), p (nx: x and z), the hard bounds lbw, ubw
 * (nv), xbar (the n = nx - 1 states of the terminal equality), beta_cap and scale (z_excess =
 * (max z~ - beta_cap) / scale), and for soft X the soft bounds and weights (nv each; NULL: hard).
 * Out: w2 (nv), lz (N: row z of lam), stats (5: max gap, max bound violation, z_excess, cost,
 * step) and costs (N: each interval's stage cost at w2, with soft X its node k+1's penalty added;
 * their sum is stats[3] up to the order of the additions). Returns 0, or 1 if sqp_ev reported an
 * error. */
int pmpc_post(long N, long nx, long nu, const double *w, const double *dw, const double *lam, const double *p,
              const double *lbw, const double *ubw, const double *xbar, double beta_cap, double scale,
              const double *soft_lower, const double *soft_upper, const double *soft_linear,
              const double *soft_quadratic, double *w2, double *lz, double *stats, double *costs, void **ptrs, casadi_int *ints,
              casadi_real *reals)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_ev_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    const casadi_real **arg = (const casadi_real **)ptrs;
    casadi_real **res = (casadi_real **)(ptrs + sz_arg);
    casadi_real *F = reals + sz_w, *dz = F + PMPC_LIN_LANES * nx, *L = dz + N;
    const long ns = nx + nu, nv = N * ns + nx, n = nx - 1;
    for (long i = 0; i < nv; ++i) {
        double v = w[i] + dw[i];
        v = v < lbw[i] ? lbw[i] : v;  /* a NaN stays NaN (CasADi's fmax, fmin would put the bound there) */
        w2[i] = v > ubw[i] ? ubw[i] : v;
    }
    double gap = 0.0;
#ifdef PMPC_SIMD_SQP_EV_SIMD
    (void)arg;
    (void)res;
    (void)ints;
    for (long k0 = 0; k0 < N; k0 += PMPC_SIMD_WIDTH) {
        const int lanes = pmpc_block_lanes(N, k0);
        const double *vin[2] = {w2 + k0 * ns, w2 + k0 * ns + nx};
        double *vout[2] = {F, L + k0};
        pmpc_simd_sqp_ev_lanes(vin, vout, lanes);
        for (int l = 0; l < lanes; ++l) {
            const long k = k0 + l;
            const double *sk = w2 + k * ns, *sk1 = sk + ns, *Fk = F + l * nx;
            dz[k] = Fk[n] - sk[n];
            for (long i = 0; i < n; ++i) gap = pmpc_max_nan(gap, fabs(Fk[i] - sk1[i]));
        }
    }
#else
    for (long k = 0; k < N; ++k) {
        const double *sk = w2 + k * ns, *sk1 = sk + ns;
        arg[0] = sk;
        arg[1] = sk + nx;
        res[0] = F;
        res[1] = L + k;
        if (sqp_ev(arg, res, ints, reals, 0)) return 1;
        dz[k] = F[n] - sk[n];
        for (long i = 0; i < n; ++i) gap = pmpc_max_nan(gap, fabs(F[i] - sk1[i]));
    }
#endif
    for (long i = 0; i < n; ++i) gap = pmpc_max_nan(gap, fabs(w2[i] - p[i]));
    for (long i = 0; i < n; ++i) gap = pmpc_max_nan(gap, fabs(w2[N * ns + i] - xbar[i]));
    /* z~ replaces z at every node (w1's z, clipped, was sqp_ev's input above) */
    double csum = 0.0, zmax = -INFINITY;
    w2[n] = p[n];
    for (long k = 0; k < N; ++k) {
        csum += dz[k];
        const double zk = p[n] + csum;
        w2[(k + 1) * ns + n] = zk;
        zmax = pmpc_max_nan(zmax, zk);
    }
    double viol = 0.0, dmax = 0.0, wmax = 0.0;
    for (long i = 0; i < nv; ++i) {
        if (i % ns != n) {  /* z's entries (node k's at k ns + n, the terminal node's too) excluded */
            viol = pmpc_max_nan(viol, lbw[i] - w2[i]);
            viol = pmpc_max_nan(viol, w2[i] - ubw[i]);
        }
        dmax = pmpc_max_nan(dmax, fabs(w2[i] - w[i]));
        wmax = pmpc_max_nan(wmax, fabs(w2[i]));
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
