/* The compiled dynamics kernel of lagrange_dynamics (dynamics/compiled.py says why this technique).
 *
 * One generic recursive Newton–Euler pass over a chain's packed constants: the recursion, frames and
 * symbols of dynamics/rnea_codegen.py (its docstring has the equations; they are not repeated here),
 * for any chain, with nothing generated or compiled per chain. A chain is one flat array of doubles
 * (compiled.pack: k0, kc, ks (n,3,3), axis (n,3), revolute, mass (n), inertia (n,3,3), r_a, r_e (n,3),
 * origin (n,3,3), viscous, coulomb, coulomb_velocity (n), a0 (3)): 59 n + 3 numbers. States are C-contiguous doubles,
 * N samples of n: N is the buffer's length over n, so one entry point serves one state and a
 * trajectory. Arguments are read through the buffer protocol (public CPython API only).
 *
 * Every entry returns 0 (computed), 1 (a buffer of another shape than (n,) or (N, n) for the chain's n,
 * or inputs of different shapes: nothing written)
 * or 2 (an input was not finite: computed all the same, NaN in, NaN out, as the Python path; forward
 * dynamics computes nothing then). Anything that is not a C-contiguous buffer of doubles raises
 * TypeError (the Python side then takes its general path).
 */
#define PY_SSIZE_T_CLEAN
#define _GNU_SOURCE  /* sincos: one call for both (glibc) */
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define PER_JOINT 59
#define MAX_JOINTS 64
/* A trajectory of at least this many samples is split over the machine's cores (threads of this call,
   joined before it returns: no pool survives a fork); LAGRANGE_DYNAMICS_THREADS=1 keeps one. */
#define PARALLEL_MIN 4096
#define MAX_THREADS 16

typedef struct {
    Py_ssize_t n;
    const double *k0, *kc, *ks, *axis, *revolute, *mass, *inertia, *r_a, *r_e, *origin, *viscous, *coulomb, *coulomb_velocity, *a0;
} Chain;

typedef struct {
    double rot[MAX_JOINTS * 9], force[MAX_JOINTS * 3], moment[MAX_JOINTS * 3], slide[MAX_JOINTS * 3];
    double motion[MAX_JOINTS * 9];  /* per link: ω, ω̇, the acceleration of its joint point (frame i; the regressor) */
} Work;

static int unpack(const double *p, Py_ssize_t length, Chain *c) {
    if (length < 3 || (length - 3) % PER_JOINT) return 0;
    Py_ssize_t n = (length - 3) / PER_JOINT;
    if (n < 1 || n > MAX_JOINTS) return 0;
    c->n = n;
    c->k0 = p; p += 9 * n;
    c->kc = p; p += 9 * n;
    c->ks = p; p += 9 * n;
    c->axis = p; p += 3 * n;
    c->revolute = p; p += n;
    c->mass = p; p += n;
    c->inertia = p; p += 9 * n;
    c->r_a = p; p += 3 * n;
    c->r_e = p; p += 3 * n;
    c->origin = p; p += 9 * n;
    c->viscous = p; p += n;
    c->coulomb = p; p += n;
    c->coulomb_velocity = p; p += n;
    c->a0 = p;
    return 1;
}

/* P of one state into out (n). velocity 0: q̇ = 0 and no friction (qd unread); gravity 0: g = 0;
   known: w->rot holds this q's joint rotations already (the columns of M after the first);
   start > 0 (only with velocity 0, gravity 0, known, and qdd zero below start: a column of M): the
   links below start do not move, so the outward pass begins there and the inward pass ends there,
   and only out[start..n) is written (the rows on and below M's diagonal: the same operations as the
   whole pass, less additions of exact zeros). */
