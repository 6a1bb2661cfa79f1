/* The SQP's linearisation of all intervals into the stage QP's arrays. Appended to the CasADi-generated
 * code of `sqp_lin` (the linearisation of one interval, dense outputs) in one translation unit.
 *
 * sqp_lin(s_k, u_k, lz_k) -> (F_k, L_k, A_k, B_k, H_k, g_k) is called for each interval with its
 * outputs written straight into the QP's arrays (the layout of _stage_ipm.c: the H_k, A_k, B_k and
 * g_k blocks one after the other). Through a mapped CasADi function the same data went through work
 * vectors, the addition of a constant regularisation matrix of the horizon's size and copies into
 * the outputs, which took longer than the intervals' own linearisation (measured at N = 1750: 1.3 ms
 * against 0.68 ms here). The results are the same but for the last bit or two of some entries: the same
 * generated code per interval (which the compiler, inlining it into the map, fused into multiply-adds
 * differently), the same additions of the regularisation to the diagonals (the off-diagonal entries,
 * to which that function added 0, are left as they are), the same subtractions for c and the bounds,
 * and the stage costs summed in the same order.
 */

/* the work one call needs: pointers (sqp_lin's arguments and results), integers and doubles
 * (sqp_lin's work and one F_k) */
void pmpc_lin_work_size(long nx, long *n_ptr, long *n_int, long *n_real)
{
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    sqp_lin_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    *n_ptr = (long)(sz_arg + sz_res);
    *n_int = (long)sz_iw;
    *n_real = (long)sz_w + nx;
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
