"""The numpy path of one step of the augmented EKF (ident.ekf): ``transition``, ``predict`` and
``update``, with the signatures, names and equations of the compiled ones (ident.ekf_kernel),
so that ident.ekf.TrialFilter calls one or the other module the same way.  ident/ekf.py's module
docstring derives the equations; tests/test_ident_ekf_kernel.py checks the two paths agree.
"""
from __future__ import annotations

import math

import numpy as np

from .ekf import wrap


def transition(Ftot, Atop, Fsub, A, phi, WsM, free, hs, h2, first):
    """[F | G] (nd x n) of one sub-step of length hs into Ftot (first) or composed with it.

    [A | B] continuous (eq. 11/16): A = d f / d s, B[e, j] = WsM[e, j] phi[free[j]] (rows psi,
    x, y of B stay 0); [F | G] = [I 0] + (hs I + hs^2/2 A) [A | B] (eq. 16, second order);
    later sub-steps compose: [F2 F1, F2 G1 + G2]."""
    nd = Ftot.shape[0]
    Atop[:, :nd].flat[:] = A                                   # A = d f / d s
    Atop[:3, nd:] = WsM * np.take(phi, free)                   # B = d f / d z
    Hd = Atop[:, :nd] * h2 + hs * np.eye(nd)                   # hs I + hs^2/2 A
    E = np.eye(nd, Ftot.shape[1])                              # [I 0]
    if first:
        np.dot(Hd, Atop, out=Ftot)                             # [F | G] = [I 0] + Hd [A | B]
        Ftot += E
        return
    np.matmul(Hd, Atop, out=Fsub)                              # this sub-step's [F2 | G2]
    Fsub += E
    M = Fsub[:, :nd] @ Ftot                                    # [F2 F1, F2 G1]
    M[:, nd:] += Fsub[:, nd:]                                  # + [0, G2]
    Ftot[...] = M


def predict(P, Ftot, Mbuf, qh, qzh):
    """P(k+1|k) = Phi P Phi^T + Q for Phi = [[F, G], [0, I]] (eq. 15), block-wise:
    M = [F G] P;  Pss = M [F G]^T + Qss;  Psz = M[:, nd:];  Pzz += Qzz."""
    nd, n = Ftot.shape
    np.dot(Ftot, P, out=Mbuf)                                  # M = [F G] P
    Pss = np.dot(Mbuf, Ftot.T)                                 # Pss = M [F G]^T
    Pss += np.diag(qh)                                         #       + Qss
    P[:nd, :nd] = Pss
    P[:nd, nd:] = Mbuf[:, nd:]                                 # Psz = M[:, nd:]
    P[nd:, :nd] = Mbuf[:, nd:].T
    if qzh:
        P.flat[np.arange(nd, n) * (n + 1)] += qzh              # Pzz += Qzz


def predict_dense(P, Ftot, qh, qzh):
    """The same prediction as one dense product P = Phi P Phi^T + Q (FilterSettings.covariance
    "dense": the check of the block-wise one)."""
    nd, n = Ftot.shape
    Phi = np.eye(n)
    Phi[:nd, :] = Ftot
    Qd = np.zeros((n, n))
    Qd[:nd, :nd].flat[::nd + 1] = qh
    Qd.flat[np.arange(nd, n) * (n + 1)] = qzh
    P[...] = Phi @ P @ Phi.T + Qd