static void rnea(const double *q, const double *qd, const double *qdd, const Chain *c, int velocity, int gravity,
                 int known, Py_ssize_t start, Work *w, double *out) {
    const Py_ssize_t n = c->n;
    double w0 = 0, w1 = 0, w2 = 0, e0 = 0, e1 = 0, e2 = 0, p0 = 0, p1 = 0, p2 = 0;
    if (gravity) { p0 = c->a0[0]; p1 = c->a0[1]; p2 = c->a0[2]; }  /* the base accelerates by −g */
    for (Py_ssize_t i = start; i < n; i++) {
        double *r = w->rot + 9 * i;
        const int revolute = c->revolute[i] > 0.5;
        if (!known) {
            if (revolute) {
                double cq, sq;
                sincos(q[i], &sq, &cq);
                for (int k = 0; k < 9; k++) r[k] = c->k0[9 * i + k] + cq * c->kc[9 * i + k] + sq * c->ks[9 * i + k];
            } else {
                memcpy(r, c->k0 + 9 * i, 9 * sizeof(double));
            }
        }
        /* into frame i: Eᵀ v */
        const double wi0 = r[0] * w0 + r[3] * w1 + r[6] * w2, wi1 = r[1] * w0 + r[4] * w1 + r[7] * w2,
                     wi2 = r[2] * w0 + r[5] * w1 + r[8] * w2;
        const double ei0 = r[0] * e0 + r[3] * e1 + r[6] * e2, ei1 = r[1] * e0 + r[4] * e1 + r[7] * e2,
                     ei2 = r[2] * e0 + r[5] * e1 + r[8] * e2;
        double o0 = r[0] * p0 + r[3] * p1 + r[6] * p2, o1 = r[1] * p0 + r[4] * p1 + r[7] * p2,
               o2 = r[2] * p0 + r[5] * p1 + r[8] * p2;
        const double u0 = c->axis[3 * i], u1 = c->axis[3 * i + 1], u2 = c->axis[3 * i + 2];
        const double rate = velocity ? qd[i] : 0.0, acc = qdd[i];
        double *d = w->slide + 3 * i;
        if (revolute) {
            const double s0 = u0 * rate, s1 = u1 * rate, s2 = u2 * rate;
            w0 = wi0 + s0; w1 = wi1 + s1; w2 = wi2 + s2;
            e0 = ei0 + u0 * acc + (wi1 * s2 - wi2 * s1);
            e1 = ei1 + u1 * acc + (wi2 * s0 - wi0 * s2);
            e2 = ei2 + u2 * acc + (wi0 * s1 - wi1 * s0);
            d[0] = d[1] = d[2] = 0.0;
        } else {
            w0 = wi0; w1 = wi1; w2 = wi2; e0 = ei0; e1 = ei1; e2 = ei2;
            const double d0 = u0 * q[i], d1 = u1 * q[i], d2 = u2 * q[i];
            const double v0 = u0 * rate, v1 = u1 * rate, v2 = u2 * rate;
            const double x0 = w1 * d2 - w2 * d1, x1 = w2 * d0 - w0 * d2, x2 = w0 * d1 - w1 * d0;  /* ω × d */
            o0 += (e1 * d2 - e2 * d1) + (w1 * x2 - w2 * x1) + 2.0 * (w1 * v2 - w2 * v1) + u0 * acc;
            o1 += (e2 * d0 - e0 * d2) + (w2 * x0 - w0 * x2) + 2.0 * (w2 * v0 - w0 * v2) + u1 * acc;
            o2 += (e0 * d1 - e1 * d0) + (w0 * x1 - w1 * x0) + 2.0 * (w0 * v1 - w1 * v0) + u2 * acc;
            d[0] = d0; d[1] = d1; d[2] = d2;
        }
        double *motion = w->motion + 9 * i;
        motion[0] = w0; motion[1] = w1; motion[2] = w2; motion[3] = e0; motion[4] = e1; motion[5] = e2;
        motion[6] = o0; motion[7] = o1; motion[8] = o2;
        /* a(COM_i), −r̄_a the COM's offset from O_i */
        double t0 = -c->r_a[3 * i], t1 = -c->r_a[3 * i + 1], t2 = -c->r_a[3 * i + 2];
        double x0 = w1 * t2 - w2 * t1, x1 = w2 * t0 - w0 * t2, x2 = w0 * t1 - w1 * t0;
        const double c0 = o0 + (e1 * t2 - e2 * t1) + (w1 * x2 - w2 * x1);
        const double c1 = o1 + (e2 * t0 - e0 * t2) + (w2 * x0 - w0 * x2);
        const double c2 = o2 + (e0 * t1 - e1 * t0) + (w0 * x1 - w1 * x0);
        const double m = c->mass[i];
        double *f = w->force + 3 * i, *mo = w->moment + 3 * i;
        f[0] = m * c0; f[1] = m * c1; f[2] = m * c2;
        const double *j = c->inertia + 9 * i;
        const double h0 = j[0] * w0 + j[1] * w1 + j[2] * w2, h1 = j[3] * w0 + j[4] * w1 + j[5] * w2,
                     h2 = j[6] * w0 + j[7] * w1 + j[8] * w2;
        mo[0] = j[0] * e0 + j[1] * e1 + j[2] * e2 + (w1 * h2 - w2 * h1);
        mo[1] = j[3] * e0 + j[4] * e1 + j[5] * e2 + (w2 * h0 - w0 * h2);
        mo[2] = j[6] * e0 + j[7] * e1 + j[8] * e2 + (w0 * h1 - w1 * h0);
        /* a(P_{i+1}) */
        t0 = c->r_e[3 * i]; t1 = c->r_e[3 * i + 1]; t2 = c->r_e[3 * i + 2];
        x0 = w1 * t2 - w2 * t1; x1 = w2 * t0 - w0 * t2; x2 = w0 * t1 - w1 * t0;
        p0 = c0 + (e1 * t2 - e2 * t1) + (w1 * x2 - w2 * x1);
        p1 = c1 + (e2 * t0 - e0 * t2) + (w2 * x0 - w0 * x2);
        p2 = c2 + (e0 * t1 - e1 * t0) + (w0 * x1 - w1 * x0);
    }
    double f0 = 0, f1 = 0, f2 = 0, n0 = 0, n1 = 0, n2 = 0;  /* the child's f, n in its own frame */
    for (Py_ssize_t i = n - 1; i >= start; i--) {
        double g0 = w->force[3 * i], g1 = w->force[3 * i + 1], g2 = w->force[3 * i + 2];
        double m0 = w->moment[3 * i], m1 = w->moment[3 * i + 1], m2 = w->moment[3 * i + 2];
        if (i + 1 < n) {
            const double *r = w->rot + 9 * (i + 1);
            const double a0 = r[0] * f0 + r[1] * f1 + r[2] * f2, a1 = r[3] * f0 + r[4] * f1 + r[5] * f2,
                         a2 = r[6] * f0 + r[7] * f1 + r[8] * f2;  /* E f_child */
            const double b0 = r[0] * n0 + r[1] * n1 + r[2] * n2, b1 = r[3] * n0 + r[4] * n1 + r[5] * n2,
                         b2 = r[6] * n0 + r[7] * n1 + r[8] * n2;
            double l0 = c->r_e[3 * i], l1 = c->r_e[3 * i + 1], l2 = c->r_e[3 * i + 2];
            if (!(c->revolute[i + 1] > 0.5)) {  /* a prismatic child: its joint point slides along its axis */
                const double *o = c->origin + 9 * (i + 1), *d = w->slide + 3 * (i + 1);
                l0 += o[0] * d[0] + o[1] * d[1] + o[2] * d[2];
                l1 += o[3] * d[0] + o[4] * d[1] + o[5] * d[2];
                l2 += o[6] * d[0] + o[7] * d[1] + o[8] * d[2];
            }
            g0 += a0; g1 += a1; g2 += a2;
            m0 += b0 + (l1 * a2 - l2 * a1);
            m1 += b1 + (l2 * a0 - l0 * a2);
            m2 += b2 + (l0 * a1 - l1 * a0);
        }
        const double t0 = c->r_a[3 * i], t1 = c->r_a[3 * i + 1], t2 = c->r_a[3 * i + 2];
        m0 -= t1 * g2 - t2 * g1;
        m1 -= t2 * g0 - t0 * g2;
        m2 -= t0 * g1 - t1 * g0;
        const double u0 = c->axis[3 * i], u1 = c->axis[3 * i + 1], u2 = c->axis[3 * i + 2];
        double tau = c->revolute[i] > 0.5 ? u0 * m0 + u1 * m1 + u2 * m2 : u0 * g0 + u1 * g1 + u2 * g2;
        if (velocity) {
            const double rate = qd[i];
            tau += c->viscous[i] * rate;
            if (c->coulomb_velocity[i] > 0.0) tau += c->coulomb[i] * tanh(rate / c->coulomb_velocity[i]);
            else if (rate > 0.0) tau += c->coulomb[i];  /* dynamics/friction.py: sign, or tanh(q̇ / v) */
            else if (rate < 0.0) tau -= c->coulomb[i];
        }
        out[i] = tau;
        f0 = g0; f1 = g1; f2 = g2; n0 = m0; n1 = m1; n2 = m2;
    }
}

