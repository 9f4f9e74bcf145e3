"""Compiled per-step linear algebra of the augmented EKF (ident.ekf), with numba.

The filter's model code (the generated linearisation and RK4 of sim.mmg) stays Python; what
is compiled here is the rest of a step, which in numpy is some thirty calls on small arrays
whose call overhead, not arithmetic, dominates (35 states, 4 measurements).  Same equations,
same names, signatures and order as the numpy path (ident/ekf_numpy.py), both called by
``ident.ekf.TrialFilter`` (ident/ekf.py, whose module docstring derives the equations);
tests/test_ident_ekf_kernel.py checks the two agree to 1e-10 and the benchmark
(bench/bench_ident.py) times both.

Three functions, each one call from the filter's loop:

``transition``  the top block row [F | G] of Phi over one sub-step (seed eq. 16, second
                order), composed with the previous sub-steps of the interval;
``predict``     P(k+1|k) = Phi P Phi^T + Q block-wise (seed eq. 15);
``update``      K = P C^T (C P C^T + R)^-1, x += K y, Joseph-form P (seed eq. 15), the
                normalised innovation squared, and theta = theta0 + scale z (eq. 18).

numba is an optional dependency of the package's default install (pyproject): where it cannot
be imported, ``AVAILABLE`` is False and the filter runs its numpy path (FilterSettings.kernel
"auto").  Compiled functions are cached on disk (numba's ``cache=True``: next to this file, or
in the user's cache directory where that is read-only), so only the first run on a machine
compiles (about ten seconds).
"""
from __future__ import annotations

import numpy as np

try:  # pragma: no cover - exercised by which environment runs the tests
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover
    numba = None
    AVAILABLE = False


def _jit(fn):
    if not AVAILABLE:
        return fn
    return numba.njit(cache=True, nogil=True, fastmath=False)(fn)


@_jit
def transition(Ftot, Atop, Fsub, A, phi, WsM, free, hs, h2, first):
    """[F | G] (nd x n) of one sub-step of length hs, into Ftot (first sub-step) or composed
    with Ftot (later sub-steps: [F2 F1, F2 G1 + G2]).

    A: d f / d s, flat (nd*nd, row-major); phi: the regressor (all terms); WsM (3, nf):
    W[e, k_j] scale_j / M_e; free: indices of the free terms in phi.
    Continuous [A | B] (eq. 11/16) with B[e, j] = WsM[e, j] phi[free[j]] (rows psi, x, y of
    B are 0); then [F | G] = [I 0] + (hs I + hs^2/2 A) [A | B]."""
    nd = Ftot.shape[0]
    n = Ftot.shape[1]
    nf = n - nd
    if (Atop.shape[0] != nd or Atop.shape[1] != n or Fsub.shape[0] != nd or Fsub.shape[1] != n
            or A.shape[0] != nd * nd or WsM.shape[0] != 3 or WsM.shape[1] != nf or free.shape[0] != nf):
        raise ValueError("ekf_kernel.transition: work array shapes do not match Ftot")
    for i in range(nd):
        for j in range(nd):
            Atop[i, j] = A[i * nd + j]
    for e in range(nd):
        for j in range(nf):
            Atop[e, nd + j] = WsM[e, j] * phi[free[j]] if e < 3 else 0.0
    # Fsub = E + Hd @ Atop, Hd = hs I + h2 A (row-wise axpy loops: contiguous inner loops)
    for i in range(nd):
        for j in range(n):
            Fsub[i, j] = hs * Atop[i, j]
        for q in range(nd):
            a = h2 * Atop[i, q]
            for j in range(n):
                Fsub[i, j] += a * Atop[q, j]
        Fsub[i, i] += 1.0
    if first:
        for i in range(nd):
            for j in range(n):
                Ftot[i, j] = Fsub[i, j]
        return
    # compose: F = F2 F1, G = F2 G1 + G2 (Atop as scratch: it is rebuilt next sub-step)
    for i in range(nd):
        for j in range(nd):
            Atop[i, j] = 0.0
        for j in range(nd, n):
            Atop[i, j] = Fsub[i, j]
        for q in range(nd):
            a = Fsub[i, q]
            for j in range(n):
                Atop[i, j] += a * Ftot[q, j]
    for i in range(nd):
        for j in range(n):
            Ftot[i, j] = Atop[i, j]


