/*
 * formation_floor.c -- the C floor of the engine benchmark.
 *
 * A hand-written C implementation of the formation framework with ideal
 * links and no correction QP: the same equations as the project's blocks,
 * integrated with the engine's RK4 at a fixed step.  `formation-blocks bench`
 * builds it with the system C compiler, runs it beside the engine in the same
 * run and reports engine / floor ratios; tests/test_floor.py checks that its
 * trajectories agree with fb.simulate, which is what makes the floor honest.
 *
 * Blocks, each once (thesis numbers, ERRATA in ../shared/thesis/ERRATA.md):
 *   reference trajectory   piecewise-constant xi_ddot^r integrated in closed
 *                          form (5.5)-(5.10), ERRATA C10
 *   reference controller   u^r = ddxi_r + kd (dxi_r - dxi_c) + kp (xi_r - xi_c)
 *                          (4.16, ERRATA E5); no QP: ddxi_c = u^r
 *   ideal links            (4.4) solved jointly (ERRATA C4):
 *                          dxi_j = dxi_c - kappa (xi_j - xi_c),
 *                          xi_nbr_i = sum_j w_ij xi_j + w_vl,i xi_c,
 *                          dxi_nbr_i = sum_j w_ij dxi_j + w_vl,i dxi_c
 *   reference consensus    dxi_i = dxi_nbr_i - kappa (xi_i - xi_nbr_i) (4.4),
 *                          rd_i = xi_i[0:3] + W_R_R(delta_i) r_rel,i (4.5), E1
 *   max-distance           zeta = [max_i p_i; min_i p_i], p_i = W_R_R r_rel,i
 *                          (4.6), ERRATA C5; at output instants (an output only:
 *                          without the QP it does not feed back)
 *   position controller    (3.51), (3.60) with ERRATA E3, tilt clipped (C3)
 *   attitude controller    (3.59) ERRATA E2, (3.50)
 *   altitude/yaw           (3.35)-(3.36), (3.40); f_t clipped to [0, f_t,max] (C3)
 *   quadrotor              (3.29)-(3.34) with quadratic drag (3.11)-(3.12)
 *
 * Usage:  formation_floor INPUT OUTPUT
 *   INPUT   whitespace-separated numbers, written by formation_blocks.analysis.floor
 *   OUTPUT  binary float64: for each output instant, the state (layout below)
 *           then zeta (6 values)
 * stdout: one JSON line with the best CPU and wall time over the repeats.
 *
 * State layout: [xi_c(6) dxi_c(6)] then per vehicle i: quadrotor (12:
 * x y z phi theta psi xdot ydot zdot phidot thetadot psidot) and xi_i (6).
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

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

/* the whole right-hand side at (t, x), with the trajectory evaluated at t.
 * Every libm call clobbers all vector registers, so the six sine/cosine pairs of
 * a vehicle are taken first, before the values they would force to the stack. */