/* M(q) of one state into matrix (n, n), row-major: column k = P(q, 0, e_k) with g = 0, its rows k..n
   from a pass over links k..n only (rnea's start), the rows above by symmetry. */
static void mass_matrix(const double *q, const Chain *c, Work *w, double *matrix) {
    const Py_ssize_t n = c->n;
    double unit[MAX_JOINTS] = {0}, column[MAX_JOINTS];
    for (Py_ssize_t k = 0; k < n; k++) {
        unit[k] = 1.0;
        rnea(q, unit, unit, c, 0, 0, k > 0, k, w, column);
        unit[k] = 0.0;
        for (Py_ssize_t r = k; r < n; r++) matrix[r * n + k] = matrix[k * n + r] = column[r];
    }
}

static void cross(const double *a, const double *b, double *out) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

/* Y(q, q̇, q̈) of one state into out (n, 12 n), row-major: P = Y π in dynamics/regressor.py's
   convention (per link m, m c, the inertia about the joint point in Pinocchio's order; then viscous,
   then Coulomb). rnea's outward pass gives each link's ω, ω̇ and joint-point acceleration a (gravity
   in: the base accelerates by −g); link i's wrench about its joint point is linear in its π_i,
       F = m a + ω̇ × (m c) + ω × (ω × (m c)),   N = I ω̇ + ω × (I ω) + (m c) × a,
   ten unit wrenches, each carried inward as rnea carries a child's (F' = E F, N' = E N + L × F', L
   the parent's joint point to the child's) and read on each joint's axis (N: revolute, F: prismatic). */
