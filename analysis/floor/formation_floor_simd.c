/*
 * formation_floor_simd.c -- the vectorised C floor of the engine benchmark.
 *
 * The equations, constants, trajectory, RK4 and files of formation_floor.c
 * (see its header for the blocks and their thesis equations), with the state
 * held as structure-of-arrays inside the integration (each of a vehicle's 18
 * states a contiguous array over the vehicles) so that the vehicle loop runs
 * under `#pragma omp simd` and calls glibc's vector sine and cosine (libmvec,
 * _ZGV... entry points) instead of the scalar sincos.  The neighbour sums of
 * the ideal links (a sparse gather) stay a scalar pass before that loop.
 *
 * Built by formation_blocks.analysis.cfloor with -O3 -march=native -std=c11
 * -fopenmp-simd (no -ffast-math, no FMA contraction): the arithmetic is the
 * scalar floor's, term by term, except the vector sine and cosine (a few ulp
 * from glibc's scalar ones), so its trajectories differ from the scalar
 * floor's by rounding only; tests/test_floor.py measures by how much.
 *
 * Usage and the output layout (AoS, as formation_floor.c) are the same.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#if defined(__x86_64__) && !defined(__FAST_MATH__)
/* glibc declares its vector variants only under -ffast-math; declared here, the
 * vectoriser may call them (libmvec provides the SSE, AVX, AVX2 and AVX-512
 * variants that `declare simd` assumes) while the rest stays strict IEEE. */
#pragma omp declare simd notinbranch
extern double sin(double);
#pragma omp declare simd notinbranch
extern double cos(double);
#endif

typedef struct {
    /* quadrotor (Table 5.2) */
    double m, g, kx, ky, kz, theta_max, phi_max, ft_max;
    /* vehicle gains (Table 5.2) */
    double k1z, k2z, k1psi, k2psi, k1theta, k2theta, k1phi, k2phi, k1x, k2x, k1y, k2y;
    /* reference controller (Table 5.3), consensus gain */
    double kp, kd, kappa;
    /* trajectory */
    double xi0[6], xidot0[6];
    int nseg;
    int *seg_comp;
    double *seg_t0, *seg_t1, *seg_a;
    /* formation */
    int n;
    double *r_rel;        /* n x 3 */
    double *w_vl;         /* n */
    int *rowptr, *col;    /* CSR of w_ij = a_ij / eta_i */
    double *w;
} Model;

#define VEH 18 /* 12 quadrotor states + 6 consensus states per vehicle */

/* Minimum and maximum by comparison.  Under strict IEEE (no -ffast-math) the
 * compiler cannot inline fmin/fmax (their NaN rules) and calls libm for each. */
static inline double lo(double a, double b) { return b < a ? b : a; }
static inline double hi(double a, double b) { return b > a ? b : a; }

/* (5.5)-(5.10), ERRATA C10: closed form of a piecewise-constant xi_ddot^r */
static void trajectory(const Model *M, double t, double *xi, double *dxi, double *ddxi)
{
    for (int k = 0; k < 6; ++k) {
        xi[k] = M->xi0[k] + M->xidot0[k] * t;
        dxi[k] = M->xidot0[k];
        ddxi[k] = 0.0;
    }
    for (int s = 0; s < M->nseg; ++s) {
        int k = M->seg_comp[s];
        double a = M->seg_a[s], t0 = M->seg_t0[s], span = M->seg_t1[s] - t0;
        double tau = lo(hi(t - t0, 0.0), span);
        double after = hi(t - t0 - span, 0.0);
        if (t >= t0 && t < M->seg_t1[s]) ddxi[k] += a;
        dxi[k] += a * tau;
        xi[k] += a * (tau * tau / 2 + span * after);
    }
}

/* W_R_R(delta) r = Rz(gamma) Ry(beta) Rx(alpha) r, ERRATA E1 */
static inline void rotate(const double *delta, const double *r, double *out)
{
    double ca = cos(delta[0]), sa = sin(delta[0]);
    double cb = cos(delta[1]), sb = sin(delta[1]);
    double cg = cos(delta[2]), sg = sin(delta[2]);
    double x1 = r[0], y1 = ca * r[1] - sa * r[2], z1 = sa * r[1] + ca * r[2]; /* Rx */
    double x2 = cb * x1 + sb * z1, z2 = -sb * x1 + cb * z1;                  /* Ry */
    out[0] = cg * x2 - sg * y1;                                               /* Rz */
    out[1] = sg * x2 + cg * y1;
    out[2] = z2;
}

