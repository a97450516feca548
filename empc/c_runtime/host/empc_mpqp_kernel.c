/* Per-region arithmetic of the offline mpQP solver (host side, never target code).
 *
 * empc.mpqp.solver explores critical regions one at a time, and every region needs
 * the same small dense computations: its rows from the KKT system, the certificate
 * of its Chebyshev LP, the polar points of its rows for Qhull and the reading of
 * Qhull's answer, and at degenerate facets its vertices, the exchange's ratio test
 * and the covering test.  In numpy each is a dozen calls of a few microseconds on arrays
 * of a few tens of rows, so the interpreter, not the arithmetic, set the solver's
 * speed.  These functions do the same maths in one call each.  The numpy path of
 * empc/mpqp/solver.py and empc/mpqp/lp.py is the reference: same formulas, same
 * tolerances, same decisions up to round-off.  docs/mpqp.md gives the derivations.
 *
 * Layout: every matrix is row-major with an explicit leading dimension (lda) where
 * the caller passes a view; L is column-major (LAPACK's layout, for dpotrs).
 */
#include <math.h>

#define EMPC_MPQP_MAX_P1 64

/* Rows of the critical region of the active set a (sorted, k indices) of the
 * least-distance problem  min 1/2|u|^2  s.t.  M u <= D [t; 1],  G = M M^T:
 *
 *   G_aa = L L^T              (Cholesky; LICQ fails if a pivot^2 < 1e-10)
 *   Y    = G_aa^-1 D_a        (k x (p+1))
 *   S_i  = D_i - G_ia Y  (i not in a),   S_a = -Y
 *
 * Row i of the region is -S_i[:p] t <= S_i[p], scaled to a unit normal; rows with
 * |S_i[:p]| <= 1e-10 max(|S_i[p]|, dscale) do not depend on t and are dropped (or
 * make the region empty if S_i[p] < -1e-9 dscale).  The rows, then the ntr
 * parameter rows TE t <= Te, are written into the Chebyshev LP matrix
 * A = [E 1; TE 1; 0 1] and bounds bu = [e; Te; 1]   ((m + 1) x (p + 1), row-major).
 *
 * Returns the number nl of kept rows (their indices in labels[0..nl), then ntr
 * entries -1), -1 if LICQ fails, -2 if a constant row is violated, -3 if p + 1
 * exceeds EMPC_MPQP_MAX_P1.
 */
int empc_mpqp_region(int mk, int p, const double *G, const double *D, int k, const long *a,
                     int ntr, const double *TE, const double *Te, double dscale,
                     double *L, double *Y, double *A, double *bu, long *labels)
{
    const int p1 = p + 1;
    double srow[EMPC_MPQP_MAX_P1];
    double mind = INFINITY;
    int i, j, q, r, c, ai = 0, nl = 0, m;

    if (p1 > EMPC_MPQP_MAX_P1)
        return -3;
    for (j = 0; j < k; j++) {                 /* column-major lower Cholesky */
        for (i = j; i < k; i++) {
            double s = G[a[i] * mk + a[j]];
            for (q = 0; q < j; q++)
                s -= L[q * k + i] * L[q * k + j];
            if (i == j) {
                if (!(s > 0.0))
                    return -1;
                if (s < mind)
                    mind = s;
                L[j * k + j] = sqrt(s);
            } else {
                L[j * k + i] = s / L[j * k + j];
            }
        }
        for (i = 0; i < j; i++)
            L[j * k + i] = 0.0;
    }
    if (k > 0 && mind < 1e-10)
        return -1;
    for (i = 0; i < k; i++)                   /* forward: L W = D_a */
        for (c = 0; c < p1; c++) {
            double s = D[a[i] * p1 + c];
            for (q = 0; q < i; q++)
                s -= L[q * k + i] * Y[q * p1 + c];
            Y[i * p1 + c] = s / L[i * k + i];
        }
    for (i = k - 1; i >= 0; i--)              /* backward: L^T Y = W */
        for (c = 0; c < p1; c++) {
            double s = Y[i * p1 + c];
            for (q = i + 1; q < k; q++)
                s -= L[i * k + q] * Y[q * p1 + c];
            Y[i * p1 + c] = s / L[i * k + i];
        }
    for (r = 0; r < mk; r++) {
        double nh = 0.0, g;
        if (ai < k && a[ai] == r) {
            for (c = 0; c < p1; c++)
                srow[c] = -Y[ai * p1 + c];
            ai++;
        } else {
            for (c = 0; c < p1; c++)
                srow[c] = D[r * p1 + c];
            for (q = 0; q < k; q++) {
                const double gq = G[r * mk + a[q]];
                for (c = 0; c < p1; c++)
                    srow[c] -= gq * Y[q * p1 + c];
            }
        }
        for (c = 0; c < p; c++)
            nh += srow[c] * srow[c];
        nh = sqrt(nh);
        g = srow[p];
        if (nh <= 1e-10 * fmax(fabs(g), dscale)) {
            if (g < -1e-9 * dscale)
                return -2;
            continue;
        }
        for (c = 0; c < p; c++)
            A[nl * p1 + c] = -srow[c] / nh;
        A[nl * p1 + p] = 1.0;
        bu[nl] = g / nh;
        labels[nl++] = r;
    }
    for (r = 0; r < ntr; r++) {
        for (c = 0; c < p; c++)
            A[(nl + r) * p1 + c] = TE[r * p + c];
        A[(nl + r) * p1 + p] = 1.0;
        bu[nl + r] = Te[r];
        labels[nl + r] = -1;
    }
    m = nl + ntr;
    for (c = 0; c < p; c++)
        A[m * p1 + c] = 0.0;
    A[m * p1 + p] = 1.0;
    bu[m] = 1.0;
    return nl;
}