static void regressor(const double *q, const double *qd, const double *qdd, const Chain *c, Work *w, double *out) {
    const Py_ssize_t n = c->n, p = 12 * n;
    double tau[MAX_JOINTS];
    rnea(q, qd, qdd, c, 1, 1, 0, 0, w, tau);
    memset(out, 0, (size_t)(n * p) * sizeof(double));
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *om = w->motion + 9 * i, *al = om + 3, *a = om + 6;
        double f[10][3] = {{0}}, m[10][3] = {{0}};
        f[0][0] = a[0]; f[0][1] = a[1]; f[0][2] = a[2];
        for (int d = 0; d < 3; d++) {  /* m c along axis d */
            double u[3] = {0, 0, 0}, x[3], y[3];
            u[d] = 1.0;
            cross(al, u, f[1 + d]);
            cross(om, u, x);
            cross(om, x, y);
            f[1 + d][0] += y[0]; f[1 + d][1] += y[1]; f[1 + d][2] += y[2];
            cross(u, a, m[1 + d]);
        }
        /* I v = K(v) (Ixx, Ixy, Iyy, Ixz, Iyz, Izz): the column of each entry, for v = ω̇ and v = ω */
        static const int row_of[6][2] = {{0, 0}, {0, 1}, {1, 1}, {0, 2}, {1, 2}, {2, 2}};
        for (int k = 0; k < 6; k++) {
            const int r = row_of[k][0], s = row_of[k][1];
            double ka[3] = {0, 0, 0}, kw[3] = {0, 0, 0}, x[3];
            ka[r] += al[s]; kw[r] += om[s];
            if (r != s) { ka[s] += al[r]; kw[s] += om[r]; }
            cross(om, kw, x);
            m[4 + k][0] = ka[0] + x[0]; m[4 + k][1] = ka[1] + x[1]; m[4 + k][2] = ka[2] + x[2];
        }
        for (Py_ssize_t k = i; k >= 0; k--) {
            const double *u = c->axis + 3 * k;
            const int revolute = c->revolute[k] > 0.5;
            for (int col = 0; col < 10; col++) {
                const double *v = revolute ? m[col] : f[col];
                out[k * p + 10 * i + col] = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            }
            if (k == 0) break;
            const double *r = w->rot + 9 * k;  /* frame k → frame k − 1 */
            double lever[3];
            for (int d = 0; d < 3; d++) lever[d] = c->r_e[3 * (k - 1) + d] - c->r_a[3 * (k - 1) + d];
            if (!revolute) {  /* a prismatic child: its joint point slides along its axis */
                const double *o = c->origin + 9 * k, *sl = w->slide + 3 * k;
                for (int d = 0; d < 3; d++) lever[d] += o[3 * d] * sl[0] + o[3 * d + 1] * sl[1] + o[3 * d + 2] * sl[2];
            }
            for (int col = 0; col < 10; col++) {
                double fe[3], me[3], x[3];
                for (int d = 0; d < 3; d++) {
                    fe[d] = r[3 * d] * f[col][0] + r[3 * d + 1] * f[col][1] + r[3 * d + 2] * f[col][2];
                    me[d] = r[3 * d] * m[col][0] + r[3 * d + 1] * m[col][1] + r[3 * d + 2] * m[col][2];
                }
                cross(lever, fe, x);
                for (int d = 0; d < 3; d++) { f[col][d] = fe[d]; m[col][d] = me[d] + x[d]; }
            }
        }
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        out[j * p + 10 * n + j] = qd[j];
        out[j * p + 11 * n + j] = c->coulomb_velocity[j] > 0.0 ? tanh(qd[j] / c->coulomb_velocity[j])
            : (qd[j] > 0.0 ? 1.0 : (qd[j] < 0.0 ? -1.0 : (qd[j] == 0.0 ? 0.0 : qd[j])));
    }
}