@_jit
def predict(P, Ftot, Mbuf, qh, qzh):
    """P(k+1|k) = Phi P Phi^T + Q for Phi = [[F, G], [0, I]] (eq. 15), block-wise:
    M = [F G] P;  Pss = M [F G]^T + Qss;  Psz = M[:, nd:];  Pzz += Qzz.
    qh: process noise variance of each dynamic state over the interval; qzh: of each z."""
    nd = Ftot.shape[0]
    n = P.shape[0]
    if P.shape[1] != n or Ftot.shape[1] != n or Mbuf.shape[0] != nd or Mbuf.shape[1] != n or qh.shape[0] != nd:
        raise ValueError("ekf_kernel.predict: work array shapes do not match P")
    for i in range(nd):
        for j in range(n):
            Mbuf[i, j] = 0.0
        for q in range(n):
            a = Ftot[i, q]
            for j in range(n):
                Mbuf[i, j] += a * P[q, j]
    for i in range(nd):
        for j in range(nd):
            acc = 0.0
            for q in range(n):
                acc += Mbuf[i, q] * Ftot[j, q]
            P[i, j] = acc
        P[i, i] += qh[i]
    for i in range(nd):                 # Pss exactly symmetric
        for j in range(i + 1, nd):
            a = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = a
            P[j, i] = a
    for i in range(nd):
        for j in range(nd, n):
            P[i, j] = Mbuf[i, j]
            P[j, i] = Mbuf[i, j]
    if qzh != 0.0:
        for j in range(nd, n):
            P[j, j] += qzh


@_jit
def wrap(a):
    """Angle wrapped to (-pi, pi] (ident.ekf.wrap)."""
    a = np.fmod(a + np.pi, 2.0 * np.pi)
    if a <= 0.0:
        a += 2.0 * np.pi
    return a - np.pi