static inline double clip(double v, double b) { return lo(hi(v, -b), b); }

/* the reference (4.16) needs xi^r at the stage's time: RK4's two midpoint
 * stages share one evaluation */
typedef struct {
    double xr[6], dxr[6], ddxr[6];
} Reference;

/* state layout inside the integration: [xi_c(6) dxi_c(6)], then component c of
 * vehicle i at 12 + c n + i (c as in the file layout: 12 quadrotor, 6 xi) */
#define AT(base, c, n) ((base) + 12 + (size_t)(c) * (size_t)(n))

/* the whole right-hand side at (t, x), the trajectory evaluated at t; nb and
 * dnb (6 n each) are scratch for the neighbours' averages, trig (12 n) for the
 * sines and cosines */
static void rhs(const Model *restrict M, const Reference *restrict ref,
                const double *restrict x, double *restrict dx, double *restrict nb,
                double *restrict dnb, double *restrict trig)
{
    const double *xc = x, *dxc = x + 6;
    const double kappa = M->kappa, kp = M->kp, kd = M->kd;
    const double m = M->m, g = M->g, kx = M->kx, ky = M->ky, kz = M->kz;
    const double theta_max = M->theta_max, phi_max = M->phi_max, ft_max = M->ft_max;
    const double k1x = M->k1x, k2x = M->k2x, k1y = M->k1y, k2y = M->k2y;
    const double k1z = M->k1z, k2z = M->k2z, k1psi = M->k1psi, k2psi = M->k2psi;
    const double k1phi = M->k1phi, k2phi = M->k2phi, k1theta = M->k1theta, k2theta = M->k2theta;
    const double *restrict w_vl = M->w_vl, *restrict w = M->w, *restrict r_rel = M->r_rel;
    const int *restrict rowptr = M->rowptr, *restrict col = M->col;
    const int n = M->n;
    for (int k = 0; k < 6; ++k) { /* (4.16), ERRATA E5 */
        dx[k] = dxc[k];
        dx[6 + k] = ref->ddxr[k] + kd * (ref->dxr[k] - dxc[k]) + kp * (ref->xr[k] - xc[k]);
    }
    /* ideal links: neighbours' averages at the exact solution of (4.4); a gather,
     * in the scalar floor's order of terms */
    for (int k = 0; k < 6; ++k) { /* one component at a time: its n values stay in cache */
        const double *xk = AT(x, 12 + k, n), c = xc[k], dc = dxc[k];
        double *nbk = nb + (size_t)k * n, *dnbk = dnb + (size_t)k * n;
        for (int i = 0; i < n; ++i) {
            double s = w_vl[i] * c, ds = w_vl[i] * dc;
            for (int e = rowptr[i]; e < rowptr[i + 1]; ++e) {
                const double wij = w[e], xj = xk[col[e]];
                s += wij * xj;
                ds += wij * (dc - kappa * (xj - c));
            }
            nbk[i] = s;
            dnbk[i] = ds;
        }
    }
    const double *X = AT(x, 0, n), *Y = AT(x, 1, n), *Z = AT(x, 2, n);
    const double *PHI = AT(x, 3, n), *TH = AT(x, 4, n), *PSI = AT(x, 5, n);
    const double *VX = AT(x, 6, n), *VY = AT(x, 7, n), *VZ = AT(x, 8, n);
    const double *P = AT(x, 9, n), *Q = AT(x, 10, n), *R = AT(x, 11, n);
    const double *XI0 = AT(x, 12, n), *XI1 = AT(x, 13, n), *XI2 = AT(x, 14, n);
    const double *XI3 = AT(x, 15, n), *XI4 = AT(x, 16, n), *XI5 = AT(x, 17, n);
    double *dX = AT(dx, 0, n), *dY = AT(dx, 1, n), *dZ = AT(dx, 2, n);
    double *dPHI = AT(dx, 3, n), *dTH = AT(dx, 4, n), *dPSI = AT(dx, 5, n);
    double *dVX = AT(dx, 6, n), *dVY = AT(dx, 7, n), *dVZ = AT(dx, 8, n);
    double *dP = AT(dx, 9, n), *dQ = AT(dx, 10, n), *dR = AT(dx, 11, n);
    double *dXI = AT(dx, 12, n);
    const double *XI = AT(x, 12, n);
    for (int k = 0; k < 6; ++k) { /* (4.4) */
        const double *xi = XI + (size_t)k * n, *s = nb + (size_t)k * n, *ds = dnb + (size_t)k * n;
        double *d = dXI + (size_t)k * n;
#pragma omp simd
        for (int i = 0; i < n; ++i) d[i] = ds[i] - kappa * (xi[i] - s[i]);
    }
    /* the twelve sines and cosines first, in a loop of their own: GCC 12 does not
     * if-convert (the clips below) a loop that calls a vector function */
    double *sa_ = trig, *ca_ = trig + (size_t)n, *sb_ = trig + 2 * (size_t)n;
    double *cb_ = trig + 3 * (size_t)n, *sg_ = trig + 4 * (size_t)n, *cg_ = trig + 5 * (size_t)n;
    double *sphi_ = trig + 6 * (size_t)n, *cphi_ = trig + 7 * (size_t)n;
    double *sth_ = trig + 8 * (size_t)n, *cth_ = trig + 9 * (size_t)n;
    double *spsi_ = trig + 10 * (size_t)n, *cpsi_ = trig + 11 * (size_t)n;
#pragma omp simd
    for (int i = 0; i < n; ++i) {
        sa_[i] = sin(XI3[i]), ca_[i] = cos(XI3[i]);
        sb_[i] = sin(XI4[i]), cb_[i] = cos(XI4[i]);
        sg_[i] = sin(XI5[i]), cg_[i] = cos(XI5[i]);
        sphi_[i] = sin(PHI[i]), cphi_[i] = cos(PHI[i]);
        sth_[i] = sin(TH[i]), cth_[i] = cos(TH[i]);
        spsi_[i] = sin(PSI[i]), cpsi_[i] = cos(PSI[i]);
    }
#pragma omp simd
    for (int i = 0; i < n; ++i) {
        const double sa = sa_[i], ca = ca_[i], sb = sb_[i], cb = cb_[i], sg = sg_[i], cg = cg_[i];
        const double sphi = sphi_[i], cphi = cphi_[i], sth = sth_[i], cth = cth_[i];
        const double spsi = spsi_[i], cpsi = cpsi_[i];
        /* (4.5): W_R_R(delta) r_rel = Rz(gamma) Ry(beta) Rx(alpha) r_rel, as rotate() */
        const double r0 = r_rel[3 * i], r1 = r_rel[3 * i + 1], r2 = r_rel[3 * i + 2];
        const double x1 = r0, y1 = ca * r1 - sa * r2, z1 = sa * r1 + ca * r2;
        const double x2 = cb * x1 + sb * z1, z2 = -sb * x1 + cb * z1;
        const double xd = XI0[i] + (cg * x2 - sg * y1), yd = XI1[i] + (sg * x2 + cg * y1);
        const double zd = XI2[i] + z2;
        /* cascaded PD */
        const double theta_des = clip(k1x * (xd - X[i]) - k2x * VX[i], theta_max); /* (3.51) */
        const double phi_des = clip(-(k1y * (yd - Y[i]) - k2y * VY[i]), phi_max); /* (3.60) E3 */
        const double u2 = k1phi * (phi_des - PHI[i]) - k2phi * P[i];      /* (3.59) E2 */
        const double u3 = k1theta * (theta_des - TH[i]) - k2theta * Q[i]; /* (3.50) */
        const double u1t = k1z * (zd - Z[i]) - k2z * VZ[i];              /* (3.36) */
        const double u1 = lo(hi((u1t + m * g) / (cth * cphi), 0.0), ft_max); /* (3.35), C3 */
        const double u4 = k1psi * (0.0 - PSI[i]) - k2psi * R[i]; /* (3.40), psi_des = 0 */
        /* quadrotor (3.29)-(3.34), drag (3.11)-(3.12) */
        const double vx = VX[i], vy = VY[i], vz = VZ[i], um = u1 / m;
        dX[i] = vx;
        dY[i] = vy;
        dZ[i] = vz;
        dPHI[i] = P[i];
        dTH[i] = Q[i];
        dPSI[i] = R[i];
        dVX[i] = um * (sphi * spsi + cphi * cpsi * sth) - kx * vx * fabs(vx) / m;
        dVY[i] = um * (cphi * sth * spsi - cpsi * sphi) - ky * vy * fabs(vy) / m;
        dVZ[i] = um * cth * cphi - g - kz * vz * fabs(vz) / m;
        dP[i] = u2;
        dQ[i] = u3;
        dR[i] = u4;
    }
}