/* Solve M x = rhs by M = L Lᵀ (L in matrix's lower triangle, overwritten); 0 at a pivot ≤ 0. */
static int cholesky_solve(double *matrix, const double *rhs, Py_ssize_t n, double *x) {
    for (Py_ssize_t j = 0; j < n; j++) {
        double d = matrix[j * n + j];
        for (Py_ssize_t k = 0; k < j; k++) d -= matrix[j * n + k] * matrix[j * n + k];
        if (!(d > 0.0)) return 0;
        d = sqrt(d);
        matrix[j * n + j] = d;
        for (Py_ssize_t i = j + 1; i < n; i++) {
            double v = matrix[i * n + j];
            for (Py_ssize_t k = 0; k < j; k++) v -= matrix[i * n + k] * matrix[j * n + k];
            matrix[i * n + j] = v / d;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++) {  /* L y = rhs */
        double v = rhs[i];
        for (Py_ssize_t k = 0; k < i; k++) v -= matrix[i * n + k] * x[k];
        x[i] = v / matrix[i * n + i];
    }
    for (Py_ssize_t i = n - 1; i >= 0; i--) {  /* Lᵀ x = y */
        double v = x[i];
        for (Py_ssize_t k = i + 1; k < n; k++) v -= matrix[k * n + i] * x[k];
        x[i] = v / matrix[i * n + i];
    }
    return 1;
}

/* LU with partial pivoting, for an M that is not positive definite (no body has one; as numpy's solve). */
static void lu_solve(double *a, double *b, Py_ssize_t n, double *x) {
    for (Py_ssize_t k = 0; k < n; k++) {
        Py_ssize_t p = k;
        for (Py_ssize_t i = k + 1; i < n; i++) if (fabs(a[i * n + k]) > fabs(a[p * n + k])) p = i;
        if (p != k) {
            for (Py_ssize_t j = 0; j < n; j++) { double t = a[k * n + j]; a[k * n + j] = a[p * n + j]; a[p * n + j] = t; }
            double t = b[k]; b[k] = b[p]; b[p] = t;
        }
        for (Py_ssize_t i = k + 1; i < n; i++) {
            const double f = a[i * n + k] / a[k * n + k];
            for (Py_ssize_t j = k; j < n; j++) a[i * n + j] -= f * a[k * n + j];
            b[i] -= f * b[k];
        }
    }
    for (Py_ssize_t i = n - 1; i >= 0; i--) {
        double v = b[i];
        for (Py_ssize_t j = i + 1; j < n; j++) v -= a[i * n + j] * x[j];
        x[i] = v / a[i * n + i];
    }
}

static void forward_dynamics(const double *q, const double *qd, const double *effort, const Chain *c, Work *w,
                             double *out) {
    const Py_ssize_t n = c->n;
    double matrix[MAX_JOINTS * MAX_JOINTS], zero[MAX_JOINTS] = {0}, rhs[MAX_JOINTS];
    mass_matrix(q, c, w, matrix);
    rnea(q, qd, zero, c, 1, 1, 1, 0, w, rhs);  /* U = P(q, q̇, 0) */
    for (Py_ssize_t r = 0; r < n; r++) rhs[r] = effort[r] - rhs[r];
    if (!cholesky_solve(matrix, rhs, n, out)) {
        mass_matrix(q, c, w, matrix);
        lu_solve(matrix, rhs, n, out);
    }
}

/* --- the Python side: buffers in, a status out ---------------------------------------------------- */

static int get(PyObject *obj, Py_buffer *view, int writable, const char *what) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s float64 buffer", what, writable ? " writable" : "");
        return 0;
    }
    if (view->itemsize != 8 || !view->format || strcmp(view->format, "d") != 0) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "%s: expected float64", what);
        return 0;
    }
    return 1;
}