/* The quick optimality certificate of an LP answer (x, lam) of
 *   min c.x  s.t.  bl <= A x <= bu        (A: m x n row-major, DAQP's sign convention:
 *                                          lam_i > 0 on an upper bound, < 0 on a lower one)
 * with the tolerances of empc.mpqp.lp._certify: dual residual |c + A^T lam|_inf <= 1e-10 sc,
 * every row A_i x - bu_i <= 1e-10 (1 + |A_i|.|x|) (and bl_i - A_i x likewise where
 * bl_i > -1e29: a stricter test than the numpy quick path, which leaves lower bounds
 * to the full test), and duality gap
 * |c.x + sum_i lam_i b_i| <= 1e-10 (sc + |c.x|) with b_i = bu_i (lam_i > 0) or bl_i (lam_i < 0).
 * Returns 1 if every test passes, 0 otherwise (the caller then runs the full test,
 * which also repairs answers that are only slightly off).
 */
int empc_mpqp_lp_certify(int m, int n, const double *c, const double *A, const double *bu,
                         const double *bl, const double *x, const double *lam, double sc)
{
    double res[EMPC_MPQP_MAX_P1];
    double cx = 0.0, dual = 0.0;
    int i, j;

    if (n > EMPC_MPQP_MAX_P1)
        return 0;
    for (j = 0; j < n; j++)
        res[j] = c[j];
    for (i = 0; i < m; i++) {
        const double li = lam[i];
        const double *Ai = A + (long)i * n;
        double ax = 0.0, aax = 0.0;
        if (li != 0.0) {
            for (j = 0; j < n; j++)
                res[j] += Ai[j] * li;
            dual += li * (li > 0.0 ? bu[i] : bl[i]);
        }
        for (j = 0; j < n; j++) {
            ax += Ai[j] * x[j];
            aax += fabs(Ai[j]) * fabs(x[j]);
        }
        if (!(ax - bu[i] <= 1e-10 * (1.0 + aax)))       /* also rejects NaN */
            return 0;
        if (bl[i] > -1e29 && !(bl[i] - ax <= 1e-10 * (1.0 + aax)))
            return 0;
    }
    for (j = 0; j < n; j++) {
        if (!(fabs(res[j]) <= 1e-10 * sc))
            return 0;
        cx += c[j] * x[j];
    }
    return fabs(cx + dual) <= 1e-10 * (sc + fabs(cx));
}

/* Polar points of a region {t : E t <= e} (m rows, the last nbox are the box rows)
 * about an interior point c with Chebyshev radius r:  slack_i = e_i - E_i.c > 0 and
 * q_i = E_i r / slack_i.  Row i is a facet iff q_i is a vertex of the convex hull of
 * the q's.  Rows implied by the box (sum_k |E_ik| <= e_i + 1e-12) are left out, the
 * box rows are always in: their polar points lie inside the hull of the box rows'.
 * Writes slack (m), the candidate rows ci (nc) and their points Q (nc x p); returns nc.
 */