@_jit
def update(P, x, yk, ipsi, idx, rdiag, PCt, S, KT, UT, dx, z, thv, theta0, scale, free, csum, ccount):
    """Measurement update (eq. 15) of one sample yk (m,) for C selecting the states ``idx``;
    R = diag(rdiag).

    Only the channels with a sample take part (a NaN in yk is a channel not measured at that
    time: C and R shrink to the rest; with none, nothing changes).
    x: the dynamic state (predicted in, updated out); the innovation y = yk - C x, its
    heading component (channel ipsi, if >= 0) wrapped to (-pi, pi];

    S = C P C^T + R = L L^T (Cholesky; returns (nan, 1, mk) if S is not positive definite);
    K = P C^T S^-1; dx = K y; Joseph form (I - K C) P (I - K C)^T + K R K^T = P + K U^T + U K^T
    with U = K S / 2 - P C^T (exactly symmetric by construction);
    x[:nd] += dx[:nd]; z += dx[nd:]; theta[free] = theta0[free] + scale z (eq. 18).
    KT, UT: (m, n) work arrays, K and U transposed (contiguous rows for the rank-2m update).
    csum, ccount (m,): each channel's y_a^2 / S_aa and count are added (innovation levels).
    Returns (NIS = y^T S^-1 y, 0, mk) with mk the number of channels used (NIS 0 when mk = 0)."""
    n = P.shape[0]
    m = idx.shape[0]
    nf = z.shape[0]
    nd = n - nf
    if (PCt.shape[0] != n or PCt.shape[1] != m or S.shape[0] != m or KT.shape[0] != m or KT.shape[1] != n
            or UT.shape[0] != m or UT.shape[1] != n or dx.shape[0] != n or x.shape[0] < nd
            or yk.shape[0] != m or rdiag.shape[0] != m or free.shape[0] != nf or csum.shape[0] != m
            or ccount.shape[0] != m):
        raise ValueError("ekf_kernel.update: work array shapes do not match P and the measurement")
    sel = np.empty(m, dtype=np.int64)       # the channels measured at k
    mk = 0
    for a in range(m):
        if np.isfinite(yk[a]):
            sel[mk] = a
            mk += 1
    for i in range(n):
        dx[i] = 0.0
    if mk == 0:
        return 0.0, 0, 0
    y = np.empty(mk)
    for a in range(mk):
        y[a] = yk[sel[a]] - x[idx[sel[a]]]
        if sel[a] == ipsi:
            y[a] = wrap(y[a])
    for i in range(n):
        for a in range(mk):
            PCt[i, a] = P[i, idx[sel[a]]]
    for a in range(mk):
        for b in range(mk):
            S[a, b] = PCt[idx[sel[a]], b]
        S[a, a] += rdiag[sel[a]]
        if S[a, a] > 0.0:
            csum[sel[a]] += y[a] * y[a] / S[a, a]
            ccount[sel[a]] += 1
    # Cholesky S = L L^T (lower triangle)
    L = np.zeros((mk, mk))
    for a in range(mk):
        for b in range(a + 1):
            acc = S[a, b]
            for q in range(b):
                acc -= L[a, q] * L[b, q]
            if a == b:
                if not acc > 0.0:
                    return np.nan, 1, mk
                L[a, a] = np.sqrt(acc)
            else:
                L[a, b] = acc / L[b, b]
    # K^T = S^-1 (P C^T)^T: forward then back substitution, for all states at once
    for a in range(mk):
        for i in range(n):
            KT[a, i] = PCt[i, a]
        for q in range(a):
            c = L[a, q]
            for i in range(n):
                KT[a, i] -= c * KT[q, i]
        c = 1.0 / L[a, a]
        for i in range(n):
            KT[a, i] *= c
    for a in range(mk - 1, -1, -1):
        for q in range(a + 1, mk):
            c = L[q, a]
            for i in range(n):
                KT[a, i] -= c * KT[q, i]
        c = 1.0 / L[a, a]
        for i in range(n):
            KT[a, i] *= c
    # NIS = y^T S^-1 y = |L^-1 y|^2
    nis = 0.0
    w = np.empty(mk)
    for a in range(mk):
        acc = y[a]
        for q in range(a):
            acc -= L[a, q] * w[q]
        w[a] = acc / L[a, a]
        nis += w[a] * w[a]
    for a in range(mk):
        c = y[a]
        for i in range(n):
            dx[i] += KT[a, i] * c
    # U = K S / 2 - P C^T  (as U^T = S K^T / 2 - (P C^T)^T, S symmetric)
    for a in range(mk):
        for i in range(n):
            UT[a, i] = -PCt[i, a]
        for b in range(mk):
            c = 0.5 * S[a, b]
            for i in range(n):
                UT[a, i] += c * KT[b, i]
    # P += K U^T + U K^T: entry (j, i) adds the same two products as (i, j) in the other
    # order, and a + b == b + a exactly, so P stays exactly symmetric
    for i in range(n):
        for a in range(mk):
            ka = KT[a, i]
            ua = UT[a, i]
            for j in range(n):
                P[i, j] += ka * UT[a, j] + ua * KT[a, j]
    for i in range(nd):
        x[i] += dx[i]
    for j in range(nf):
        z[j] += dx[nd + j]
        thv[free[j]] = theta0[free[j]] + scale[j] * z[j]
    return nis, 0, mk


