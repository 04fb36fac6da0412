/* The compiled kernels behind ditree_envs.kernels: the exact disc-against-grid collision test
 * (ditree_envs/collision.py has its definition and numpy reference), the car's explicit-Euler
 * rollout (ditree_envs/car/dynamics.py: `derivatives` is the model, `propagate_numpy` the
 * reference), the point mass's rollout (ditree_envs/point/robot.py), the static KD-tree of
 * planners/nn.py (scipy's cKDTree where these kernels are not built) and the grid Dijkstra of
 * planners/guide.py (scipy's csgraph where they are not).
 *
 * Built by `pip install` (setup.py, an optional extension); without a C compiler the numba
 * versions in ditree_envs/_numba_kernels.py run instead, with the same results. Arrays arrive as
 * C-contiguous buffers (the wrappers in kernels.py make them so and check their shapes); each
 * function here checks the byte sizes once more, so a wrong call raises instead of reading past a
 * buffer. No numpy C API: the module builds without numpy's headers.
 *
 * Floating point: plain IEEE double arithmetic in the order of the Python expressions, no
 * fast-math and no FMA contraction (-ffp-contract=off in setup.py), libm's cos, sin and tanh as
 * numba calls them; the tests compare the backends bit for bit.
 */
#define _GNU_SOURCE /* sincos */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

#if defined(__GLIBC__) || defined(__linux__)
#define SINCOS(a, s, c) sincos((a), (s), (c))
#else
#define SINCOS(a, s, c) (*(s) = sin(a), *(c) = cos(a))
#endif

#ifndef DITREE_SOURCE_HASH
#define DITREE_SOURCE_HASH "unknown"
#endif

static int need(const Py_buffer *b, Py_ssize_t bytes, const char *name)
{
    if (b->len < bytes) {
        PyErr_Format(PyExc_ValueError, "%s: a buffer of %zd bytes, %zd needed", name, b->len, bytes);
        return 0;
    }
    return 1;
}

static void release(Py_buffer **bufs, int n)
{
    for (int i = 0; i < n; i++)
        PyBuffer_Release(bufs[i]);
}

/* ---- disc against grid --------------------------------------------------------------------- */

typedef struct {
    const uint16_t *code;
    Py_ssize_t w, h;
    double xc, yc, inv_s, rr;
} grid_t;

static int grid_ok(const Py_buffer *code, grid_t *g)
{
    if (g->w <= 0 || g->h <= 0) {
        PyErr_SetString(PyExc_ValueError, "grid: w and h must be positive");
        return 0;
    }
    if (!need(code, g->w * g->h * (Py_ssize_t)sizeof(uint16_t), "code"))
        return 0;
    g->code = (const uint16_t *)code->buf;
    return 1;
}

static int disc_hit(const grid_t *g, double x, double y)
{
    double u = (x + g->xc) * g->inv_s;
    double v = (g->yc - y) * g->inv_s;
    if (!(u >= 0.0 && u < (double)g->w && v >= 0.0 && v < (double)g->h)) /* also NaN */
        return 1;
    Py_ssize_t c = (Py_ssize_t)u, r = (Py_ssize_t)v;
    unsigned k = g->code[r * g->w + c];
    if (k & 16u)
        return 1;
    if (k == 0u)
        return 0;
    double fx = u - (double)c, fy = v - (double)r;
    double gx = 1.0 - fx, gy = 1.0 - fy, rr = g->rr;
    int lo_x = fx < rr, hi_x = gx < rr, lo_y = fy < rr, hi_y = gy < rr;
    if ((lo_x && (k & 8u)) || (hi_x && (k & 32u)) || (lo_y && (k & 2u)) || (hi_y && (k & 128u)))
        return 1;
    double rr2 = rr * rr;
    if (lo_x && lo_y && (k & 1u) && fx * fx + fy * fy < rr2)
        return 1;
    if (hi_x && lo_y && (k & 4u) && gx * gx + fy * fy < rr2)
        return 1;
    if (lo_x && hi_y && (k & 64u) && fx * fx + gy * gy < rr2)
        return 1;
    if (hi_x && hi_y && (k & 256u) && gx * gx + gy * gy < rr2)
        return 1;
    return 0;
}