def update(P, x, yk, ipsi, idx, rdiag, PCt, S, KT, UT, dx, z, thv, theta0, scale, free, csum, ccount):
    """Measurement update (eq. 15) of one sample yk (m,) of the channels C selects (states
    ``idx``), NaN where a channel has no sample; R = diag(rdiag).  x: the dynamic state (a list,
    predicted in, updated out); z and thv (theta) updated in place.  Returns (NIS, info, mk):
    info 1 when C P C^T + R is not positive definite, mk the number of channels used.

    y = yk - C x (heading wrapped);  S = C P C^T + R = L L^T;  K^T = S^-1 (P C^T)^T;
    x += K y;  P += K U^T + U K^T with U = K S / 2 - P C^T (Joseph form);
    NIS = y^T S^-1 y = sum_a y_a (y - C K y)_a / R_aa  (C K = I - R S^-1, R diagonal);
    theta[free] = theta0[free] + scale z (eq. 18)."""
    from scipy.linalg.lapack import dpotrf, dpotrs
    yl = yk.tolist() if isinstance(yk, np.ndarray) else list(yk)
    if not all(math.isfinite(v) for v in yl):                  # some channels not measured now
        e, mk = update_subset(P, x, z, np.asarray(yl), idx, rdiag, ipsi, csum, ccount)
        info = 1 if math.isnan(e) else 0
    else:
        m = len(yl)
        idl = idx.tolist()
        rd = rdiag.tolist()
        nd = P.shape[0] - len(z)
        y = [yl[i] - x[idl[i]] for i in range(m)]              # innovation y = yk - C x
        if ipsi >= 0:
            y[ipsi] = wrap(y[ipsi])
        P.take(idx, axis=1, out=PCt)                           # P C^T (C selects the channels)
        PCt.take(idx, axis=0, out=S)                           # C P C^T
        S += np.diag(rd)                                       #   + R
        for i in range(m):                                     # innovation levels, y_a^2 / S_aa
            csum[i] += y[i] * y[i] / S[i, i]
            ccount[i] += 1
        L, info = dpotrf(S, lower=1)                           # S = L L^T
        if info != 0:
            return math.nan, 1, m
        Kt, _ = dpotrs(L, PCt.T, lower=1)                      # K^T = S^-1 (P C^T)^T
        K = Kt.T
        np.dot(K, np.array(y), out=dx)                         # dx = K y
        U = np.dot(K, S)                                       # U = K S / 2 - P C^T
        U *= 0.5
        U -= PCt
        V = np.dot(K, U.T)                                     # P += K U^T + U K^T
        P += V
        P += V.T
        dxl = dx.tolist()
        for i in range(nd):
            x[i] += dxl[i]
        z += dx[nd:]
        e = 0.0                                                # NIS = y^T S^-1 y
        for i in range(m):
            e += y[i] * (y[i] - dxl[idl[i]]) / rd[i]
        mk = m
    if not info:
        thv[free] = theta0[free] + scale * z                  # theta = theta0 + scale z
    return e, info, mk


def update_subset(P, s, z, zk, idx, rdiag, ipsi, csum=None, ccount=None) -> tuple[float, int]:
    """Measurement update (eq. 15) with only the channels measured at this sample (zk finite):
    the same equations as ``update`` on the rows of C and R that remain.  Updates P (Joseph
    form), the dynamic state list s and z in place; returns (NIS, number of channels used);
    with no channel, nothing changes and NIS is 0; NIS is NaN (and nothing changes) when
    C P C^T + R is not positive definite."""
    from scipy.linalg.lapack import dpotrf, dpotrs
    sel = np.nonzero(np.isfinite(zk))[0]
    if sel.size == 0:
        return 0.0, 0
    nd = P.shape[0] - len(z)
    ii = np.asarray(idx)[sel]
    y = np.asarray(zk, dtype=float)[sel] - np.asarray(s, dtype=float)[ii]
    if ipsi >= 0 and ipsi in sel:
        j = int(np.nonzero(sel == ipsi)[0][0])
        y[j] = wrap(y[j])
    Rk = np.diag(np.asarray(rdiag, dtype=float)[sel])
    PCt = P[:, ii]                                   # P C^T
    S = PCt[ii, :] + Rk                              # C P C^T + R
    if csum is not None:                             # innovation levels, y_a^2 / S_aa per channel
        csum[sel] += y * y / np.diag(S)
        ccount[sel] += 1
    L, info = dpotrf(S, lower=1)
    if info != 0:
        return math.nan, int(sel.size)
    Kt, _ = dpotrs(L, PCt.T, lower=1)                # K^T = S^-1 (P C^T)^T
    K = Kt.T
    dx = K @ y
    U = 0.5 * K @ S - PCt                            # Joseph form: P + K U^T + U K^T
    V = K @ U.T
    P += V
    P += V.T
    for i in range(nd):
        s[i] += float(dx[i])
    z += dx[nd:]
    w = np.linalg.solve(S, y)
    return float(y @ w), int(sel.size)
