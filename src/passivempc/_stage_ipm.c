/* A primal-dual interior-point method for the stage-structured QP of one SQP iteration.
 *
 * Variables (the layout of passivempc's multiple-shooting vector w):
 *   v = [s_0, u_0, s_1, u_1, ..., s_{N-1}, u_{N-1}, s_N],  s_k in R^NX, u_k in R^NU.
 * Problem:
 *   min  sum_k 1/2 [s_k; u_k]' H_k [s_k; u_k] + g_k'[s_k; u_k] + 1/2 s_N' H_N s_N + g_N' s_N
 *   s.t. s_{k+1} = A_k s_k + B_k u_k + c_k          (k = 0..N-1)
 *        s_0 = d0                                   (fixed; its bounds are not used)
 *        s_N[eidx[j]] = e[j]                        (j = 0..NE-1; their bounds are not used)
 *        lb <= v <= ub                              (entries with |bound| >= 1e20 are absent)
 *
 * Every interior-point iteration solves one Newton system with a Riccati recursion over the
 * stages; the terminal equality is handled by its multiplier nu: the solution is affine in nu
 * and the NE x NE Schur complement S = E dx_N/dnu = -sum_k G_k' Fuu_k^{-1} G_k (G_k = B_k' Pi_{k+1},
 * Pi_k = (A_k + B_k K_k)' Pi_{k+1}, Pi_N = E') is accumulated in the same backward sweep.
 * Mehrotra's predictor-corrector reuses the factorisation for both right-hand sides.
 *
 * NX, NU and NE are compile-time constants (-D flags) so that the small dense loops unroll.
 * Matrices are column-major (as CasADi stores them). The caller owns all memory: the work
 * array has pmpc_ipm_work_size(N) doubles.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#ifndef NX
#error "compile with -DNX=<states incl. z> -DNU=<inputs> -DNE=<fixed terminal states>"
#endif
#define NS (NX + NU)
#define BIG 1e20
#if defined(__GNUC__)
#define PMPC_INLINE inline __attribute__((always_inline))
#else
#define PMPC_INLINE inline
#endif

/* max/min without libm calls (fmax/fmin are not inlined without -ffast-math); NaN propagates from b */
static inline double dmax(double a, double b) { return a > b ? a : b; }
static inline double dmin(double a, double b) { return a < b ? a : b; }

/* column-major element (i, j) of a matrix with ld rows */
#define EL(M, i, j, ld) ((M)[(i) + (j) * (ld)])

static long nv_of(long N) { return N * NS + NX; }

/* per-stage storage of the factorisation */
#define SZ_P (NX * NX)
#define SZ_K (NU * NX)
#define SZ_L (NU * NU)
#define SZ_G (NU * NE)
#define SZ_PI (NX * NE)

long pmpc_ipm_work_size(long N)
{
    long nv = nv_of(N);
    /* P, Pi for k = 1..N; K, L, G for k = 0..N-1; vectors */
    return (N + 1) * (SZ_P + SZ_PI) + N * (SZ_K + SZ_L + SZ_G)
           + 24 * nv + 4 * (N + 1) * NX + (N + 1) * NU + NE * NE + 8 * NE + 64;
}

/* in-place lower Cholesky of an n x n column-major matrix; 0 on success */
static int chol(double *M, int n)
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

typedef struct {
    long N;
    double *P, *Pi, *K, *L, *G;  /* factorisation */
    double *S;                   /* NE x NE, Cholesky of -S */
} fact_t;

/* out(:, j) += M(:, l) X(l, j) for j < cols, l < inner: a small product written column by column,
 * so that the inner loop runs over a contiguous column with independent accumulators (a dot-product
 * loop is one chain of dependent multiply-adds). out has ld rows; the three must not overlap
 * (restrict, and inlined so the sizes are constants: without both it ran 15 % slower). */