static int all_finite_values(const double *x, Py_ssize_t count) {
    for (Py_ssize_t k = 0; k < count; k++) if (!isfinite(x[k])) return 0;
    return 1;
}

enum { KIND_P, KIND_GRAVITY, KIND_MASS, KIND_FORWARD, KIND_REGRESSOR };

typedef struct {
    int kind;
    const Chain *c;
    const double *q, *b, *e;
    double *out;
    Py_ssize_t first, last;
} Span;

static void *run_span(void *arg) {
    const Span *sp = arg;
    const Py_ssize_t n = sp->c->n;
    Work w;
    double zero[MAX_JOINTS] = {0};
    for (Py_ssize_t s = sp->first; s < sp->last; s++) {
        const Py_ssize_t at = s * n;
        switch (sp->kind) {
            case KIND_P: rnea(sp->q + at, sp->b + at, sp->e + at, sp->c, 1, 1, 0, 0, &w, sp->out + at); break;
            case KIND_GRAVITY: rnea(sp->q + at, zero, zero, sp->c, 0, 1, 0, 0, &w, sp->out + at); break;
            case KIND_MASS: mass_matrix(sp->q + at, sp->c, &w, sp->out + s * n * n); break;
            case KIND_REGRESSOR: regressor(sp->q + at, sp->b + at, sp->e + at, sp->c, &w, sp->out + s * n * 12 * n); break;
            default: forward_dynamics(sp->q + at, sp->b + at, sp->e + at, sp->c, &w, sp->out + at);
        }
    }
    return NULL;
}

static int thread_count(Py_ssize_t count) {
    if (count < PARALLEL_MIN) return 1;
    long cores = sysconf(_SC_NPROCESSORS_ONLN);
    const char *asked = getenv("LAGRANGE_DYNAMICS_THREADS");
    if (asked && *asked) cores = strtol(asked, NULL, 10);
    if (cores < 1) cores = 1;
    return (int)(cores > MAX_THREADS ? MAX_THREADS : cores);
}

/* Every sample of the call, split into spans over threads (the calling thread runs the first). */
static void run_all(int kind, const Chain *c, const double *q, const double *b, const double *e, double *out,
                    Py_ssize_t count) {
    const int threads = thread_count(count);
    Span spans[MAX_THREADS];
    pthread_t ids[MAX_THREADS];
    int started[MAX_THREADS] = {0};
    for (int t = 0; t < threads; t++) {
        spans[t] = (Span){kind, c, q, b, e, out, count * t / threads, count * (t + 1) / threads};
        if (t > 0) started[t] = pthread_create(&ids[t], NULL, run_span, &spans[t]) == 0;
    }
    run_span(&spans[0]);
    for (int t = 1; t < threads; t++) {
        if (started[t]) pthread_join(ids[t], NULL);
        else run_span(&spans[t]);  /* no thread to be had: this one does it */
    }
}