int empc_mpqp_polar_points(int m, int p, int lda, const double *E, const double *e,
                           const double *c, double r, int nbox, double *slack, long *ci,
                           double *Q)
{
    int i, j, nc = 0;

    for (i = 0; i < m; i++) {
        const double *Ei = E + (long)i * lda;
        double ec = 0.0, sa = 0.0;
        for (j = 0; j < p; j++) {
            ec += Ei[j] * c[j];
            sa += fabs(Ei[j]);
        }
        slack[i] = e[i] - ec;
        if (sa > e[i] + 1e-12 || i >= m - nbox) {
            const double w = r / slack[i];
            for (j = 0; j < p; j++)
                Q[nc * p + j] = Ei[j] * w;
            ci[nc++] = i;
        }
    }
    return nc;
}

/* Qhull's answer on the polar points read back as rows of the region: the rows
 * whose point is a vertex of some simplex (ns x p indices into the nc points) are
 * facets (hit, in candidate order; the count is returned); a row whose point is no
 * vertex is redundant only if it lies inside every hull facet n.q + o <= 0 (nf rows
 * of eq = [n o], unit n) by the margin 1e-7, otherwise it is undecided (und,
 * *nund of them, in candidate order) and goes on to a facet LP.  mark is nc ints
 * of workspace.
 */
int empc_mpqp_polar_classify(int nc, int p, const double *Q, const long *ci, int ns,
                             const int *simplices, int nf, const double *eq, long *hit,
                             long *und, int *nund, int *mark)
{
    int i, j, f, nh = 0, nu = 0;

    for (i = 0; i < nc; i++)
        mark[i] = 0;
    for (i = 0; i < ns * p; i++)
        if (simplices[i] >= 0 && simplices[i] < nc)
            mark[simplices[i]] = 1;
    for (i = 0; i < nc; i++) {
        if (mark[i]) {
            hit[nh++] = ci[i];
            continue;
        }
        for (f = 0; f < nf; f++) {
            const double *ef = eq + (long)f * (p + 1);
            double d = ef[p];
            for (j = 0; j < p; j++)
                d += Q[i * p + j] * ef[j];
            if (d >= -1e-7) {
                und[nu++] = ci[i];
                break;
            }
        }
    }
    *nund = nu;
    return nh;
}

/* Vertices of a region from its polar hull: a hull facet n.q + o = 0 (o < 0, unit n)
 * is the vertex t = c - r n / o.  eq is nf x (p + 1) = [n o]; writes V (nf x p).
 * Returns nf, or -1 if some o >= -1e-12 (the interior point is on a facet: unknown).
 */
int empc_mpqp_region_vertices(int nf, int p, const double *eq, const double *c, double r,
                              double *V)
{
    int f, j;

    for (f = 0; f < nf; f++)
        if (!(eq[(long)f * (p + 1) + p] < -1e-12))
            return -1;
    for (f = 0; f < nf; f++) {
        const double *ef = eq + (long)f * (p + 1);
        for (j = 0; j < p; j++)
            V[f * p + j] = c[j] + r * (-ef[j] / ef[p]);
    }
    return nf;
}

/* Vertices of the facet E_jf t = e_jf of a region: the region's vertices V (nv x p)
 * with |E_jf.v - e_jf| <= 1e-8, copied to VF.  Returns their number, -1 if there are
 * fewer than p (the facet's vertices are not all known), -2 if some row of the region
 * is violated at one of them by more than 1e-7 (inaccurate vertices: not to be used).
 */
int empc_mpqp_facet_vertices(int nv, int p, const double *V, int m, int lda, const double *E,
                             const double *e, int jf, double *VF)
{
    const double *nj = E + (long)jf * lda;
    int v, i, j, n = 0;

    for (v = 0; v < nv; v++) {
        double s = 0.0;
        for (j = 0; j < p; j++)
            s += V[v * p + j] * nj[j];
        if (fabs(s - e[jf]) <= 1e-8) {
            for (j = 0; j < p; j++)
                VF[n * p + j] = V[v * p + j];
            n++;
        }
    }
    if (n < p)
        return -1;
    for (i = 0; i < m; i++) {
        const double *Ei = E + (long)i * lda;
        for (v = 0; v < n; v++) {
            double s = 0.0;
            for (j = 0; j < p; j++)
                s += Ei[j] * VF[v * p + j];
            if (!(s - e[i] <= 1e-7))
                return -2;
        }
    }
    return n;
}