static PMPC_INLINE void mac(double *restrict out, int rows, int cols, const double *restrict M, int ldm, int inner, const double *restrict X, int ldx)
{
    for (int j = 0; j < cols; ++j) {
        double *o = out + j * rows;
        for (int l = 0; l < inner; ++l) {
            const double a = X[l + j * ldx], *mc = M + l * ldm;
            for (int i = 0; i < rows; ++i) o[i] += mc[i] * a;
        }
    }
}

/* Backward Riccati factorisation with the diagonal sig added to H. 0 on success. */
static int factorize(fact_t *f, const double *H, const double *A, const double *B, const double *sig, const int *eidx)
{
    const long N = f->N;
    double Fxx[NX * NX], FuxT[NX * NU], Fuu[NU * NU], PA[NX * NX], PB[NX * NU], At[NX * NX], Bt[NU * NX];
    double AclT[NX * NX], KT[NX * NU];
    /* terminal: P_N = H_N + diag(sig_N), Pi_N = E' */
    double *PN = f->P + N * SZ_P;
    const double *HN = H + N * NS * NS;
    const double *sN = sig + N * NS;
    for (int j = 0; j < NX; ++j)
        for (int i = 0; i < NX; ++i) EL(PN, i, j, NX) = EL(HN, i, j, NX) + (i == j ? sN[i] : 0.0);
    for (int j = 0; j < NE * NE; ++j) f->S[j] = 0.0;
    double *PiN = f->Pi + N * SZ_PI;
    for (int j = 0; j < SZ_PI; ++j) PiN[j] = 0.0;
    for (int j = 0; j < NE; ++j) EL(PiN, eidx[j], j, NX) = 1.0;
    for (long k = N - 1; k >= 0; --k) {
        const double *Hk = H + k * NS * NS, *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *sk = sig + k * NS;
        const double *P1 = f->P + (k + 1) * SZ_P, *Pi1 = f->Pi + (k + 1) * SZ_PI;
        double *Kk = f->K + k * SZ_K, *Lk = f->L + k * SZ_L, *Gk = f->G + k * SZ_G;
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NX; ++i) EL(At, j, i, NX) = EL(Ak, i, j, NX);
        for (int j = 0; j < NU; ++j)
            for (int i = 0; i < NX; ++i) EL(Bt, j, i, NU) = EL(Bk, i, j, NX);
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
        mac(Fxx, NX, NX, At, NX, NX, PA, NX);
        mac(FuxT, NX, NU, At, NX, NX, PB, NX);
        for (int j = 0; j < NU; ++j)
            for (int i = 0; i < NU; ++i) {
                double t = 0.5 * (EL(Hk, NX + i, NX + j, NS) + EL(Hk, NX + j, NX + i, NS)) + (i == j ? sk[NX + i] : 0.0);
                double t1 = 0.0, t2 = 0.0;
                for (int l = 0; l < NX; ++l) {
                    t1 += EL(Bk, l, i, NX) * EL(PB, l, j, NX);
                    t2 += EL(Bk, l, j, NX) * EL(PB, l, i, NX);
                }
                EL(Fuu, i, j, NU) = t + 0.5 * (t1 + t2);
            }
        memcpy(Lk, Fuu, sizeof(Fuu));
        if (chol(Lk, NU)) return 2;
        /* K = -Fuu^{-1} Fux (NU x NX), and its transpose */
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NU; ++i) EL(Kk, i, j, NU) = -EL(FuxT, j, i, NX);
        chol_solve(Lk, NU, Kk, NX);
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < NU; ++i) EL(KT, j, i, NX) = EL(Kk, i, j, NU);
        /* G = B' Pi_{k+1}; S -= G' Fuu^{-1} G */
        memset(Gk, 0, sizeof(double) * SZ_G);
        mac(Gk, NU, NE, Bt, NU, NX, Pi1, NX);
        {
            double FG[NU * (NE > 0 ? NE : 1)];
            memcpy(FG, Gk, sizeof(double) * NU * NE);
            chol_solve(Lk, NU, FG, NE);
            for (int j = 0; j < NE; ++j)
                for (int i = 0; i < NE; ++i) {
                    double t = 0.0;
                    for (int l = 0; l < NU; ++l) t += EL(Gk, l, i, NU) * EL(FG, l, j, NU);
                    EL(f->S, i, j, NE) -= t;
                }
        }
        if (k == 0) break; /* s_0 is fixed: P_0 and Pi_0 are not needed */
        /* P_k = Fxx + diag(sig_x) + Fux' K, symmetrised */
        double *Pk = f->P + k * SZ_P;
        memcpy(Pk, Fxx, sizeof(Fxx));
        for (int j = 0; j < NX; ++j) EL(Pk, j, j, NX) += sk[j];
        mac(Pk, NX, NX, FuxT, NX, NU, Kk, NU);
        for (int j = 0; j < NX; ++j)
            for (int i = 0; i < j; ++i) {
                double t = 0.5 * (EL(Pk, i, j, NX) + EL(Pk, j, i, NX));
                EL(Pk, i, j, NX) = t;
                EL(Pk, j, i, NX) = t;
            }
        /* Pi_k = (A + B K)' Pi_{k+1}, with (A + B K)' = A' + K' B' */
        memcpy(AclT, At, sizeof(At));
        mac(AclT, NX, NX, KT, NX, NU, Bt, NU);
        double *Pik = f->Pi + k * SZ_PI;
        memset(Pik, 0, sizeof(double) * SZ_PI);
        mac(Pik, NX, NE, AclT, NX, NX, Pi1, NX);
    }
    /* -S is positive definite when the terminal constraint is controllable */
    for (int j = 0; j < NE * NE; ++j) f->S[j] = -f->S[j];
    if (NE > 0 && chol(f->S, NE)) return 3;
    return 0;
}

