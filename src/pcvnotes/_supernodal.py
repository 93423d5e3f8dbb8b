"""Compiled kernels of the supernodal LDL^T factorization and the selected (Takahashi) inverse
behind :func:`pcvnotes.rao.selected_inverse` and :func:`pcvnotes.rao.ldl_factor`.

They live in their own module so that numba's on-disk cache (keyed on this file) survives edits
of ``rao.py``: the formula-mutation suite edits ``rao.py`` many times and would otherwise
recompile every kernel for each mutant. The algorithms are explained in chapter 2 and in the
docstrings of ``rao.py``; these functions take and return plain arrays only.
"""

import numpy as np

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is in environment.txt; without it, plain Python
    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


# numba kernels of the supernodal factorization and selected inverse (cached on disk)

_FM = {"reassoc", "contract", "nsz"}  # vectorized sums; NaN and inf keep their meaning


@njit(cache=True)
def _etree(indptr, indices, perm, iperm):
    """Elimination tree of P A P^T (Liu's algorithm with path compression).

    ``perm[k]`` is the original index of new index k, ``iperm`` its inverse."""
    n = perm.size
    parent = np.full(n, -1, np.int64)
    ancestor = np.full(n, -1, np.int64)
    for k in range(n):
        j = perm[k]
        for p in range(indptr[j], indptr[j + 1]):
            i = iperm[indices[p]]
            while i != -1 and i < k:
                nxt = ancestor[i]
                ancestor[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    return parent


@njit(cache=True)
def _postorder(parent):
    n = parent.size
    head = np.full(n, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for j in range(n - 1, -1, -1):
        if parent[j] != -1:
            nxt[j] = head[parent[j]]
            head[parent[j]] = j
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for r in range(n):
        if parent[r] != -1:
            continue
        top = 0
        stack[0] = r
        while top >= 0:
            p = stack[top]
            c = head[p]
            if c == -1:
                top -= 1
                post[k] = p
                k += 1
            else:
                head[p] = nxt[c]
                top += 1
                stack[top] = c
    return post


@njit(cache=True)
def _colcounts(indptr, indices, perm, iperm, parent):
    """Column counts of L (diagonal included) for a postordered P A P^T (Gilbert, Ng & Peyton;
    the symmetric case of CSparse's cs_counts)."""
    n = parent.size
    first = np.full(n, -1, np.int64)
    maxfirst = np.full(n, -1, np.int64)
    prevleaf = np.full(n, -1, np.int64)
    ancestor = np.arange(n)
    delta = np.zeros(n, np.int64)
    for k in range(n):
        j = k
        delta[j] = 1 if first[j] == -1 else 0
        while j != -1 and first[j] == -1:
            first[j] = k
            j = parent[j]
    for j in range(n):
        if parent[j] != -1:
            delta[parent[j]] -= 1
        oj = perm[j]
        for p in range(indptr[oj], indptr[oj + 1]):
            i = iperm[indices[p]]
            if i <= j or first[j] <= maxfirst[i]:
                continue
            maxfirst[i] = first[j]
            jprev = prevleaf[i]
            prevleaf[i] = j
            delta[j] += 1
            if jprev != -1:
                q = jprev
                while q != ancestor[q]:
                    q = ancestor[q]
                s = jprev
                while s != q:
                    sp = ancestor[s]
                    ancestor[s] = q
                    s = sp
                delta[q] -= 1
        if parent[j] != -1:
            ancestor[j] = parent[j]
    for j in range(n):
        if parent[j] != -1:
            delta[parent[j]] += delta[j]
    return delta


@njit(cache=True)
def _supernodes(parent, counts):
    """Fundamental supernodes of a postordered etree, then relaxed amalgamation (CHOLMOD's
    rule): a supernode is merged into its parent when the two are contiguous and the merged
    block stays narrow or adds few explicit zeros."""
    n = parent.size
    nchild = np.zeros(n, np.int64)
    for j in range(n):
        if parent[j] != -1:
            nchild[parent[j]] += 1
    start = np.empty(n + 1, np.int64)
    ns = 0
    for j in range(n):
        if (j == 0 or parent[j - 1] != j or counts[j - 1] != counts[j] + 1
                or nchild[j] != 1):
            start[ns] = j
            ns += 1
    start[ns] = n
    snode = np.empty(n, np.int64)
    for s in range(ns):
        for j in range(start[s], start[s + 1]):
            snode[j] = s
    width = np.empty(ns, np.int64)
    rows = np.empty(ns, np.int64)
    zeros = np.zeros(ns, np.int64)
    sparent = np.full(ns, -1, np.int64)
    for s in range(ns):
        width[s] = start[s + 1] - start[s]
        rows[s] = counts[start[s]]
        p = parent[start[s + 1] - 1]
        if p != -1:
            sparent[s] = snode[p]
    keep = np.ones(ns, np.bool_)
    for s in range(ns - 1):
        t = s + 1
        if sparent[s] != t:
            continue
        ws, wt = width[s], width[t]
        new_rows = ws + rows[t]
        stored_s = ws * new_rows - ws * (ws - 1) // 2
        stored_t = wt * rows[t] - wt * (wt - 1) // 2
        add = zeros[s] + zeros[t] + stored_s - (ws * rows[s] - ws * (ws - 1) // 2)
        w = ws + wt
        frac = add / (stored_s + stored_t)
        if w <= 4 or (w <= 16 and frac < 0.8) or (w <= 48 and frac < 0.1) or frac < 0.05:
            keep[s] = False
            width[t] = w
            rows[t] = new_rows
            zeros[t] = add
            start[t] = start[s]
    out = np.empty(ns + 1, np.int64)
    m = 0
    for s in range(ns):
        if keep[s]:
            out[m] = start[s]
            m += 1
    out[m] = n
    return out[:m + 1]


@njit(cache=True)
def _symbolic(indptr, indices, perm, iperm, parent, sstart):
    """Row structures R_s (sorted, starting with the supernode's own columns)."""
    n = parent.size
    ns = sstart.size - 1
    snode = np.empty(n, np.int64)
    for s in range(ns):
        for j in range(sstart[s], sstart[s + 1]):
            snode[j] = s
    sparent = np.full(ns, -1, np.int64)
    for s in range(ns):
        p = parent[sstart[s + 1] - 1]
        if p != -1:
            sparent[s] = snode[p]
    # children lists
    head = np.full(ns, -1, np.int64)
    nxt = np.full(ns, -1, np.int64)
    for s in range(ns - 1, -1, -1):
        if sparent[s] != -1:
            nxt[s] = head[sparent[s]]
            head[sparent[s]] = s
    mark = np.full(n, -1, np.int64)
    rptr = np.zeros(ns + 1, np.int64)
    cap = 4 * (n + 1)
    rind = np.empty(cap, np.int64)
    tmp = np.empty(n, np.int64)
    for s in range(ns):
        f, l = sstart[s], sstart[s + 1]
        m = 0
        for j in range(f, l):
            mark[j] = s
            tmp[m] = j
            m += 1
        for j in range(f, l):
            oj = perm[j]
            for p in range(indptr[oj], indptr[oj + 1]):
                i = iperm[indices[p]]
                if i >= l and mark[i] != s:
                    mark[i] = s
                    tmp[m] = i
                    m += 1
        c = head[s]
        while c != -1:
            for p in range(rptr[c], rptr[c + 1]):
                i = rind[p]
                if i >= l and mark[i] != s:
                    mark[i] = s
                    tmp[m] = i
                    m += 1
            c = nxt[c]
        if rptr[s] + m > cap:
            cap = max(2 * cap, rptr[s] + m)
            new = np.empty(cap, np.int64)
            new[:rptr[s]] = rind[:rptr[s]]
            rind = new
        rind[rptr[s]:rptr[s] + m] = np.sort(tmp[:m])
        rptr[s + 1] = rptr[s] + m
    return snode, sparent, rptr, rind[:rptr[ns]].copy()


@njit(cache=True)
def _block_offsets(sstart, rptr):
    ns = sstart.size - 1
    lptr = np.zeros(ns + 1, np.int64)
    for s in range(ns):
        lptr[s + 1] = lptr[s] + (rptr[s + 1] - rptr[s]) * (sstart[s + 1] - sstart[s])
    return lptr


@njit(cache=True)
def _find(rind, a, b, x):
    """Position of x in the sorted rind[a:b] (binary search), or -1."""
    lo, hi = a, b
    while lo < hi:
        mid = (lo + hi) // 2
        if rind[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    if lo < b and rind[lo] == x:
        return lo - a
    return -1


@njit(cache=True)
def _scatter_input(indptr, indices, data, perm, iperm, sstart, snode, rptr, rind, lptr):
    """The lower triangle of P A P^T into the supernodal blocks (a position map per supernode)."""
    vals = np.zeros(lptr[-1])
    n = perm.size
    pos = np.empty(n, np.int64)
    for s in range(sstart.size - 1):
        f, l = sstart[s], sstart[s + 1]
        w = l - f
        for q in range(rptr[s], rptr[s + 1]):
            pos[rind[q]] = q - rptr[s]
        for j in range(f, l):
            oj = perm[j]
            for p in range(indptr[oj], indptr[oj + 1]):
                i = iperm[indices[p]]
                if i >= j:
                    vals[lptr[s] + pos[i] * w + (j - f)] += data[p]
    return vals


@njit(cache=True)
def _relpos(rind, rs, r, q1, rt0, rt1, rel):
    """rel[q] = position in R_t (rind[rt0:rt1]) of rind[rs + q], for q = q1, ..., r - 1."""
    p = rt0 + rind[rs + q1] - rind[rt0]
    for q in range(q1, r):
        x = rind[rs + q]
        while rind[p] != x:
            p += 1
        rel[q] = p - rt0


@njit(cache=True)
def _run_end(rind, rs, r, q, lt):
    qe = q
    while qe < r and rind[rs + qe] < lt:
        qe += 1
    return qe


@njit(cache=True, fastmath=_FM)
def _tri_inverse(B, w, Li):
    """Li = inverse of the lower triangular B[:w, :w] (row-oriented, contiguous inner loops)."""
    for i in range(w):
        for j in range(i + 1):
            Li[i, j] = 0.0
        Li[i, i] = 1.0
        for j in range(i):
            a = B[i, j]
            if a != 0.0:
                for k in range(j + 1):
                    Li[i, k] -= a * Li[j, k]
        d = 1.0 / B[i, i]
        for k in range(i + 1):
            Li[i, k] *= d
        for k in range(i + 1, w):
            Li[i, k] = 0.0


@njit(cache=True, fastmath=_FM)
def _factor(vals, sstart, snode, rptr, rind, lptr, bad):
    """Right-looking supernodal Cholesky in place; returns 0, or 1 + the column of a pivot that
    is not positive (its value in ``bad[0]``)."""
    ns = sstart.size - 1
    maxr = 0
    maxw = 0
    for s in range(ns):
        maxr = max(maxr, rptr[s + 1] - rptr[s])
        maxw = max(maxw, sstart[s + 1] - sstart[s])
    rel = np.empty(maxr, np.int64)
    for s in range(ns):
        f = sstart[s]
        w = sstart[s + 1] - f
        r = rptr[s + 1] - rptr[s]
        rs = rptr[s]
        m = r - w
        B = vals[lptr[s]:lptr[s + 1]].reshape(r, w)
        # Cholesky of the diagonal block and solve of the block below, column by column
        for k in range(w):
            d = B[k, k]
            for j in range(k):
                d -= B[k, j] * B[k, j]
            if not d > 0.0:
                bad[0] = d
                return f + k + 1
            d = np.sqrt(d)
            B[k, k] = d
            for i in range(k + 1, r):
                x = B[i, k]
                for j in range(k):
                    x -= B[i, j] * B[k, j]
                B[i, k] = x / d
        if m == 0:
            continue
        # scatter -Bb Bb^T into the ancestors, one ancestor supernode at a time
        q = w
        while q < r:
            t = snode[rind[rs + q]]
            ft = sstart[t]
            wt = sstart[t + 1] - ft
            qe = _run_end(rind, rs, r, q, ft + wt)
            _relpos(rind, rs, r, q, rptr[t], rptr[t + 1], rel)
            T = vals[lptr[t]:lptr[t + 1]].reshape(rptr[t + 1] - rptr[t], wt)
            for q2 in range(q, r):
                row = rel[q2]
                for qc in range(q, min(qe, q2 + 1)):
                    x = 0.0
                    for k in range(w):
                        x += B[q2, k] * B[qc, k]
                    T[row, rind[rs + qc] - ft] -= x
            q = qe
    return 0


@njit(cache=True, fastmath=_FM)
def _selinv(vals, sstart, snode, rptr, rind, lptr):
    """Blocked Takahashi recursion, in place: on entry the Cholesky factor, on exit Z = A^-1 on
    the supernodal pattern (full diagonal blocks)."""
    ns = sstart.size - 1
    maxr = 0
    maxw = 0
    for s in range(ns):
        maxr = max(maxr, rptr[s + 1] - rptr[s])
        maxw = max(maxw, sstart[s + 1] - sstart[s])
    rel = np.empty(maxr, np.int64)
    Zbuf = np.empty(maxr * maxr)
    Libuf = np.empty(maxw * maxw)
    LiTbuf = np.empty(maxw * maxw)
    LhTbuf = np.empty(maxr * maxw)
    YTbuf = np.empty(maxr * maxw)
    for s in range(ns - 1, -1, -1):
        f = sstart[s]
        w = sstart[s + 1] - f
        r = rptr[s + 1] - rptr[s]
        rs = rptr[s]
        B = vals[lptr[s]:lptr[s + 1]].reshape(r, w)
        m = r - w
        Li = Libuf[:w * w].reshape(w, w)
        _tri_inverse(B, w, Li)
        LiT = LiTbuf[:w * w].reshape(w, w)          # upper triangular L_ss^-T
        for a in range(w):
            for b in range(w):
                LiT[a, b] = Li[b, a]
        # LhT = (L_Rs L_ss^-1)^T, w x m
        LhT = LhTbuf[:m * w].reshape(w, m)
        for i in range(m):
            for j in range(w):
                x = 0.0
                for k in range(j, w):
                    x += B[w + i, k] * LiT[j, k]
                LhT[j, i] = x
        # gather the lower triangle of Z_RR (m x m) from the ancestors, then mirror it
        Z = Zbuf[:m * m].reshape(m, m)
        q = w
        while q < r:
            t = snode[rind[rs + q]]
            ft = sstart[t]
            wt = sstart[t + 1] - ft
            qe = _run_end(rind, rs, r, q, ft + wt)
            _relpos(rind, rs, r, q, rptr[t], rptr[t + 1], rel)
            T = vals[lptr[t]:lptr[t + 1]].reshape(rptr[t + 1] - rptr[t], wt)
            for q2 in range(q, r):
                row = rel[q2]
                for qc in range(q, min(qe, q2 + 1)):
                    Z[q2 - w, qc - w] = T[row, rind[rs + qc] - ft]
            q = qe
        for i in range(m):
            for j in range(i):
                Z[j, i] = Z[i, j]
        # Y = Z_RR Lhat (stored transposed) ; Z_Rs = -Y ; Z_ss = D^-1 + Lhat^T Y
        YT = YTbuf[:m * w].reshape(w, m)
        for i in range(m):
            for j in range(w):
                x = 0.0
                for k in range(m):
                    x += LhT[j, k] * Z[i, k]
                YT[j, i] = x
        for i in range(w):
            for j in range(i + 1):
                x = 0.0
                for k in range(max(i, j), w):         # D^-1 = L_ss^-T L_ss^-1
                    x += LiT[i, k] * LiT[j, k]
                for k in range(m):
                    x += LhT[i, k] * YT[j, k]
                B[i, j] = x
                B[j, i] = x
        for i in range(m):
            for j in range(w):
                B[w + i, j] = -YT[j, i]
    return 0


@njit(cache=True)
def _extract(indptr, indices, perm, iperm, sstart, snode, rptr, rind, lptr, vals):
    """Z at the pattern of A, aligned with A's CSC data."""
    out = np.empty(indices.size)
    n = perm.size
    pos = np.empty(n, np.int64)
    for s in range(sstart.size - 1):
        f, l = sstart[s], sstart[s + 1]
        w = l - f
        for q in range(rptr[s], rptr[s + 1]):
            pos[rind[q]] = q - rptr[s]
        for j in range(f, l):
            oj = perm[j]
            for p in range(indptr[oj], indptr[oj + 1]):
                a = iperm[indices[p]]
                if a >= j:
                    out[p] = vals[lptr[s] + pos[a] * w + (j - f)]
                else:
                    t = snode[a]
                    wt = sstart[t + 1] - sstart[t]
                    qq = _find(rind, rptr[t], rptr[t + 1], j)
                    out[p] = vals[lptr[t] + qq * wt + (a - sstart[t])]
    return out


@njit(cache=True)
def _asymmetry(indptr, indices, data):
    """Largest |A_ij - A_ji| of a CSC matrix with sorted indices, or -1.0 if the pattern is not
    symmetric (one pass: the mirror of column j's entry i is the next unvisited one of column i)."""
    n = indptr.size - 1
    cursor = indptr[:-1].copy()
    worst = 0.0
    for j in range(n):
        for p in range(indptr[j], indptr[j + 1]):
            i = indices[p]
            c = cursor[i]
            if c >= indptr[i + 1] or indices[c] != j:
                return -1.0
            cursor[i] = c + 1
            worst = max(worst, abs(data[p] - data[c]))
    return worst


@njit(cache=True)
def _unit_factor_csc(sstart, rptr, rind, lptr, vals):
    """The supernodal Cholesky factor as ``d`` and the strictly lower unit factor in CSC."""
    ns = sstart.size - 1
    n = sstart[ns]
    d = np.empty(n)
    indptr = np.zeros(n + 1, np.int64)
    for s in range(ns):
        r = rptr[s + 1] - rptr[s]
        for j in range(sstart[s], sstart[s + 1]):
            indptr[j + 1] = indptr[j] + r - (j - sstart[s]) - 1
    indices = np.empty(indptr[n], np.int64)
    data = np.empty(indptr[n])
    for s in range(ns):
        f = sstart[s]
        w = sstart[s + 1] - f
        r = rptr[s + 1] - rptr[s]
        base = lptr[s]
        for j in range(f, f + w):
            c = j - f
            piv = vals[base + c * w + c]
            d[j] = piv * piv
            p = indptr[j]
            for q in range(c + 1, r):
                indices[p] = rind[rptr[s] + q]
                data[p] = vals[base + q * w + c] / piv
                p += 1
    return indptr, indices, data, d
