/*
 * independent_floor.c -- a second, independent C implementation of the
 * formation with ideal links and no correction QP, written from the thesis
 * text and its ERRATA (not from analysis/floor/formation_floor.c), so that
 * tests/test_floor.py can check the bench's floor against it: two
 * implementations that agree to rounding are unlikely to share a mistyped term.
 *
 * It reads the bench floor's input file and writes the same output (the
 * input and output formats are an interface, not the equations):
 *   independent_floor INPUT OUTPUT
 *   OUTPUT  float64, per output instant: the state then zeta (6 values)
 *   stdout  one JSON line: best CPU and wall time over the repeats
 *
 * Equations (thesis numbering; ERRATA in shared/thesis/ERRATA.md):
 *   quadrotor          (3.29)-(3.34), drag K_aer v|v| (3.11)-(3.13)
 *   altitude           u1 = (k1z e_z - k2z zdot + m g) / (cos th cos ph)  (3.35)-(3.36),
 *                      then clipped to [0, ft_max]                        (C3)
 *   yaw                u4 = k1psi (0 - psi) - k2psi psidot                 (3.40)
 *   x / pitch          th_des = sat(k1x e_x - k2x xdot)                    (3.51)
 *                      u3 = k1th (th_des - th) - k2th thdot                (3.50)
 *   y / roll           ph_des = sat(-(k1y e_y - k2y ydot))                 (3.60), E3
 *                      u2 = k1ph (ph_des - ph) - k2ph phdot                (3.59), E2
 *   reference frame    r_d,i = [x_c,i y_c,i z_c,i] + Rz(g) Ry(b) Rx(a) r_rel,i  (4.5), E1
 *   consensus          (4.4) with the loop of ideal links solved (C4): every
 *                      neighbour's rate is xi_dot_j = xi_dot_c - kappa (xi_j - xi_c)
 *   reference PD       xi_ddot_c = xi_ddot_r + kd (xi_dot_r - xi_dot_c)
 *                                  + kp (xi_r - xi_c)                      (4.16), E5
 *   trajectory         piecewise-constant xi_ddot_r on [t0, t1), exact integrals (C10)
 *   zeta               componentwise max and min of W_R_R(delta_i) r_rel,i (4.6), C5
 *   initial state      at r_rel,i, level, at rest; xi = 0                  (C1)
 * Integration: classic RK4 with a fixed step.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* one vehicle's 18 states, overlaid on the state vector */
typedef struct {
    double x, y, z, phi, theta, psi;
    double vx, vy, vz, p, q, r;
    double xi[6];
} Vehicle;

typedef struct {
    double m, g, kax, kay, kaz, th_max, ph_max, ft_max;
    double k1z, k2z, k1psi, k2psi, k1th, k2th, k1ph, k2ph, k1x, k2x, k1y, k2y;
    double kp, kd, kappa;
} Constants;

typedef struct {
    int comp;
    double t0, t1, a;
} Segment;

static Constants C;
static double XI0[6], XID0[6];
static int NSEG;
static Segment *SEG;
static int N, NNZ;
static double *RREL, *WVL, *WGT; /* r_rel (n x 3), a_i(n+1)/eta_i, a_ij/eta_i */
static int *ROW, *COL;
static double *LINKRATE; /* scratch: each vehicle's xi_dot under ideal links */

static FILE *IN;

static double num(void)
{
    double v;
    if (fscanf(IN, "%lf", &v) != 1) {
        fprintf(stderr, "independent_floor: the input ends early or holds a non-number\n");
        exit(2);
    }
    return v;
}

static void *grab(size_t n)
{
    void *p = malloc(n ? n : 1);
    if (!p) {
        fprintf(stderr, "independent_floor: out of memory\n");
        exit(3);
    }
    return p;
}

/* xi_r, xi_dot_r, xi_ddot_r at time t */
static void reference(double t, double *pos, double *vel, double *acc)
{
    for (int k = 0; k < 6; ++k) {
        pos[k] = XI0[k] + t * XID0[k];
        vel[k] = XID0[k];
        acc[k] = 0.0;
    }
    for (int s = 0; s < NSEG; ++s) {
        const Segment *g = &SEG[s];
        if (t < g->t0) continue;
        if (t < g->t1) { /* inside [t0, t1) */
            double h = t - g->t0;
            acc[g->comp] += g->a;
            vel[g->comp] += g->a * h;
            pos[g->comp] += 0.5 * g->a * h * h;
        } else { /* after: the segment's increments, then coasting */
            double w = g->t1 - g->t0;
            vel[g->comp] += g->a * w;
            pos[g->comp] += 0.5 * g->a * w * w + g->a * w * (t - g->t1);
        }
    }
}