/* Solve the LQ problem with gradient q, dynamics residual ct, s_0 = 0 and terminal E s_N = et:
 * the step dv and, if want_costates, the costates pi (pi_{k+1} of interval k's dynamics) and nu.
 * E s_N of the nu = 0 solution is accumulated in the backward sweep (E Phi(N, k+1) = Pi_{k+1}'),
 * so one forward sweep suffices. */
static void lq_solve(const fact_t *f, const double *A, const double *B, const double *q, const double *ct, double cs,
                     const double *et, double *pvec, double *dv, double *pi, double *nu, int want_costates)
{
    const long N = f->N;
    double *pN = pvec + N * NX;
    for (int i = 0; i < NX; ++i) pN[i] = q[N * NS + i];
    double esn[NE > 0 ? NE : 1];
    for (int j = 0; j < NE; ++j) esn[j] = 0.0;
    for (long k = N - 1; k >= 0; --k) {
        const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *qk = q + k * NS;
        const double *P1 = f->P + (k + 1) * SZ_P, *p1 = pvec + (k + 1) * NX, *ck = ct + k * NX;
        const double *Kk = f->K + k * SZ_K, *Lk = f->L + k * SZ_L, *Pi1 = f->Pi + (k + 1) * SZ_PI;
        double h[NX], fu[NU], k0[NU], bk[NX];
        for (int i = 0; i < NX; ++i) h[i] = p1[i];
        if (cs != 0.0)
            for (int l = 0; l < NX; ++l) {
                const double a = cs * ck[l], *pc = P1 + l * NX;
                for (int i = 0; i < NX; ++i) h[i] += pc[i] * a;
            }
        for (int i = 0; i < NU; ++i) {
            double t = qk[NX + i];
            for (int l = 0; l < NX; ++l) t += EL(Bk, l, i, NX) * h[l];
            fu[i] = t;
            k0[i] = -t;
        }
        chol_solve(Lk, NU, k0, 1);
        for (int i = 0; i < NU; ++i) dv[k * NS + NX + i] = k0[i];
        /* E s_N^0 += Pi_{k+1}' (B k0 + c) */
        for (int i = 0; i < NX; ++i) {
            double t = cs * ck[i];
            for (int l = 0; l < NU; ++l) t += EL(Bk, i, l, NX) * k0[l];
            bk[i] = t;
        }
        for (int j = 0; j < NE; ++j) {
            double t = 0.0;
            for (int l = 0; l < NX; ++l) t += EL(Pi1, l, j, NX) * bk[l];
            esn[j] += t;
        }
        if (k == 0) break;
        double *pk = pvec + k * NX;
        for (int i = 0; i < NX; ++i) {
            double t = qk[i];
            for (int l = 0; l < NU; ++l) t += EL(Kk, l, i, NU) * fu[l];
            pk[i] = t;
        }
        for (int l = 0; l < NX; ++l) {
            const double a = h[l];
            for (int i = 0; i < NX; ++i) pk[i] += EL(Ak, l, i, NX) * a;
        }
    }
    /* S nu = et - E s_N^0, S = -(chol)(chol)' */
    for (int j = 0; j < NE; ++j) nu[j] = esn[j] - et[j];
    if (NE > 0) chol_solve(f->S, NE, nu, 1);
    double s[NX], sn[NX];
    for (int i = 0; i < NX; ++i) s[i] = 0.0;
    for (long k = 0; k < N; ++k) {
        const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *ck = ct + k * NX;
        const double *Kk = f->K + k * SZ_K, *Lk = f->L + k * SZ_L, *Gk = f->G + k * SZ_G;
        double u[NU], gn[NU];
        for (int i = 0; i < NU; ++i) {
            double t = 0.0;
            for (int j = 0; j < NE; ++j) t += EL(Gk, i, j, NU) * nu[j];
            gn[i] = t;
        }
        if (NE > 0) chol_solve(Lk, NU, gn, 1);
        for (int i = 0; i < NU; ++i) {
            double t = dv[k * NS + NX + i] - (NE > 0 ? gn[i] : 0.0);
            for (int l = 0; l < NX; ++l) t += EL(Kk, i, l, NU) * s[l];
            u[i] = t;
        }
        for (int i = 0; i < NX; ++i) dv[k * NS + i] = s[i];
        for (int i = 0; i < NU; ++i) dv[k * NS + NX + i] = u[i];
        for (int i = 0; i < NX; ++i) sn[i] = cs * ck[i];
        mac(sn, NX, 1, Ak, NX, NX, s, NX);
        mac(sn, NX, 1, Bk, NX, NU, u, NU);
        if (want_costates) {
            const double *P1 = f->P + (k + 1) * SZ_P, *p1 = pvec + (k + 1) * NX, *Pi1 = f->Pi + (k + 1) * SZ_PI;
            double *o = pi + k * NX;
            for (int i = 0; i < NX; ++i) o[i] = p1[i];
            mac(o, NX, 1, P1, NX, NX, sn, NX);
            mac(o, NX, 1, Pi1, NX, NE, nu, NE);
        }
        memcpy(s, sn, sizeof(s));
    }
    for (int i = 0; i < NX; ++i) dv[N * NS + i] = s[i];
}