/* disc_hit(x, y, code, w, h, xc, yc, inv_s, rr) -> bool */
static PyObject *py_disc_hit(PyObject *self, PyObject *args)
{
    double x, y;
    Py_buffer code;
    grid_t g;
    if (!PyArg_ParseTuple(args, "ddy*nndddd", &x, &y, &code, &g.w, &g.h, &g.xc, &g.yc, &g.inv_s, &g.rr))
        return NULL;
    Py_buffer *bufs[] = {&code};
    if (!grid_ok(&code, &g)) {
        release(bufs, 1);
        return NULL;
    }
    int hit = disc_hit(&g, x, y);
    release(bufs, 1);
    return PyBool_FromLong(hit);
}

/* discs_hit(xs[n], ys[n], code, w, h, xc, yc, inv_s, rr, out[n] bool): one disc per point */
static PyObject *py_discs_hit(PyObject *self, PyObject *args)
{
    Py_buffer xs, ys, code, out;
    grid_t g;
    if (!PyArg_ParseTuple(args, "y*y*y*nnddddw*", &xs, &ys, &code, &g.w, &g.h, &g.xc, &g.yc, &g.inv_s,
                          &g.rr, &out))
        return NULL;
    Py_buffer *bufs[] = {&xs, &ys, &code, &out};
    Py_ssize_t n = xs.len / (Py_ssize_t)sizeof(double);
    if (!grid_ok(&code, &g) || !need(&ys, n * (Py_ssize_t)sizeof(double), "ys") || !need(&out, n, "out")) {
        release(bufs, 4);
        return NULL;
    }
    const double *px = (const double *)xs.buf, *py = (const double *)ys.buf;
    unsigned char *po = (unsigned char *)out.buf;
    for (Py_ssize_t i = 0; i < n; i++)
        po[i] = (unsigned char)disc_hit(&g, px[i], py[i]);
    release(bufs, 4);
    Py_RETURN_NONE;
}

/* heading_pair_hits(states[n, cols], cols, offset, code, w, h, xc, yc, inv_s, rr, out[n] bool):
 * two discs at +-offset along the heading (column 2) of each state (x, y in columns 0 and 1) */
static PyObject *py_heading_pair_hits(PyObject *self, PyObject *args)
{
    Py_buffer st, code, out;
    Py_ssize_t cols;
    double offset;
    grid_t g;
    if (!PyArg_ParseTuple(args, "y*ndy*nnddddw*", &st, &cols, &offset, &code, &g.w, &g.h, &g.xc, &g.yc,
                          &g.inv_s, &g.rr, &out))
        return NULL;
    Py_buffer *bufs[] = {&st, &code, &out};
    if (cols < 3) {
        PyErr_SetString(PyExc_ValueError, "heading_pair_hits: states need at least 3 columns");
        release(bufs, 3);
        return NULL;
    }
    Py_ssize_t n = st.len / ((Py_ssize_t)sizeof(double) * cols);
    if (!grid_ok(&code, &g) || !need(&out, n, "out")) {
        release(bufs, 3);
        return NULL;
    }
    const double *s = (const double *)st.buf;
    unsigned char *po = (unsigned char *)out.buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *r = s + i * cols;
        double c = cos(r[2]) * offset, sn = sin(r[2]) * offset;
        po[i] = (unsigned char)(disc_hit(&g, r[0] + c, r[1] + sn) || disc_hit(&g, r[0] - c, r[1] - sn));
    }
    release(bufs, 3);
    Py_RETURN_NONE;
}

/* ---- the car: single-track dynamic model, explicit Euler ------------------------------------ */

/* model[18]: M, C1, C2, CM1, CM2, CR0, CR2, DT, then the (low, high) pairs of u_D, u_delta, D,
 * delta and v (car/dynamics.py, MODEL_VECTOR) */
enum { CAR_MODEL_LEN = 18 };