@_jit
def tangent_rk4(A, B, h, last, dY):
    """Forward sensitivities of an RK4 re-simulation (ident.identifiability.forward_sensitivities):
    A (4, S, 6, 6), B (4, S, 6, nf): the Jacobians d f / d x and d f / d theta at the four stage
    points of each of S sub-steps of lengths h (S,); last (S,): the output row a sub-step ends
    (-1: none).  From Sx = [0 | I] (6 x (nf + 6): coefficients, then the initial state), per
    sub-step the tangent of RK4 (B extended by zeros on the initial-state columns):

        dk1 = A1 Sx + B1,  dk2 = A2 (Sx + h/2 dk1) + B2,  dk3 = A3 (Sx + h/2 dk2) + B3,
        dk4 = A4 (Sx + h dk3) + B4,  Sx <- Sx + h/6 (dk1 + 2 dk2 + 2 dk3 + dk4),

    stored in dY[last[s]] (dY (K, 6, nf + 6); dY[0] = [0 | I])."""
    S = h.shape[0]
    nf = B.shape[3]
    nc = nf + 6
    if (A.shape[0] != 4 or A.shape[1] != S or B.shape[1] != S or last.shape[0] != S or dY.shape[1] != 6
            or dY.shape[2] != nc):
        raise ValueError("ekf_kernel.tangent_rk4: array shapes do not match")
    Sx = np.zeros((6, nc))
    for i in range(6):
        Sx[i, nf + i] = 1.0
    for i in range(6):
        for j in range(nc):
            dY[0, i, j] = Sx[i, j]
    K = np.empty((4, 6, nc))
    Xs = np.empty((6, nc))
    for s in range(S):
        hs = h[s]
        for q in range(4):
            if q == 0:
                for i in range(6):
                    for j in range(nc):
                        Xs[i, j] = Sx[i, j]
            else:
                a = hs if q == 3 else 0.5 * hs
                for i in range(6):
                    for j in range(nc):
                        Xs[i, j] = Sx[i, j] + a * K[q - 1, i, j]
            for i in range(6):
                for j in range(nc):
                    acc = B[q, s, i, j] if j < nf else 0.0
                    for m in range(6):
                        acc += A[q, s, i, m] * Xs[m, j]
                    K[q, i, j] = acc
        h6 = hs / 6.0
        for i in range(6):
            for j in range(nc):
                Sx[i, j] += h6 * (K[0, i, j] + 2.0 * K[1, i, j] + 2.0 * K[2, i, j] + K[3, i, j])
        k = last[s]
        if k >= 0:
            for i in range(6):
                for j in range(nc):
                    dY[k, i, j] = Sx[i, j]


def warm() -> bool:
    """Compile (or load from the cache) the three functions on tiny arrays; True if compiled
    code is available.  ``python -m ident.ekf_kernel`` runs it (the Dockerfile does, so the
    image ships the cache)."""
    if not AVAILABLE:
        return False
    nd, nf, m = 4, 2, 4
    n = nd + nf
    Ftot, Atop, Fsub, Mbuf = (np.zeros((nd, n)) for _ in range(4))
    transition(Ftot, Atop, Fsub, np.zeros(nd * nd), np.zeros(3), np.zeros((3, nf)), np.arange(nf), 0.1, 0.005, True)
    P = np.eye(n)
    predict(P, Ftot, Mbuf, np.zeros(nd), 0.0)
    update(P, np.zeros(6), np.zeros(m), 3, np.arange(m), np.ones(m), np.empty((n, m)), np.empty((m, m)),
           np.empty((m, n)), np.empty((m, n)), np.empty(n), np.zeros(nf), np.zeros(3), np.zeros(3), np.ones(nf),
           np.arange(nf), np.zeros(m), np.zeros(m, dtype=np.int64))
    tangent_rk4(np.zeros((4, 1, 6, 6)), np.zeros((4, 1, 6, nf)), np.full(1, 0.1), np.ones(1, dtype=np.int64),
                np.zeros((2, 6, nf + 6)))
    return True


if __name__ == "__main__":
    print("ident.ekf_kernel:", "compiled" if warm() else "numba not installed: the numpy path runs")