/* Solve the QP. In: H, g, A, B, c, lb, ub, d0, eidx/e, the warm start v (primal) and lam (2 nv:
 * lower then upper bound multipliers, >= 0), opt = {tol, max_iter, t_min, lam_min, mu_min_init}.
 * Out: v, lam, pi (N NX costates), nu (NE), stats = {iterations, mu, res_stat, res_eq, status}.
 * Returns 0 converged, 1 iteration limit, 2 Fuu not positive definite, 3 terminal Schur
 * complement not positive definite, 4 not finite, 5 infeasible (multipliers diverge). */
/* exact residuals of the primal iterate: bounds (rl, ru), dynamics (ct), terminal (et); their max */
static double residuals(long N, const double *A, const double *B, const double *c, const double *lb, const double *ub,
                        const double *e, const int *eidx, const double *ml, const double *mu_, const double *v,
                        const double *tl, const double *tu, double *rl, double *ru, double *ct, double *et)
{
    const long nv = nv_of(N);
    double r = 0.0;
    for (long i = 0; i < nv; ++i) {
        rl[i] = ml[i] != 0.0 ? v[i] - lb[i] - tl[i] : 0.0;
        ru[i] = mu_[i] != 0.0 ? ub[i] - v[i] - tu[i] : 0.0;
        r = dmax(r, dmax(fabs(rl[i]), fabs(ru[i])));
    }
    for (long k = 0; k < N; ++k) {
        const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU, *vk = v + k * NS;
        for (int i = 0; i < NX; ++i) {
            double t = c[k * NX + i] - vk[NS + i];
            for (int l = 0; l < NX; ++l) t += EL(Ak, i, l, NX) * vk[l];
            for (int l = 0; l < NU; ++l) t += EL(Bk, i, l, NX) * vk[NX + l];
            ct[k * NX + i] = t;
            r = dmax(r, fabs(t));
        }
    }
    for (int j = 0; j < NE; ++j) {
        et[j] = e[j] - v[N * NS + eidx[j]];
        r = dmax(r, fabs(et[j]));
    }
    return r;
}