/* R = Rz(gamma) Ry(beta) Rx(alpha), ERRATA E1; out = R r */
static void frame_offset(const double *angles, const double *r, double *out)
{
    double sa = sin(angles[3]), ca = cos(angles[3]);
    double sb = sin(angles[4]), cb = cos(angles[4]);
    double sg = sin(angles[5]), cg = cos(angles[5]);
    double R[3][3] = {
        {cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa},
        {sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa},
        {-sb, cb * sa, cb * ca},
    };
    for (int row = 0; row < 3; ++row)
        out[row] = R[row][0] * r[0] + R[row][1] * r[1] + R[row][2] * r[2];
}

static double saturate(double v, double lo, double hi)
{
    if (v < lo) return lo;
    if (v > hi) return hi;
    return v;
}

static void derivative(double t, const double *s, double *ds)
{
    const double *xc = s, *vc = s + 6;
    double pos[6], vel[6], acc[6];
    reference(t, pos, vel, acc);
    for (int k = 0; k < 6; ++k) {
        ds[k] = vc[k];
        ds[6 + k] = acc[k] + C.kd * (vel[k] - vc[k]) + C.kp * (pos[k] - xc[k]);
    }
    const Vehicle *V = (const Vehicle *)(s + 12);
    Vehicle *D = (Vehicle *)(ds + 12);
    for (int j = 0; j < N; ++j) /* C4: the exact joint solution of the links */
        for (int k = 0; k < 6; ++k)
            LINKRATE[6 * j + k] = vc[k] - C.kappa * (V[j].xi[k] - xc[k]);
    for (int i = 0; i < N; ++i) {
        const Vehicle *v = &V[i];
        Vehicle *d = &D[i];
        for (int k = 0; k < 6; ++k) { /* (4.4) as printed, a_ij / eta_i in WGT */
            double rate = WVL[i] * (vc[k] - C.kappa * (v->xi[k] - xc[k]));
            for (int e = ROW[i]; e < ROW[i + 1]; ++e) {
                int j = COL[e];
                rate += WGT[e] * (LINKRATE[6 * j + k] - C.kappa * (v->xi[k] - V[j].xi[k]));
            }
            d->xi[k] = rate;
        }
        double off[3];
        frame_offset(v->xi, &RREL[3 * i], off);
        double xd = v->xi[0] + off[0], yd = v->xi[1] + off[1], zd = v->xi[2] + off[2];

        double th_des = saturate(C.k1x * (xd - v->x) - C.k2x * v->vx, -C.th_max, C.th_max);
        double ph_des = saturate(-(C.k1y * (yd - v->y) - C.k2y * v->vy), -C.ph_max, C.ph_max);
        double u2 = C.k1ph * (ph_des - v->phi) - C.k2ph * v->p;
        double u3 = C.k1th * (th_des - v->theta) - C.k2th * v->q;
        double u4 = C.k1psi * (0.0 - v->psi) - C.k2psi * v->r;
        double sph = sin(v->phi), cph = cos(v->phi);
        double sth = sin(v->theta), cth = cos(v->theta);
        double sps = sin(v->psi), cps = cos(v->psi);
        double u1 = (C.k1z * (zd - v->z) - C.k2z * v->vz + C.m * C.g) / (cth * cph);
        u1 = saturate(u1, 0.0, C.ft_max);

        d->x = v->vx;
        d->y = v->vy;
        d->z = v->vz;
        d->phi = v->p;
        d->theta = v->q;
        d->psi = v->r;
        d->vx = (u1 * (sph * sps + cph * cps * sth) - C.kax * fabs(v->vx) * v->vx) / C.m;
        d->vy = (u1 * (cph * sth * sps - cps * sph) - C.kay * fabs(v->vy) * v->vy) / C.m;
        d->vz = (u1 * cth * cph - C.m * C.g - C.kaz * fabs(v->vz) * v->vz) / C.m;
        d->p = u2;
        d->q = u3;
        d->r = u4;
    }
}

static void zeta(const double *s, double *z)
{
    const Vehicle *V = (const Vehicle *)(s + 12);
    for (int i = 0; i < N; ++i) {
        double p[3];
        frame_offset(V[i].xi, &RREL[3 * i], p);
        for (int k = 0; k < 3; ++k) {
            if (i == 0 || p[k] > z[k]) z[k] = p[k];
            if (i == 0 || p[k] < z[3 + k]) z[3 + k] = p[k];
        }
    }
}