static void rhs(const Model *restrict M, const Reference *restrict ref,
                const double *restrict x, double *restrict dx)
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
    const double *X = x + 12;
    double *DX = dx + 12;
    for (int i = 0; i < n; ++i) {
        const double *q = X + VEH * i, *xi = q + 12;
        double *dq = DX + VEH * i, *dxi = dq + 12;
        double sa, ca, sb, cb, sg, cg, sphi, cphi, sth, cth, spsi, cpsi;
        sa = sin(xi[3]), ca = cos(xi[3]);
        sb = sin(xi[4]), cb = cos(xi[4]);
        sg = sin(xi[5]), cg = cos(xi[5]);
        sphi = sin(q[3]), cphi = cos(q[3]);
        sth = sin(q[4]), cth = cos(q[4]);
        spsi = sin(q[5]), cpsi = cos(q[5]);
        /* ideal links: neighbours' averages at the exact solution of (4.4) */
        double nb[6], dnb[6];
        for (int k = 0; k < 6; ++k) {
            nb[k] = w_vl[i] * xc[k];
            dnb[k] = w_vl[i] * dxc[k];
        }
        for (int e = rowptr[i]; e < rowptr[i + 1]; ++e) {
            const double wij = w[e], *xj = X + VEH * col[e] + 12;
            for (int k = 0; k < 6; ++k) {
                nb[k] += wij * xj[k];
                dnb[k] += wij * (dxc[k] - kappa * (xj[k] - xc[k]));
            }
        }
        for (int k = 0; k < 6; ++k) dxi[k] = dnb[k] - kappa * (xi[k] - nb[k]); /* (4.4) */
        /* (4.5): W_R_R(delta) r_rel = Rz(gamma) Ry(beta) Rx(alpha) r_rel, as rotate() */
        const double *r = r_rel + 3 * i;
        double x1 = r[0], y1 = ca * r[1] - sa * r[2], z1 = sa * r[1] + ca * r[2];
        double x2 = cb * x1 + sb * z1, z2 = -sb * x1 + cb * z1;
        double xd = xi[0] + (cg * x2 - sg * y1), yd = xi[1] + (sg * x2 + cg * y1);
        double zd = xi[2] + z2;
        /* cascaded PD */
        double theta_des = clip(k1x * (xd - q[0]) - k2x * q[6], theta_max); /* (3.51) */
        double phi_des = clip(-(k1y * (yd - q[1]) - k2y * q[7]), phi_max);  /* (3.60) E3 */
        double u2 = k1phi * (phi_des - q[3]) - k2phi * q[9];       /* (3.59) E2 */
        double u3 = k1theta * (theta_des - q[4]) - k2theta * q[10]; /* (3.50) */
        double u1t = k1z * (zd - q[2]) - k2z * q[8];                /* (3.36) */
        double u1 = (u1t + m * g) / (cth * cphi);                   /* (3.35) */
        u1 = lo(hi(u1, 0.0), ft_max);                               /* ERRATA C3 */
        double u4 = k1psi * (0.0 - q[5]) - k2psi * q[11]; /* (3.40), psi_des = 0 */
        /* quadrotor (3.29)-(3.34), drag (3.11)-(3.12) */
        for (int k = 0; k < 6; ++k) dq[k] = q[6 + k];
        double vx = q[6], vy = q[7], vz = q[8], um = u1 / m;
        dq[6] = um * (sphi * spsi + cphi * cpsi * sth) - kx * vx * fabs(vx) / m;
        dq[7] = um * (cphi * sth * spsi - cpsi * sphi) - ky * vy * fabs(vy) / m;
        dq[8] = um * cth * cphi - g - kz * vz * fabs(vz) / m;
        dq[9] = u2;
        dq[10] = u3;
        dq[11] = u4;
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
        fprintf(stderr, "formation_floor: the input file ends early or holds a non-number\n");
        exit(2);
    }
    return v;
}

static void *alloc(size_t count, size_t size)
{
    void *p = calloc(count ? count : 1, size);
    if (!p) {
        fprintf(stderr, "formation_floor: out of memory\n");
        exit(3);
    }
    return p;
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: formation_floor INPUT OUTPUT\n");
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
        fprintf(stderr, "formation_floor: bad sizes n=%d nnz=%d steps=%ld every=%ld\n", M.n,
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

    double best_cpu = INFINITY, best_wall = INFINITY, total = 0.0;
    long repeats = 0;
    while (repeats < min_repeats || total < min_seconds) {
        double c0 = seconds(CLOCK_PROCESS_CPUTIME_ID), w0 = seconds(CLOCK_MONOTONIC);
        memset(x, 0, nx * sizeof(double)); /* ERRATA C1: at r_rel,i, at rest, xi = 0 */
        for (int i = 0; i < M.n; ++i)
            for (int k = 0; k < 3; ++k) x[12 + VEH * i + k] = M.r_rel[3 * i + k];
        long o = 0;
        memcpy(out, x, nx * sizeof(double));
        max_distance(&M, x, out + nx);
        for (long s = 0; s < steps; ++s) {
            double t = s * dt;
            Reference r0, rh, r1;
            trajectory(&M, t, r0.xr, r0.dxr, r0.ddxr);
            trajectory(&M, t + dt / 2, rh.xr, rh.dxr, rh.ddxr);
            trajectory(&M, t + dt, r1.xr, r1.dxr, r1.ddxr);
            rhs(&M, &r0, x, k1);
            for (size_t k = 0; k < nx; ++k) xs[k] = x[k] + dt / 2 * k1[k];
            rhs(&M, &rh, xs, k2);
            for (size_t k = 0; k < nx; ++k) xs[k] = x[k] + dt / 2 * k2[k];
            rhs(&M, &rh, xs, k3);
            for (size_t k = 0; k < nx; ++k) xs[k] = x[k] + dt * k3[k];
            rhs(&M, &r1, xs, k4);
            for (size_t k = 0; k < nx; ++k)
                x[k] += dt / 6 * (k1[k] + 2 * k2[k] + 2 * k3[k] + k4[k]);
            if ((s + 1) % every == 0) {
                double *row = out + (size_t)(++o) * (nx + 6);
                memcpy(row, x, nx * sizeof(double));
                max_distance(&M, x, row + nx);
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