/* max |H v + g - ll + lu + C' pi| over the free variables (s_0 excluded) */
static double stationarity(long N, const double *hv, const double *A, const double *B, const int *eidx,
                           const double *ll, const double *lu, const double *pi, const double *nu)
{
    /* hv = H v + g, from the iteration's first pass */
    double r = 0.0;
    for (long k = 0; k <= N; ++k) {
        const int ns = k < N ? NS : NX;
        const double *p1 = pi + k * NX;
        const double *Ak = A + k * NX * NX, *Bk = B + k * NX * NU;
        for (int i = 0; i < ns; ++i) {
            long ii = k * NS + i;
            double t = hv[ii] - ll[ii] + lu[ii];
            if (k < N) {
                if (i < NX) for (int l = 0; l < NX; ++l) t += EL(Ak, l, i, NX) * p1[l];
                else for (int l = 0; l < NX; ++l) t += EL(Bk, l, i - NX, NX) * p1[l];
            }
            if (k > 0 && i < NX) t -= pi[(k - 1) * NX + i];
            if (k == N) for (int j = 0; j < NE; ++j) if (eidx[j] == i) t += nu[j];
            if (k > 0 || i >= NX) r = dmax(r, fabs(t));
        }
    }
    return r;
}

/* Solve the QP. In: H, g, A, B, c, lb, ub, d0, eidx/e, the warm start v (primal) and lam (2 nv:
 * lower then upper bound multipliers, >= 0), opt = {tol, max_iter, t_min, lam_min, verbose, split}.
 * Out: v, lam, pi (N NX costates), nu (NE), stats = {iterations, mu, res_stat, res_eq, status}.
 * Returns 0 converged, 1 iteration limit, 2 Fuu not positive definite, 3 terminal Schur
 * complement not positive definite, 4 not finite, 5 infeasible (multipliers diverge), 6 stalled
 * (five primal steps below 1e-3 in a row with the residuals above tol: infeasible or nearly so).
 *
 * The linear residuals (bounds, dynamics, terminal) of the primal iterate shrink by exactly
 * (1 - alpha_primal) per step, so they are tracked by one scale factor and recomputed from
 * scratch only before convergence is declared. */