/* The arguments: ``inputs`` read-only buffers, the chain, and a writable out; the count taken, or −1
   with the exception set (nothing held then). */
static int take(PyObject *const *args, Py_ssize_t nargs, int inputs, Py_buffer *views) {
    if (nargs != inputs + 2) {
        PyErr_Format(PyExc_TypeError, "expected %d arguments", inputs + 2);
        return -1;
    }
    for (int k = 0; k < inputs + 2; k++) {
        if (!get(args[k], &views[k], k == inputs + 1, "argument")) {
            for (int j = 0; j < k; j++) PyBuffer_Release(&views[j]);
            return -1;
        }
    }
    return inputs + 2;
}

/* kind(inputs…, params, out): the states (1 or 3 buffers of N·n), then the chain, then out. */
static PyObject *run(PyObject *const *args, Py_ssize_t nargs, int kind) {
    const int inputs = (kind == KIND_P || kind == KIND_FORWARD || kind == KIND_REGRESSOR) ? 3 : 1;
    Py_buffer views[5];
    int status = 0;
    const int got = take(args, nargs, inputs, views);
    if (got < 0) return NULL;
    Chain c;
    if (!unpack(views[inputs].buf, views[inputs].len / 8, &c)) { status = 1; goto done; }
    const Py_ssize_t n = c.n, values = views[0].len / 8, count = values / n;
    if (values % n) { status = 1; goto done; }
    for (int k = 0; k < inputs; k++) {  /* (n,) or (N, n), the same for every input */
        const Py_buffer *v = &views[k];
        if (!((v->ndim == 1 && v->shape[0] == n) || (v->ndim == 2 && v->shape[1] == n)) || v->len != views[0].len ||
            v->ndim != views[0].ndim) { status = 1; goto done; }
    }
    const Py_ssize_t per_sample = kind == KIND_MASS ? n * n : (kind == KIND_REGRESSOR ? 12 * n * n : n);
    const int matrix_out = kind == KIND_MASS || kind == KIND_REGRESSOR;
    if (views[inputs + 1].len / 8 != count * per_sample ||
        views[inputs + 1].ndim != views[0].ndim + matrix_out) { status = 1; goto done; }  /* out: its shape */
    int all_finite = 1;
    for (int k = 0; k < inputs; k++) all_finite &= all_finite_values(views[k].buf, values);
    const double *q = views[0].buf, *b = inputs > 1 ? views[1].buf : NULL, *e = inputs > 1 ? views[2].buf : NULL;
    double *out = views[inputs + 1].buf;
    if (kind == KIND_FORWARD && !all_finite) { status = 2; goto done; }
    Py_BEGIN_ALLOW_THREADS
    run_all(kind, &c, q, b, e, out, count);
    Py_END_ALLOW_THREADS
    status = all_finite ? 0 : 2;
done:
    for (int k = 0; k < got; k++) PyBuffer_Release(&views[k]);
    return PyLong_FromLong(status);
}

/* A device: [count, n_1 … n_count, pack_1 … pack_count] (compiled.pack_device); one state of all joints. */
static PyObject *run_device(PyObject *const *args, Py_ssize_t nargs, int kind) {
    const int inputs = kind == KIND_GRAVITY ? 1 : 3;
    Py_buffer views[5];
    int status = 0;
    const int got = take(args, nargs, inputs, views);
    if (got < 0) return NULL;
    const double *device = views[inputs].buf;
    const Py_ssize_t length = views[inputs].len / 8;
    const Py_ssize_t arms = length > 0 ? (Py_ssize_t)device[0] : 0;
    Py_ssize_t total = 0, at = 1 + arms;
    if (arms < 1 || at > length) { status = 1; goto done; }
    for (Py_ssize_t a = 0; a < arms; a++) total += (Py_ssize_t)device[1 + a];
    for (int k = 0; k < inputs + 2; k++)
        if (k != inputs && (views[k].len / 8 != total || views[k].ndim != 1)) { status = 1; goto done; }
    int all_finite = 1;
    for (int k = 0; k < inputs; k++) all_finite &= all_finite_values(views[k].buf, total);
    const double *q = views[0].buf, *b = inputs > 1 ? views[1].buf : NULL, *e = inputs > 1 ? views[2].buf : NULL;
    double *out = views[inputs + 1].buf;
    if (kind == KIND_FORWARD && !all_finite) { status = 2; goto done; }
    Work w;
    double zero[MAX_JOINTS] = {0};
    Py_ssize_t joint = 0;
    for (Py_ssize_t a = 0; a < arms; a++) {
        const Py_ssize_t n = (Py_ssize_t)device[1 + a], size = PER_JOINT * n + 3;
        Chain c;
        if (at + size > length || !unpack(device + at, size, &c)) { status = 1; goto done; }
        if (kind == KIND_P) rnea(q + joint, b + joint, e + joint, &c, 1, 1, 0, 0, &w, out + joint);
        else if (kind == KIND_FORWARD) forward_dynamics(q + joint, b + joint, e + joint, &c, &w, out + joint);
        else rnea(q + joint, zero, zero, &c, 0, 1, 0, 0, &w, out + joint);
        joint += n;
        at += size;
    }
    status = all_finite ? 0 : 2;
done:
    for (int k = 0; k < got; k++) PyBuffer_Release(&views[k]);
    return PyLong_FromLong(status);
}