static double now(clockid_t id)
{
    struct timespec ts;
    clock_gettime(id, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: independent_floor INPUT OUTPUT\n");
        return 2;
    }
    IN = fopen(argv[1], "r");
    if (!IN) {
        perror(argv[1]);
        return 2;
    }
    double *c = (double *)&C;
    for (size_t k = 0; k < sizeof C / sizeof(double); ++k) c[k] = num();
    double h = num();
    long steps = (long)num(), every = (long)num(), min_rep = (long)num();
    double min_s = num();
    for (int k = 0; k < 6; ++k) XI0[k] = num();
    for (int k = 0; k < 6; ++k) XID0[k] = num();
    NSEG = (int)num();
    SEG = grab(sizeof(Segment) * (size_t)NSEG);
    for (int s = 0; s < NSEG; ++s) {
        SEG[s].comp = (int)num();
        SEG[s].t0 = num();
        SEG[s].t1 = num();
        SEG[s].a = num();
    }
    N = (int)num();
    NNZ = (int)num();
    if (N < 1 || NNZ < 0 || steps < 1 || every < 1 || steps % every) {
        fprintf(stderr, "independent_floor: bad sizes\n");
        return 2;
    }
    RREL = grab(sizeof(double) * 3 * (size_t)N);
    WVL = grab(sizeof(double) * (size_t)N);
    ROW = grab(sizeof(int) * ((size_t)N + 1));
    COL = grab(sizeof(int) * (size_t)NNZ);
    WGT = grab(sizeof(double) * (size_t)NNZ);
    LINKRATE = grab(sizeof(double) * 6 * (size_t)N);
    for (int k = 0; k < 3 * N; ++k) RREL[k] = num();
    for (int k = 0; k < N; ++k) WVL[k] = num();
    for (int k = 0; k <= N; ++k) ROW[k] = (int)num();
    for (int k = 0; k < NNZ; ++k) COL[k] = (int)num();
    for (int k = 0; k < NNZ; ++k) WGT[k] = num();
    fclose(IN);

    size_t nx = 12 + 18 * (size_t)N, width = nx + 6;
    long nout = steps / every + 1;
    double *s = grab(sizeof(double) * nx), *tmp = grab(sizeof(double) * nx);
    double *f1 = grab(sizeof(double) * nx), *f2 = grab(sizeof(double) * nx);
    double *f3 = grab(sizeof(double) * nx), *f4 = grab(sizeof(double) * nx);
    double *rec = grab(sizeof(double) * width * (size_t)nout);
    memset(rec, 0, sizeof(double) * width * (size_t)nout);

    double best_cpu = INFINITY, best_wall = INFINITY, spent = 0.0;
    long rep = 0;
    for (; rep < min_rep || spent < min_s; ++rep) {
        double c0 = now(CLOCK_PROCESS_CPUTIME_ID), w0 = now(CLOCK_MONOTONIC);
        memset(s, 0, sizeof(double) * nx);
        Vehicle *V = (Vehicle *)(s + 12);
        for (int i = 0; i < N; ++i) {
            V[i].x = RREL[3 * i];
            V[i].y = RREL[3 * i + 1];
            V[i].z = RREL[3 * i + 2];
        }
        memcpy(rec, s, sizeof(double) * nx);
        zeta(s, rec + nx);
        for (long step = 0; step < steps; ++step) {
            double t = (double)step * h;
            derivative(t, s, f1);
            for (size_t k = 0; k < nx; ++k) tmp[k] = s[k] + 0.5 * h * f1[k];
            derivative(t + 0.5 * h, tmp, f2);
            for (size_t k = 0; k < nx; ++k) tmp[k] = s[k] + 0.5 * h * f2[k];
            derivative(t + 0.5 * h, tmp, f3);
            for (size_t k = 0; k < nx; ++k) tmp[k] = s[k] + h * f3[k];
            derivative(t + h, tmp, f4);
            for (size_t k = 0; k < nx; ++k)
                s[k] += h / 6.0 * (f1[k] + 2.0 * f2[k] + 2.0 * f3[k] + f4[k]);
            if ((step + 1) % every == 0) {
                double *r = rec + width * (size_t)((step + 1) / every);
                memcpy(r, s, sizeof(double) * nx);
                zeta(s, r + nx);
            }
        }
        double cpu = now(CLOCK_PROCESS_CPUTIME_ID) - c0, wall = now(CLOCK_MONOTONIC) - w0;
        if (cpu < best_cpu) best_cpu = cpu;
        if (wall < best_wall) best_wall = wall;
        spent += wall;
    }
    FILE *o = fopen(argv[2], "wb");
    if (!o || fwrite(rec, sizeof(double), width * (size_t)nout, o) != width * (size_t)nout) {
        perror(argv[2]);
        return 4;
    }
    fclose(o);
    printf("{\"cpu_s\": %.9g, \"wall_s\": %.9g, \"repeats\": %ld, \"nstates\": %zu, "
           "\"rhs_per_run\": %ld}\n",
           best_cpu, best_wall, rep, nx, 4 * steps);
    return 0;
}