int pmpc_ipm_solve(long N, const double *H, const double *g, const double *A, const double *B, const double *c,
                   const double *lb, const double *ub, const double *d0, const int *eidx, const double *e,
                   double *v, double *lam, double *pi, double *nu, const double *opt, double *stats, double *work)
{
    const long nv = nv_of(N);
    const double tol = opt[0];
    const int max_iter = (int)opt[1];
    const double t_min = opt[2], lam_min = opt[3];
    const int verbose = opt[4] > 0, split = opt[5] > 0;
    fact_t f;
    double *w = work;
    f.N = N;
    f.P = w; w += (N + 1) * SZ_P;
    f.Pi = w; w += (N + 1) * SZ_PI;
    f.K = w; w += N * SZ_K;
    f.L = w; w += N * SZ_L;
    f.G = w; w += N * SZ_G;
    f.S = w; w += NE * NE + 8;
    double *tl = w; w += nv;
    double *tu = w; w += nv;
    double *ll = lam, *lu = lam + nv;
    double *ml = w; w += nv; /* 1 where the lower bound exists */
    double *mu_ = w; w += nv;
    double *sig = w; w += nv;
    double *q = w; w += nv;
    double *rl = w; w += nv;
    double *ru = w; w += nv;
    double *dv = w; w += nv;
    double *dtl = w; w += nv;
    double *dtu = w; w += nv;
    double *dll = w; w += nv;
    double *dlu = w; w += nv;
    double *hv = w; w += nv;
    double *itl = w; w += nv; /* 1 / slack, per iteration */
    double *itu = w; w += nv;
    double *ct = w; w += (N + 1) * NX;
    double *pvec = w; w += (N + 1) * NX;
    double *pin = w; w += (N + 1) * NX;
    double nun[NE > 0 ? NE : 1], et[NE > 0 ? NE : 1];

    /* which bounds exist: not for s_0 (fixed) nor the fixed terminal entries */
    long ncon = 0;
    for (long i = 0; i < nv; ++i) {
        ml[i] = (lb[i] > -BIG && i >= NX) ? 1.0 : 0.0;
        mu_[i] = (ub[i] < BIG && i >= NX) ? 1.0 : 0.0;
    }
    for (int j = 0; j < NE; ++j) ml[N * NS + eidx[j]] = mu_[N * NS + eidx[j]] = 0.0;
    for (int i = 0; i < NX; ++i) v[i] = d0[i];
    double gscale = 1.0;
    for (long i = NX; i < nv; ++i) gscale = dmax(gscale, fabs(g[i]));
    for (long i = 0; i < nv; ++i) {
        /* slack floors relative to the width of the box (or 1 for a one-sided bound) */
        double width = (ml[i] != 0.0 && mu_[i] != 0.0) ? dmax(dmin(ub[i] - lb[i], 1e3), 1e-6) : 1.0;
        double tfloor = t_min * width;
        if (ml[i] != 0.0) {
            ++ncon;
            tl[i] = dmax(v[i] - lb[i], tfloor);
            ll[i] = dmax(ll[i], lam_min);
        } else { tl[i] = 1.0; ll[i] = 0.0; }
        if (mu_[i] != 0.0) {
            ++ncon;
            tu[i] = dmax(ub[i] - v[i], tfloor);
            lu[i] = dmax(lu[i], lam_min);
        } else { tu[i] = 1.0; lu[i] = 0.0; }
    }
    for (long i = 0; i < N * NX; ++i) pi[i] = 0.0;
    for (int j = 0; j < NE; ++j) nu[j] = 0.0;
    int status = 1, it = 0, exact = 1, stalled = 0;
    double rs = 1.0; /* the true linear residuals are rs * (rl, ru, ct, et) */
    double res_eq = residuals(N, A, B, c, lb, ub, e, eidx, ml, mu_, v, tl, tu, rl, ru, ct, et);
    double mu = 0.0, res_stat = -1.0, mu_start = 1.0;
    for (it = 0; it <= max_iter; ++it) {
        /* one pass: complementarity, barrier diagonal and the predictor's right-hand side */
        mu = 0.0;
        for (long k = 0; k <= N; ++k) {
            const int ns = k < N ? NS : NX;
            const double *Hk = H + k * NS * NS, *vk = v + k * NS;
            for (int i = 0; i < ns; ++i) {
                const long ii = k * NS + i;
                double t = g[ii], sg = 0.0;
                for (int l = 0; l < ns; ++l) t += EL(Hk, i, l, ns) * vk[l];
                hv[ii] = t;
                if (ml[ii] != 0.0) {
                    itl[ii] = 1.0 / tl[ii];
                    const double r = ll[ii] * itl[ii];
                    sg += r;
                    t += r * rs * rl[ii];
                    mu += tl[ii] * ll[ii];
                }
                if (mu_[ii] != 0.0) {
                    itu[ii] = 1.0 / tu[ii];
                    const double r = lu[ii] * itu[ii];
                    sg += r;
                    t -= r * rs * ru[ii];
                    mu += tu[ii] * lu[ii];
                }
                sig[ii] = sg;
                q[ii] = t;
            }
        }
        mu = ncon > 0 ? mu / ncon : 0.0;
        if (it == 0) mu_start = dmax(mu, 1.0);
        res_stat = -1.0;
        if (it > 0 && mu <= tol && res_eq <= tol) {
            int recomputed = 0;
            if (!exact) {
                /* confirm with the residuals computed from scratch (v is unchanged, so is hv) */
                res_eq = residuals(N, A, B, c, lb, ub, e, eidx, ml, mu_, v, tl, tu, rl, ru, ct, et);
                rs = 1.0;
                exact = recomputed = 1;
            }
            if (res_eq <= tol) res_stat = stationarity(N, hv, A, B, eidx, ll, lu, pi, nu);
            /* not converged after all: the pass's right-hand side used the tracked residuals, redo it */
            if (recomputed && !(res_eq <= tol && res_stat <= tol * gscale) && it < max_iter) { --it; continue; }
        } else if (it == max_iter) {
            res_stat = stationarity(N, hv, A, B, eidx, ll, lu, pi, nu);
        }
        if (verbose) fprintf(stderr, "ipm %3d mu %.3e res_eq %.3e res_stat %.3e\n", it, mu, res_eq, res_stat);
        if (!(isfinite(mu) && isfinite(res_eq) && isfinite(res_stat))) { status = 4; break; }
        if (res_stat >= 0.0 && res_stat <= tol * gscale && mu <= tol && res_eq <= tol) { status = 0; break; }
        if (it == max_iter) { status = 1; break; }
        /* multipliers growing without bound while the residuals stay: no feasible point */
        if (mu > 1e12 * mu_start && res_eq > tol) { status = 5; break; }
        if (stalled >= 5) { status = 6; break; }

        int fs = factorize(&f, H, A, B, sig, eidx);
        if (fs) { status = fs; break; }
        double ets[NE > 0 ? NE : 1];
        for (int j = 0; j < NE; ++j) ets[j] = rs * et[j];
        lq_solve(&f, A, B, q, ct, rs, ets, pvec, dv, pin, nun, 0);
        /* affine step: lengths, and the complementarity it would reach (for the centring). The ratio
         * test divides only where the current length would cross the boundary: the result is the
         * same minimum, without a division per entry. */
        double ap = 1.0, ad = 1.0, s_tdl = 0.0, s_ldt = 0.0, s_dd = 0.0, s_tl = 0.0;
        for (long i = 0; i < nv; ++i) {
            if (ml[i] != 0.0) {
                const double dt = dv[i] + rs * rl[i], dl = -ll[i] - ll[i] * itl[i] * dt;
                dtl[i] = dt; dll[i] = dl;
                if (tl[i] + ap * dt < 0) ap = -tl[i] / dt;
                if (ll[i] + ad * dl < 0) ad = -ll[i] / dl;
                s_tl += tl[i] * ll[i]; s_tdl += tl[i] * dl; s_ldt += ll[i] * dt; s_dd += dt * dl;
            }
            if (mu_[i] != 0.0) {
                const double dt = -dv[i] + rs * ru[i], dl = -lu[i] - lu[i] * itu[i] * dt;
                dtu[i] = dt; dlu[i] = dl;
                if (tu[i] + ap * dt < 0) ap = -tu[i] / dt;
                if (lu[i] + ad * dl < 0) ad = -lu[i] / dl;
                s_tl += tu[i] * lu[i]; s_tdl += tu[i] * dl; s_ldt += lu[i] * dt; s_dd += dt * dl;
            }
        }
        if (!split) ap = ad = dmin(ap, ad);
        double mu_aff = ncon > 0 ? (s_tl + ad * s_tdl + ap * s_ldt + ap * ad * s_dd) / ncon : 0.0;
        double sigma = mu > 0 ? pow(dmax(mu_aff, 0.0) / mu, 3) : 0.0;
        if (sigma > 1.0) sigma = 1.0;
        /* do not drive complementarity far below the tolerance: the barrier Hessian would blow up */
        const double smu = dmax(sigma * mu, dmin(mu, 0.1 * tol));
        /* corrector: complementarity target smu - dt_aff dlam_aff; kappa/t kept in dll/dlu */
        for (long i = 0; i < nv; ++i) {
            if (ml[i] != 0.0) {
                const double kt = (smu - dtl[i] * dll[i]) * itl[i];
                q[i] -= kt;
                dll[i] = kt;
            }
            if (mu_[i] != 0.0) {
                const double kt = (smu - dtu[i] * dlu[i]) * itu[i];
                q[i] += kt;
                dlu[i] = kt;
            }
        }
        lq_solve(&f, A, B, q, ct, rs, ets, pvec, dv, pin, nun, 1);
        ap = 1.0; ad = 1.0;
        for (long i = 0; i < nv; ++i) {
            if (ml[i] != 0.0) {
                const double dt = dv[i] + rs * rl[i], dl = dll[i] - ll[i] * itl[i] * dt - ll[i];
                dtl[i] = dt; dll[i] = dl;
                if (tl[i] + ap * dt < 0) ap = -tl[i] / dt;
                if (ll[i] + ad * dl < 0) ad = -ll[i] / dl;
            }
            if (mu_[i] != 0.0) {
                const double dt = -dv[i] + rs * ru[i], dl = dlu[i] - lu[i] * itu[i] * dt - lu[i];
                dtu[i] = dt; dlu[i] = dl;
                if (tu[i] + ap * dt < 0) ap = -tu[i] / dt;
                if (lu[i] + ad * dl < 0) ad = -lu[i] / dl;
            }
        }
        const double tau = dmax(0.99, 1.0 - mu);
        ap = dmin(1.0, tau * ap);
        ad = dmin(1.0, tau * ad);
        if (!split) ap = ad = dmin(ap, ad);
        if (verbose) fprintf(stderr, "    sigma %.2e alpha primal %.3e dual %.3e\n", sigma, ap, ad);
        /* a primal iterate that cannot move (steps below 1e-3 five times in a row) while the
         * residuals stay: measured on the arm's infeasible QPs, which otherwise take 20-30 iterations */
        stalled = (ap < 1e-3 && res_eq > tol) ? stalled + 1 : 0;
        for (long i = 0; i < nv; ++i) {
            v[i] += ap * dv[i];
            if (ml[i] != 0.0) { tl[i] += ap * dtl[i]; ll[i] += ad * dll[i]; }
            if (mu_[i] != 0.0) { tu[i] += ap * dtu[i]; lu[i] += ad * dlu[i]; }
        }
        /* the first iteration's pi, nu: the full-step values (there is no previous estimate) */
        const double api = it == 0 ? 1.0 : ad;
        for (long i = 0; i < N * NX; ++i) pi[i] += api * (pin[i] - pi[i]);
        for (int j = 0; j < NE; ++j) nu[j] += api * (nun[j] - nu[j]);
        rs *= 1.0 - ap;
        res_eq *= 1.0 - ap;
        exact = 0;
    }
    stats[0] = it;
    stats[1] = mu;
    stats[2] = res_stat;
    stats[3] = res_eq;
    stats[4] = status;
    return status;
}