/* The module's functions: each a runner and a kind. */
#define ENTRY(name, runner, kind)                                                                \
    static PyObject *py_##name(PyObject *Py_UNUSED(self), PyObject *const *args, Py_ssize_t nargs) { \
        return runner(args, nargs, kind);                                                         \
    }
ENTRY(inverse_dynamics, run, KIND_P)
ENTRY(gravity, run, KIND_GRAVITY)
ENTRY(mass_matrix, run, KIND_MASS)
ENTRY(forward_dynamics, run, KIND_FORWARD)
ENTRY(regressor, run, KIND_REGRESSOR)
ENTRY(device_inverse_dynamics, run_device, KIND_P)
ENTRY(device_gravity, run_device, KIND_GRAVITY)
ENTRY(device_forward_dynamics, run_device, KIND_FORWARD)

static PyMethodDef methods[] = {
    {"inverse_dynamics", (PyCFunction)(void (*)(void))py_inverse_dynamics, METH_FASTCALL,
     "inverse_dynamics(q, qd, qdd, params, out) -> status: P of N states (N·n doubles each)."},
    {"gravity", (PyCFunction)(void (*)(void))py_gravity, METH_FASTCALL,
     "gravity(q, params, out) -> status: U(q, 0)."},
    {"mass_matrix", (PyCFunction)(void (*)(void))py_mass_matrix, METH_FASTCALL,
     "mass_matrix(q, params, out) -> status: M(q), N·n·n doubles (row-major)."},
    {"forward_dynamics", (PyCFunction)(void (*)(void))py_forward_dynamics, METH_FASTCALL,
     "forward_dynamics(q, qd, effort, params, out) -> status: q̈ = M⁻¹ (P − U)."},
    {"regressor", (PyCFunction)(void (*)(void))py_regressor, METH_FASTCALL,
     "regressor(q, qd, qdd, params, out) -> status: Y with P = Y pi, N·n·12n doubles (row-major)."},
    {"device_inverse_dynamics", (PyCFunction)(void (*)(void))py_device_inverse_dynamics, METH_FASTCALL,
     "device_inverse_dynamics(q, qd, qdd, device, out) -> status: P of every arm, one state."},
    {"device_gravity", (PyCFunction)(void (*)(void))py_device_gravity, METH_FASTCALL,
     "device_gravity(q, device, out) -> status: U(q, 0) of every arm, one state."},
    {"device_forward_dynamics", (PyCFunction)(void (*)(void))py_device_forward_dynamics, METH_FASTCALL,
     "device_forward_dynamics(q, qd, effort, device, out) -> status: q̈ of every arm, one state."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_rnea",
                                    "The compiled dynamics kernel (see lagrange_dynamics.dynamics.compiled).", -1,
                                    methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__rnea(void) {
    PyObject *m = PyModule_Create(&module);
    if (m && (PyModule_AddIntConstant(m, "PER_JOINT", PER_JOINT) < 0 ||
              PyModule_AddIntConstant(m, "MAX_JOINTS", MAX_JOINTS) < 0)) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