static inline double clipf(double v, double lo, double hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

static inline void car_step(const double *p, double s[6], double u_D, double u_delta)
{
    double x = s[0], y = s[1], psi = s[2], v = s[3], D = s[4], delta = s[5];
    double m = p[0], c1 = p[1], c2 = p[2], cm1 = p[3], cm2 = p[4], cr0 = p[5], cr2 = p[6], dt = p[7];
    u_D = clipf(u_D, p[8], p[9]);
    u_delta = clipf(u_delta, p[10], p[11]);
    double fx = (cm1 - cm2 * v) * D - cr2 * v * v - cr0 * tanh(5.0 * v);
    double beta = c1 * delta;
    double sh, ch; /* glibc's sincos gives sin's and cos's bits in one call */
    SINCOS(psi + beta, &sh, &ch);
    double dx = v * ch;
    double dy = v * sh;
    double dpsi = c2 * v * delta;
    double dv = (fx / m) * cos(beta);
    s[0] = x + dt * dx;
    s[1] = y + dt * dy;
    s[2] = psi + dt * dpsi;
    s[3] = clipf(v + dt * dv, p[16], p[17]);
    s[4] = clipf(D + dt * u_D, p[12], p[13]);
    s[5] = clipf(delta + dt * u_delta, p[14], p[15]);
}

/* The arguments of a rollout: states[B, dim], actions[B, T, 2], model[model_len], B, T,
 * out[B, T+1, dim]; parsed and size-checked (0 and an exception on failure). */
typedef struct {
    Py_buffer st, ac, md, out;
    Py_ssize_t B, T;
} rollout_t;

static void rollout_release(rollout_t *r)
{
    Py_buffer *bufs[] = {&r->st, &r->ac, &r->md, &r->out};
    release(bufs, 4);
}

static int rollout_parse(PyObject *args, const char *name, Py_ssize_t dim, Py_ssize_t model_len, rollout_t *r)
{
    if (!PyArg_ParseTuple(args, "y*y*y*nnw*", &r->st, &r->ac, &r->md, &r->B, &r->T, &r->out))
        return 0;
    const Py_ssize_t d = (Py_ssize_t)sizeof(double), B = r->B, T = r->T;
    if (B < 0 || T < 0) {
        PyErr_Format(PyExc_ValueError, "%s: negative B or T", name);
        rollout_release(r);
        return 0;
    }
    if (!need(&r->st, B * dim * d, "states") || !need(&r->ac, B * T * 2 * d, "actions")
        || !need(&r->md, model_len * d, "model") || !need(&r->out, B * (T + 1) * dim * d, "out")) {
        rollout_release(r);
        return 0;
    }
    return 1;
}

/* car_propagate(states[B, 6], actions[B, T, 2], model[18], B, T, out[B, T+1, 6]) */
static PyObject *py_car_propagate(PyObject *self, PyObject *args)
{
    rollout_t r;
    if (!rollout_parse(args, "car_propagate", 6, CAR_MODEL_LEN, &r))
        return NULL;
    const Py_ssize_t B = r.B, T = r.T;
    const double *s0 = (const double *)r.st.buf, *a = (const double *)r.ac.buf, *p = (const double *)r.md.buf;
    double *o = (double *)r.out.buf;
    for (Py_ssize_t b = 0; b < B; b++) {
        double s[6];
        double *ob = o + b * (T + 1) * 6;
        for (int i = 0; i < 6; i++)
            s[i] = ob[i] = s0[b * 6 + i];
        const double *ab = a + b * T * 2;
        for (Py_ssize_t t = 0; t < T; t++) {
            car_step(p, s, ab[2 * t], ab[2 * t + 1]);
            for (int i = 0; i < 6; i++)
                ob[(t + 1) * 6 + i] = s[i];
        }
    }
    rollout_release(&r);
    Py_RETURN_NONE;
}

/* car_step(x, y, psi, v, D, delta, u_D, u_delta, model[18]) -> 6-tuple */
static PyObject *py_car_step(PyObject *self, PyObject *args)
{
    double s[6], u_D, u_delta;
    Py_buffer md;
    if (!PyArg_ParseTuple(args, "ddddddddy*", &s[0], &s[1], &s[2], &s[3], &s[4], &s[5], &u_D, &u_delta,
                          &md))
        return NULL;
    Py_buffer *bufs[] = {&md};
    if (!need(&md, CAR_MODEL_LEN * (Py_ssize_t)sizeof(double), "model")) {
        release(bufs, 1);
        return NULL;
    }
    car_step((const double *)md.buf, s, u_D, u_delta);
    release(bufs, 1);
    return Py_BuildValue("(dddddd)", s[0], s[1], s[2], s[3], s[4], s[5]);
}

/* ---- the point mass: damped, velocity-clipped, semi-implicit Euler ------------------------- */

/* point_propagate(states[B, 4], actions[B, T, 2], model[4] = (a, g, DT, V_CLIP), B, T,
 * out[B, T+1, 4]); actions are clipped to [-1, 1] */
static PyObject *py_point_propagate(PyObject *self, PyObject *args)
{
    rollout_t r;
    if (!rollout_parse(args, "point_propagate", 4, 4, &r))
        return NULL;
    const Py_ssize_t B = r.B, T = r.T;
    const double *s0 = (const double *)r.st.buf, *a = (const double *)r.ac.buf, *p = (const double *)r.md.buf;
    const double ka = p[0], kg = p[1], dt = p[2], vc = p[3];
    double *o = (double *)r.out.buf;
    for (Py_ssize_t b = 0; b < B; b++) {
        double x = s0[b * 4], y = s0[b * 4 + 1], vx = s0[b * 4 + 2], vy = s0[b * 4 + 3];
        double *ob = o + b * (T + 1) * 4;
        ob[0] = x, ob[1] = y, ob[2] = vx, ob[3] = vy;
        const double *ab = a + b * T * 2;
        for (Py_ssize_t t = 0; t < T; t++) {
            double ux = clipf(ab[2 * t], -1.0, 1.0), uy = clipf(ab[2 * t + 1], -1.0, 1.0);
            vx = ka * clipf(vx, -vc, vc) + kg * ux;
            vy = ka * clipf(vy, -vc, vc) + kg * uy;
            x = x + dt * vx;
            y = y + dt * vy;
            double *row = ob + (t + 1) * 4;
            row[0] = x, row[1] = y, row[2] = vx, row[3] = vy;
        }
    }
    rollout_release(&r);
    Py_RETURN_NONE;
}

/* ---- a static KD-tree for planners/nn.py ------------------------------------------------------
 * The tree over n points [n, d] has `depth` levels of splits; node i (root 1, children 2i and
 * 2i + 1) covers the rows [lo, hi) of the permuted points, its children [lo, mid) and [mid, hi)
 * with mid = lo + (hi - lo) / 2, so the ranges follow from n alone and only each node's split
 * dimension and value are stored. Every row of the left range has a coordinate <= the split value
 * on the split dimension, every row of the right range >=. kd_build orders `perm` (the rows of the
 * input) that way; the queries then run on the points gathered in that order, with a `live` byte
 * per row (removed points are skipped, not searched around). */

typedef struct {
    const double *pts;
    Py_ssize_t n, d;
    int depth;
    const int32_t *sdim;
    const double *sval;
    const unsigned char *live;
    const Py_ssize_t *order; /* kd_nearest: ties go to the row of least order (perm: the input index) */
} kd_t;

static void kd_select(const double *pts, Py_ssize_t d, int dim, Py_ssize_t *perm, Py_ssize_t lo,
                      Py_ssize_t hi, Py_ssize_t k)
{   /* quickselect: perm[lo:hi] reordered so that the k-th smallest key is at k */
    hi -= 1;
    while (hi > lo) {
        Py_ssize_t m = lo + (hi - lo) / 2;
        double a = pts[perm[lo] * d + dim], b = pts[perm[m] * d + dim], c = pts[perm[hi] * d + dim];
        double pivot = a < b ? (b < c ? b : (a < c ? c : a)) : (a < c ? a : (b < c ? c : b));
        Py_ssize_t i = lo, j = hi;
        while (i <= j) {
            while (pts[perm[i] * d + dim] < pivot)
                i++;
            while (pts[perm[j] * d + dim] > pivot)
                j--;
            if (i <= j) {
                Py_ssize_t t = perm[i];
                perm[i] = perm[j];
                perm[j] = t;
                i++;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return;
    }
}

static void kd_build_rec(const double *pts, Py_ssize_t d, Py_ssize_t *perm, int32_t *sdim, double *sval,
                         Py_ssize_t node, Py_ssize_t lo, Py_ssize_t hi, int level, int depth)
{
    if (level == depth)
        return;
    int best = 0;
    double spread = -1.0;
    for (int k = 0; k < d; k++) {
        double mn = INFINITY, mx = -INFINITY;
        for (Py_ssize_t i = lo; i < hi; i++) {
            double v = pts[perm[i] * d + k];
            mn = v < mn ? v : mn;
            mx = v > mx ? v : mx;
        }
        if (mx - mn > spread) {
            spread = mx - mn;
            best = k;
        }
    }
    Py_ssize_t mid = lo + (hi - lo) / 2;
    if (hi - lo >= 2)
        kd_select(pts, d, best, perm, lo, hi, mid);
    sdim[node] = best;
    sval[node] = hi > lo ? pts[perm[mid < hi ? mid : lo] * d + best] : 0.0;
    kd_build_rec(pts, d, perm, sdim, sval, 2 * node, lo, mid, level + 1, depth);
    kd_build_rec(pts, d, perm, sdim, sval, 2 * node + 1, mid, hi, level + 1, depth);
}

/* kd_build(points[n, d], n, d, depth, perm[n] intp (out), split_dim[2^(depth+1)] int32 (out),
 * split_val[2^(depth+1)] (out)) */
static PyObject *py_kd_build(PyObject *self, PyObject *args)
{
    Py_buffer pb, permb, sdb, svb;
    Py_ssize_t n, d;
    int depth;
    if (!PyArg_ParseTuple(args, "y*nniw*w*w*", &pb, &n, &d, &depth, &permb, &sdb, &svb))
        return NULL;
    Py_buffer *bufs[] = {&pb, &permb, &sdb, &svb};
    Py_ssize_t m = (Py_ssize_t)1 << (depth < 0 ? 0 : depth + 1);
    if (n < 0 || d < 1 || depth < 0 || depth > 40) {
        PyErr_SetString(PyExc_ValueError, "kd_build: n >= 0, d >= 1 and 0 <= depth <= 40 needed");
        release(bufs, 4);
        return NULL;
    }
    if (!need(&pb, n * d * (Py_ssize_t)sizeof(double), "points") || !need(&permb, n * (Py_ssize_t)sizeof(Py_ssize_t), "perm")
        || !need(&sdb, m * (Py_ssize_t)sizeof(int32_t), "split_dim") || !need(&svb, m * (Py_ssize_t)sizeof(double), "split_val")) {
        release(bufs, 4);
        return NULL;
    }
    Py_ssize_t *perm = (Py_ssize_t *)permb.buf;
    for (Py_ssize_t i = 0; i < n; i++)
        perm[i] = i;
    kd_build_rec((const double *)pb.buf, d, perm, (int32_t *)sdb.buf, (double *)svb.buf, 1, 0, n, 0, depth);
    release(bufs, 4);
    Py_RETURN_NONE;
}

static inline double sq_dist(const double *a, const double *b, Py_ssize_t d)
{
    double s = 0.0;
    for (Py_ssize_t k = 0; k < d; k++) {
        double e = a[k] - b[k];
        s += e * e;
    }
    return s;
}

static void kd_nearest_rec(const kd_t *t, Py_ssize_t node, Py_ssize_t lo, Py_ssize_t hi, int level,
                           const double *q, double *best, Py_ssize_t *arg)
{
    if (level == t->depth) {
        for (Py_ssize_t i = lo; i < hi; i++) {
            if (t->live != NULL && !t->live[i])
                continue;
            double s = sq_dist(q, t->pts + i * t->d, t->d);
            if (s < *best || (s == *best && *arg >= 0 && t->order[i] < t->order[*arg])) {
                *best = s;
                *arg = i;
            }
        }
        return;
    }
    Py_ssize_t mid = lo + (hi - lo) / 2;
    double diff = q[t->sdim[node]] - t->sval[node];
    /* <=: a row at exactly the best distance may still win the tie (lower order) */
    if (diff < 0.0) {
        kd_nearest_rec(t, 2 * node, lo, mid, level + 1, q, best, arg);
        if (diff * diff <= *best)
            kd_nearest_rec(t, 2 * node + 1, mid, hi, level + 1, q, best, arg);
    } else {
        kd_nearest_rec(t, 2 * node + 1, mid, hi, level + 1, q, best, arg);
        if (diff * diff <= *best)
            kd_nearest_rec(t, 2 * node, lo, mid, level + 1, q, best, arg);
    }
}

static Py_ssize_t kd_within_rec(const kd_t *t, Py_ssize_t node, Py_ssize_t lo, Py_ssize_t hi, int level,
                                const double *q, double r2, double r, Py_ssize_t *out, Py_ssize_t count)
{
    if (level == t->depth) {
        for (Py_ssize_t i = lo; i < hi; i++) {
            if (t->live != NULL && !t->live[i])
                continue;
            double s = sq_dist(q, t->pts + i * t->d, t->d);
            if (s <= r2)
                out[count++] = i;
        }
        return count;
    }
    Py_ssize_t mid = lo + (hi - lo) / 2;
    double diff = q[t->sdim[node]] - t->sval[node];
    if (diff <= r)
        count = kd_within_rec(t, 2 * node, lo, mid, level + 1, q, r2, r, out, count);
    if (diff >= -r)
        count = kd_within_rec(t, 2 * node + 1, mid, hi, level + 1, q, r2, r, out, count);
    return count;
}

static int kd_parse(kd_t *t, Py_buffer *pb, Py_buffer *sdb, Py_buffer *svb, PyObject *live, Py_buffer *lb)
{
    Py_ssize_t m = (Py_ssize_t)1 << (t->depth < 0 ? 0 : t->depth + 1);
    if (t->n < 0 || t->d < 1 || t->depth < 0 || t->depth > 40) {
        PyErr_SetString(PyExc_ValueError, "kd: n >= 0, d >= 1 and 0 <= depth <= 40 needed");
        return 0;
    }
    if (!need(pb, t->n * t->d * (Py_ssize_t)sizeof(double), "points") || !need(sdb, m * (Py_ssize_t)sizeof(int32_t), "split_dim")
        || !need(svb, m * (Py_ssize_t)sizeof(double), "split_val"))
        return 0;
    t->pts = (const double *)pb->buf;
    t->sdim = (const int32_t *)sdb->buf;
    t->sval = (const double *)svb->buf;
    t->live = NULL;
    t->order = NULL;
    lb->obj = NULL;
    if (live != Py_None) {
        if (PyObject_GetBuffer(live, lb, PyBUF_SIMPLE) < 0)
            return 0;
        if (!need(lb, t->n, "live")) {
            PyBuffer_Release(lb);
            lb->obj = NULL;
            return 0;
        }
        t->live = (const unsigned char *)lb->buf;
    }
    return 1;
}

/* kd_nearest(points[n, d], n, d, depth, split_dim, split_val, live[n] bool or None, order[n] intp,
 * queries[K, d], K, out_row[K] intp, out_dist[K]): the nearest live row (-1 and inf where none is
 * live); of rows at the same distance, the one of least order */
static PyObject *py_kd_nearest(PyObject *self, PyObject *args)
{
    Py_buffer pb, sdb, svb, ordb, qb, orb, odb, lb;
    PyObject *live;
    Py_ssize_t K;
    kd_t t;
    if (!PyArg_ParseTuple(args, "y*nniy*y*Oy*y*nw*w*", &pb, &t.n, &t.d, &t.depth, &sdb, &svb, &live, &ordb,
                          &qb, &K, &orb, &odb))
        return NULL;
    Py_buffer *bufs[] = {&pb, &sdb, &svb, &ordb, &qb, &orb, &odb};
    if (!kd_parse(&t, &pb, &sdb, &svb, live, &lb)) {
        release(bufs, 7);
        return NULL;
    }
    t.order = (const Py_ssize_t *)ordb.buf;
    if (K < 0 || !need(&ordb, t.n * (Py_ssize_t)sizeof(Py_ssize_t), "order")
        || !need(&qb, K * t.d * (Py_ssize_t)sizeof(double), "queries")
        || !need(&orb, K * (Py_ssize_t)sizeof(Py_ssize_t), "out_row") || !need(&odb, K * (Py_ssize_t)sizeof(double), "out_dist")) {
        if (K < 0)
            PyErr_SetString(PyExc_ValueError, "kd_nearest: K < 0");
        if (lb.obj != NULL)
            PyBuffer_Release(&lb);
        release(bufs, 7);
        return NULL;
    }
    const double *q = (const double *)qb.buf;
    Py_ssize_t *orow = (Py_ssize_t *)orb.buf;
    double *odist = (double *)odb.buf;
    for (Py_ssize_t k = 0; k < K; k++) {
        double best = INFINITY;
        Py_ssize_t arg = -1;
        if (t.n > 0)
            kd_nearest_rec(&t, 1, 0, t.n, 0, q + k * t.d, &best, &arg);
        orow[k] = arg;
        odist[k] = sqrt(best);
    }
    if (lb.obj != NULL)
        PyBuffer_Release(&lb);
    release(bufs, 7);
    Py_RETURN_NONE;
}

/* kd_within(points, n, d, depth, split_dim, split_val, live or None, query[d], r, out[n] intp)
 * -> the number of live rows within distance r (<= r), written to out[0:count] */
static PyObject *py_kd_within(PyObject *self, PyObject *args)
{
    Py_buffer pb, sdb, svb, qb, ob, lb;
    PyObject *live;
    double r;
    kd_t t;
    if (!PyArg_ParseTuple(args, "y*nniy*y*Oy*dw*", &pb, &t.n, &t.d, &t.depth, &sdb, &svb, &live, &qb, &r, &ob))
        return NULL;
    Py_buffer *bufs[] = {&pb, &sdb, &svb, &qb, &ob};
    if (!kd_parse(&t, &pb, &sdb, &svb, live, &lb)) {
        release(bufs, 5);
        return NULL;
    }
    if (!need(&qb, t.d * (Py_ssize_t)sizeof(double), "query") || !need(&ob, t.n * (Py_ssize_t)sizeof(Py_ssize_t), "out")) {
        if (lb.obj != NULL)
            PyBuffer_Release(&lb);
        release(bufs, 5);
        return NULL;
    }
    Py_ssize_t count = 0;
    if (t.n > 0 && r >= 0.0)
        count = kd_within_rec(&t, 1, 0, t.n, 0, (const double *)qb.buf, r * r, r, (Py_ssize_t *)ob.buf, 0);
    if (lb.obj != NULL)
        PyBuffer_Release(&lb);
    release(bufs, 5);
    return PyLong_FromSsize_t(count);
}

/* ---- shortest paths on a grid (planners/guide.py) ------------------------------------------- */

typedef struct {
    double d;
    Py_ssize_t v;
} heap_item;

static void heap_push(heap_item *h, Py_ssize_t *n, double d, Py_ssize_t v)
{
    Py_ssize_t i = (*n)++;
    while (i > 0) {
        Py_ssize_t p = (i - 1) / 2;
        if (h[p].d <= d)
            break;
        h[i] = h[p];
        i = p;
    }
    h[i].d = d;
    h[i].v = v;
}

static heap_item heap_pop(heap_item *h, Py_ssize_t *n)
{
    heap_item top = h[0], last = h[--(*n)];
    Py_ssize_t i = 0;
    for (;;) {
        Py_ssize_t c = 2 * i + 1;
        if (c >= *n)
            break;
        if (c + 1 < *n && h[c + 1].d < h[c].d)
            c++;
        if (last.d <= h[c].d)
            break;
        h[i] = h[c];
        i = c;
    }
    if (*n > 0)
        h[i] = last;
    return top;
}

/* grid_dijkstra(free[H*W] uint8, H, W, res, source, dist[H*W] double, pred[H*W] intp): Dijkstra
 * from `source` over the 8-connected free points of an H x W grid (a step of (dr, dc) costs
 * hypot(dr, dc) * res; a diagonal step needs both points beside it free). Unreached points get
 * dist inf and pred -1, as does the source's pred. */
static PyObject *py_grid_dijkstra(PyObject *self, PyObject *args)
{
    Py_buffer fb, db, pb;
    Py_ssize_t H, W, src;
    double res;
    if (!PyArg_ParseTuple(args, "y*nndnw*w*", &fb, &H, &W, &res, &src, &db, &pb))
        return NULL;
    Py_buffer *bufs[] = {&fb, &db, &pb};
    Py_ssize_t n = H * W;
    if (H <= 0 || W <= 0 || src < 0 || src >= n) {
        PyErr_SetString(PyExc_ValueError, "grid_dijkstra: H and W must be positive and the source on the grid");
        release(bufs, 3);
        return NULL;
    }
    if (!need(&fb, n, "free") || !need(&db, n * (Py_ssize_t)sizeof(double), "dist") ||
        !need(&pb, n * (Py_ssize_t)sizeof(Py_ssize_t), "pred")) {
        release(bufs, 3);
        return NULL;
    }
    const uint8_t *free_ = (const uint8_t *)fb.buf;
    double *dist = (double *)db.buf;
    Py_ssize_t *pred = (Py_ssize_t *)pb.buf;
    heap_item *heap = (heap_item *)PyMem_Malloc((size_t)(8 * n + 1) * sizeof(heap_item));
    uint8_t *done = (uint8_t *)PyMem_Calloc((size_t)n, 1);
    if (heap == NULL || done == NULL) {
        PyMem_Free(heap);
        PyMem_Free(done);
        release(bufs, 3);
        return PyErr_NoMemory();
    }
    static const int dr[8] = {-1, -1, -1, 0, 0, 1, 1, 1}, dc[8] = {-1, 0, 1, -1, 1, -1, 0, 1};
    const double diag = hypot(1.0, 1.0) * res, straight = res;
    for (Py_ssize_t i = 0; i < n; i++) {
        dist[i] = INFINITY;
        pred[i] = -1;
    }
    Py_ssize_t size = 0;
    dist[src] = 0.0;
    heap_push(heap, &size, 0.0, src);
    while (size > 0) {
        heap_item it = heap_pop(heap, &size);
        Py_ssize_t a = it.v;
        if (done[a])
            continue;
        done[a] = 1;
        Py_ssize_t r = a / W, c = a % W;
        for (int k = 0; k < 8; k++) {
            Py_ssize_t rr = r + dr[k], cc = c + dc[k];
            if (rr < 0 || rr >= H || cc < 0 || cc >= W)
                continue;
            Py_ssize_t b = rr * W + cc;
            if (done[b] || !free_[a] || !free_[b])
                continue;
            if (dr[k] && dc[k] && !(free_[rr * W + c] && free_[r * W + cc]))
                continue;
            double nd = it.d + (dr[k] && dc[k] ? diag : straight);
            if (nd < dist[b]) {
                dist[b] = nd;
                pred[b] = a;
                heap_push(heap, &size, nd, b);
            }
        }
    }
    PyMem_Free(heap);
    PyMem_Free(done);
    release(bufs, 3);
    Py_RETURN_NONE;
}

/* ---- module --------------------------------------------------------------------------------- */

static PyMethodDef methods[] = {
    {"disc_hit", py_disc_hit, METH_VARARGS, "disc_hit(x, y, code, w, h, xc, yc, inv_s, rr) -> bool"},
    {"discs_hit", py_discs_hit, METH_VARARGS, "discs_hit(xs, ys, code, w, h, xc, yc, inv_s, rr, out)"},
    {"heading_pair_hits", py_heading_pair_hits, METH_VARARGS,
     "heading_pair_hits(states, cols, offset, code, w, h, xc, yc, inv_s, rr, out)"},
    {"car_propagate", py_car_propagate, METH_VARARGS, "car_propagate(states, actions, model, B, T, out)"},
    {"car_step", py_car_step, METH_VARARGS, "car_step(x, y, psi, v, D, delta, u_D, u_delta, model)"},
    {"point_propagate", py_point_propagate, METH_VARARGS,
     "point_propagate(states, actions, model, B, T, out)"},
    {"kd_build", py_kd_build, METH_VARARGS, "kd_build(points, n, d, depth, perm, split_dim, split_val)"},
    {"kd_nearest", py_kd_nearest, METH_VARARGS,
     "kd_nearest(points, n, d, depth, split_dim, split_val, live, queries, K, out_row, out_dist)"},
    {"kd_within", py_kd_within, METH_VARARGS,
     "kd_within(points, n, d, depth, split_dim, split_val, live, query, r, out) -> count"},
    {"grid_dijkstra", py_grid_dijkstra, METH_VARARGS,
     "grid_dijkstra(free, H, W, res, source, dist, pred)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_ckernels",
    "Compiled collision and propagation kernels (see ditree_envs/kernels.py).", -1, methods,
};

PyMODINIT_FUNC PyInit__ckernels(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddStringConstant(m, "SOURCE_HASH", DITREE_SOURCE_HASH) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