/* The exchange across the facet of a constraint i outside the active set a (k rows,
 * Cholesky factor L of G_aa, column-major) when a + {i} breaks LICQ:
 * alpha = G_aa^-1 G_ai; if 1 - G_ia alpha > 1e-10 the rows are independent (returns -1).
 * Otherwise the candidates to leave are the k with alpha_k > 1e-9 max(max|alpha|, 1)
 * (pos, returned count; 0: none, the facet is on the feasible set's boundary).  alpha
 * (k) is written too.
 */
int empc_mpqp_exchange_alpha(int k, int mk, const double *L, const double *G, const long *a,
                             long i, double *alpha, long *pos)
{
    double gd = 0.0, amax = 0.0, thr;
    int q, r, n = 0;

    for (q = 0; q < k; q++) {                 /* forward: L w = g */
        double s = G[a[q] * mk + i];
        for (r = 0; r < q; r++)
            s -= L[r * k + q] * alpha[r];
        alpha[q] = s / L[q * k + q];
    }
    for (q = k - 1; q >= 0; q--) {            /* backward: L^T alpha = w */
        double s = alpha[q];
        for (r = q + 1; r < k; r++)
            s -= L[q * k + r] * alpha[r];
        alpha[q] = s / L[q * k + q];
    }
    for (q = 0; q < k; q++)
        gd += G[a[q] * mk + i] * alpha[q];
    if (!(1.0 - gd <= 1e-10))                 /* G_ii = 1 (unit rows) */
        return -1;
    for (q = 0; q < k; q++)
        if (fabs(alpha[q]) > amax)
            amax = fabs(alpha[q]);
    thr = 1e-9 * (amax > 1.0 ? amax : 1.0);
    for (q = 0; q < k; q++)
        if (alpha[q] > thr)
            pos[n++] = q;
    return n;
}

/* The ratio test of the exchange at every facet vertex: with Y (k x (p+1), the dual law
 * -lambda_a(t) = Y [t; 1]) the row leaving at vertex v is the first q in pos minimising
 * -(Y_q.[v; 1]) / alpha_q.  Returns the position in pos that wins at every vertex, or -1
 * if the vertices disagree (the facet is split between several neighbours).
 */
int empc_mpqp_exchange_winner(int npos, const long *pos, const double *alpha, int p,
                              const double *Y, int nvf, const double *VF)
{
    int v, q, j, w0 = -1;

    for (v = 0; v < nvf; v++) {
        int w = 0;
        double best = INFINITY;
        for (q = 0; q < npos; q++) {
            const double *Yq = Y + pos[q] * (p + 1);
            double s = 0.0, val;
            for (j = 0; j < p; j++)
                s += VF[v * p + j] * Yq[j];
            s += Yq[p];
            val = -(s / alpha[pos[q]]);
            if (val < best) {
                best = val;
                w = q;
            }
        }
        if (v == 0)
            w0 = w;
        else if (w != w0)
            return -1;
    }
    return w0;
}

/* True (1) if the region {E t <= e} (m rows, leading dimension lda) has its centre c
 * beyond the hyperplane nrm.t = off by more than tol and contains every facet vertex
 * (VF, nvf x p) to 1e-7: by convexity it then contains the whole facet and a
 * full-dimensional set just beyond it.
 */
int empc_mpqp_covers(int m, int p, int lda, const double *E, const double *e, const double *c,
                     const double *nrm, double off, double tol, int nvf, const double *VF)
{
    double s = 0.0;
    int i, v, j;

    for (j = 0; j < p; j++)
        s += nrm[j] * c[j];
    if (!(s - off > tol))
        return 0;
    for (i = 0; i < m; i++) {
        const double *Ei = E + (long)i * lda;
        for (v = 0; v < nvf; v++) {
            double d = 0.0;
            for (j = 0; j < p; j++)
                d += Ei[j] * VF[v * p + j];
            if (!(d - e[i] <= 1e-7))
                return 0;
        }
    }
    return 1;
}