/* one output row: the state in the file's layout (per vehicle, 18 states) */
static void store(int n, const double *x, double *row)
{
    memcpy(row, x, 12 * sizeof(double));
    for (int c = 0; c < VEH; ++c) {
        const double *src = AT(x, c, n);
        for (int i = 0; i < n; ++i) row[12 + VEH * i + c] = src[i];
    }
}

/* (4.6), ERRATA C5 */
static void max_distance(const Model *M, const double *x, double *zeta)
{
    for (int k = 0; k < 3; ++k) {
        zeta[k] = -INFINITY;
        zeta[3 + k] = INFINITY;
    }
    for (int i = 0; i < M->n; ++i) {
        double p[3];
        rotate(x + 12 + VEH * i + 12 + 3, M->r_rel + 3 * i, p);
        for (int k = 0; k < 3; ++k) {
            zeta[k] = hi(zeta[k], p[k]);
            zeta[3 + k] = lo(zeta[3 + k], p[k]);
        }
    }
}

static double seconds(clockid_t clock)
{
    struct timespec ts;
    clock_gettime(clock, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static double next(FILE *f)
{
    double v;
    if (fscanf(f, "%lf", &v) != 1) {
        fprintf(stderr, "formation_floor_simd: the input file ends early or holds a non-number\n");
        exit(2);
    }
    return v;
}

static void *alloc(size_t count, size_t size)
{
    void *p = calloc(count ? count : 1, size);
    if (!p) {
        fprintf(stderr, "formation_floor_simd: out of memory\n");
        exit(3);
    }
    return p;
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: formation_floor_simd INPUT OUTPUT\n");
        return 2;
    }
    FILE *f = fopen(argv[1], "r");
    if (!f) {
        perror(argv[1]);
        return 2;
    }
    Model M;
    memset(&M, 0, sizeof M);
    double *fields[] = {&M.m, &M.g, &M.kx, &M.ky, &M.kz, &M.theta_max, &M.phi_max, &M.ft_max,
                        &M.k1z, &M.k2z, &M.k1psi, &M.k2psi, &M.k1theta, &M.k2theta, &M.k1phi,
                        &M.k2phi, &M.k1x, &M.k2x, &M.k1y, &M.k2y, &M.kp, &M.kd, &M.kappa};
    for (size_t k = 0; k < sizeof fields / sizeof fields[0]; ++k) *fields[k] = next(f);
    double dt = next(f);
    long steps = (long)next(f), every = (long)next(f), min_repeats = (long)next(f);
    double min_seconds = next(f);
    for (int k = 0; k < 6; ++k) M.xi0[k] = next(f);
    for (int k = 0; k < 6; ++k) M.xidot0[k] = next(f);
    M.nseg = (int)next(f);
    M.seg_comp = alloc(M.nseg, sizeof(int));
    M.seg_t0 = alloc(M.nseg, sizeof(double));
    M.seg_t1 = alloc(M.nseg, sizeof(double));
    M.seg_a = alloc(M.nseg, sizeof(double));
    for (int s = 0; s < M.nseg; ++s) {
        M.seg_comp[s] = (int)next(f);
        M.seg_t0[s] = next(f);
        M.seg_t1[s] = next(f);
        M.seg_a[s] = next(f);
    }
    M.n = (int)next(f);
    int nnz = (int)next(f);
    if (M.n < 1 || nnz < 0 || steps < 1 || every < 1 || steps % every) {
        fprintf(stderr, "formation_floor_simd: bad sizes n=%d nnz=%d steps=%ld every=%ld\n", M.n,
                nnz, steps, every);
        return 2;
    }
    M.r_rel = alloc(3 * (size_t)M.n, sizeof(double));
    M.w_vl = alloc(M.n, sizeof(double));
    M.rowptr = alloc(M.n + 1, sizeof(int));
    M.col = alloc(nnz, sizeof(int));
    M.w = alloc(nnz, sizeof(double));
    for (int k = 0; k < 3 * M.n; ++k) M.r_rel[k] = next(f);
    for (int k = 0; k < M.n; ++k) M.w_vl[k] = next(f);
    for (int k = 0; k <= M.n; ++k) M.rowptr[k] = (int)next(f);
    for (int k = 0; k < nnz; ++k) M.col[k] = (int)next(f);
    for (int k = 0; k < nnz; ++k) M.w[k] = next(f);
    fclose(f);

    size_t nx = 12 + VEH * (size_t)M.n;
    long nout = steps / every + 1;
    double *x = alloc(nx, sizeof(double)), *xs = alloc(nx, sizeof(double));
    double *k1 = alloc(nx, sizeof(double)), *k2 = alloc(nx, sizeof(double));
    double *k3 = alloc(nx, sizeof(double)), *k4 = alloc(nx, sizeof(double));
    double *out = alloc((size_t)nout * (nx + 6), sizeof(double));
    double *nb = alloc(6 * (size_t)M.n, sizeof(double)), *dnb = alloc(6 * (size_t)M.n, sizeof(double));
    double *trig = alloc(12 * (size_t)M.n, sizeof(double));

    double best_cpu = INFINITY, best_wall = INFINITY, total = 0.0;
    long repeats = 0;
    while (repeats < min_repeats || total < min_seconds) {
        double c0 = seconds(CLOCK_PROCESS_CPUTIME_ID), w0 = seconds(CLOCK_MONOTONIC);
        memset(x, 0, nx * sizeof(double)); /* ERRATA C1: at r_rel,i, at rest, xi = 0 */
        for (int i = 0; i < M.n; ++i)
            for (int k = 0; k < 3; ++k) AT(x, k, M.n)[i] = M.r_rel[3 * i + k];
        long o = 0;
        store(M.n, x, out);
        max_distance(&M, out, out + nx);
        for (long s = 0; s < steps; ++s) {
            double t = s * dt;
            Reference r0, rh, r1;
            trajectory(&M, t, r0.xr, r0.dxr, r0.ddxr);
            trajectory(&M, t + dt / 2, rh.xr, rh.dxr, rh.ddxr);
            trajectory(&M, t + dt, r1.xr, r1.dxr, r1.ddxr);
            rhs(&M, &r0, x, k1, nb, dnb, trig);
            for (size_t k = 0; k < nx; ++k) xs[k] = x[k] + dt / 2 * k1[k];
            rhs(&M, &rh, xs, k2, nb, dnb, trig);
            for (size_t k = 0; k < nx; ++k) xs[k] = x[k] + dt / 2 * k2[k];
            rhs(&M, &rh, xs, k3, nb, dnb, trig);
            for (size_t k = 0; k < nx; ++k) xs[k] = x[k] + dt * k3[k];
            rhs(&M, &r1, xs, k4, nb, dnb, trig);
            for (size_t k = 0; k < nx; ++k)
                x[k] += dt / 6 * (k1[k] + 2 * k2[k] + 2 * k3[k] + k4[k]);
            if ((s + 1) % every == 0) {
                double *row = out + (size_t)(++o) * (nx + 6);
                store(M.n, x, row);
                max_distance(&M, row, row + nx);
            }
        }
        double cpu = seconds(CLOCK_PROCESS_CPUTIME_ID) - c0, wall = seconds(CLOCK_MONOTONIC) - w0;
        best_cpu = fmin(best_cpu, cpu);
        best_wall = fmin(best_wall, wall);
        total += wall;
        ++repeats;
    }
    FILE *g = fopen(argv[2], "wb");
    if (!g || fwrite(out, sizeof(double), (size_t)nout * (nx + 6), g) != (size_t)nout * (nx + 6)) {
        perror(argv[2]);
        return 4;
    }
    fclose(g);
    printf("{\"cpu_s\": %.9g, \"wall_s\": %.9g, \"repeats\": %ld, \"nstates\": %zu, "
           "\"rhs_per_run\": %ld}\n",
           best_cpu, best_wall, repeats, nx, 4 * steps);
    return 0;
}