/* Upper bounds by weak duality (empc.mpqp.certify.dual_bound, the reference):
 * for the polytope {t : E t <= e} inside the box [-1, 1]^p, a basis S (ns row
 * indices sup, ns <= p) and the nd objectives d = D[drows[q]] (rows of D, leading
 * dimension ldd),
 *
 *   y  = max(0, (E_S E_S^T)^-1 E_S d)       (least squares, Cholesky of the Gram matrix)
 *   r  = E_S^T y - d
 *   ub = e_S.y + |r|_1 + 1e-14 (|e_S|.y + sum_i y_i |E_i|_1) + 1e-12
 *
 * and max d.t <= ub on the polytope for every y >= 0 (d.t = y.(E_S t) - r.t and
 * |t_j| <= 1).  Returns 0, or -1 if the Gram matrix is not positive definite (pivot
 * <= 1e-12: the caller then takes ub = +inf), -3 if ns or p exceed EMPC_MPQP_MAX_P1.
 */
int empc_mpqp_dual_bound(int p, int lda, const double *E, const double *e, int ns, const long *sup,
                         int ldd, const double *D, int nd, const long *drows, double *ub)
{
    double Lg[EMPC_MPQP_MAX_P1 * EMPC_MPQP_MAX_P1];
    double y[EMPC_MPQP_MAX_P1], r[EMPC_MPQP_MAX_P1], en1[EMPC_MPQP_MAX_P1];
    int i, j, k, q;

    if (ns > EMPC_MPQP_MAX_P1 || p > EMPC_MPQP_MAX_P1 || ns < 1)
        return -3;
    /* Gram matrix and its Cholesky factor (lower, row-major ns x ns) */
    for (i = 0; i < ns; i++) {
        const double *Ei = E + sup[i] * (long)lda;
        double a1 = 0.0;
        for (k = 0; k < p; k++)
            a1 += fabs(Ei[k]);
        en1[i] = a1;
        for (j = 0; j <= i; j++) {
            const double *Ej = E + sup[j] * (long)lda;
            double s = 0.0;
            for (k = 0; k < p; k++)
                s += Ei[k] * Ej[k];
            Lg[i * ns + j] = s;
        }
    }
    for (i = 0; i < ns; i++) {
        for (j = 0; j <= i; j++) {
            double s = Lg[i * ns + j];
            for (k = 0; k < j; k++)
                s -= Lg[i * ns + k] * Lg[j * ns + k];
            if (i == j) {
                if (!(s > 1e-12))
                    return -1;
                Lg[i * ns + i] = sqrt(s);
            } else {
                Lg[i * ns + j] = s / Lg[j * ns + j];
            }
        }
    }
    for (q = 0; q < nd; q++) {
        const double *d = D + drows[q] * (long)ldd;
        double b, err, r1;
        /* y = L^-T L^-1 E_S d */
        for (i = 0; i < ns; i++) {
            const double *Ei = E + sup[i] * (long)lda;
            double s = 0.0;
            for (k = 0; k < p; k++)
                s += Ei[k] * d[k];
            for (k = 0; k < i; k++)
                s -= Lg[i * ns + k] * y[k];
            y[i] = s / Lg[i * ns + i];
        }
        for (i = ns - 1; i >= 0; i--) {
            double s = y[i];
            for (k = i + 1; k < ns; k++)
                s -= Lg[k * ns + i] * y[k];
            y[i] = s / Lg[i * ns + i];
        }
        for (k = 0; k < p; k++)
            r[k] = -d[k];
        b = 0.0;
        err = 0.0;
        for (i = 0; i < ns; i++) {
            const double *Ei = E + sup[i] * (long)lda;
            double yi = y[i] > 0.0 ? y[i] : 0.0;
            if (yi == 0.0)
                continue;
            for (k = 0; k < p; k++)
                r[k] += yi * Ei[k];
            b += yi * e[sup[i]];
            err += yi * (fabs(e[sup[i]]) + en1[i]);
        }
        r1 = 0.0;
        for (k = 0; k < p; k++)
            r1 += fabs(r[k]);
        ub[q] = b + r1 + 1e-14 * err + 1e-12;
    }
    return 0;
}
