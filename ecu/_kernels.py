"""Compiled numerics of the 20 ms step (numba): the fast twin of linearize.py, rhlqt.py,
kalman.py and operating_point.py.

The readable reference is those modules (numpy and scipy on whole matrices).  Here the same
equations are written as loops over the entries of the 4x4 matrices, compiled once, and
run without any Python call, numpy dispatch or allocation inside the step: the caller owns
every array (``Workspace``) and passes it in.  What differs from the
reference is only the order of the floating-point operations (BLAS/LAPACK against plain
loops, scipy's matrix exponential against the Pade approximant below), so the two agree to
round-off; ``tests/core/test_kernels.py`` checks it at every step of the paper run.

    expm_into            scaling and squaring with the [13/13] Pade approximant
                         (Higham 2005, as scipy.linalg.expm before its order selection)
    zoh_into             Ad and Gamma from expm([[A, I], [0, 0]] Ts) (linearize.zero_order_hold),
                         the same approximant on the 4x4 blocks of the augmented matrix
    riccati_first_gain   N backward Riccati steps, single input (rhlqt.first_move, dr = 0)
    kalman_measurement   Cholesky gain + Joseph form (kalman.measurement_update)
    kalman_time          prediction about the operating point (kalman.time_update)
    control_numerics     one step from the operating point to the next prior (controller.py)
    ecu_period           the whole step: friction, RLS, mass and slope estimates, the switch,
                         control_numerics (for the offline loop, apps/closed_loop_kernel.py)
"""

from __future__ import annotations

import math
import time

import numpy as np

from antishuffle.physics import VehicleParams
from antishuffle.physics import _kernels as phys
from antishuffle.physics._kernels import AVAILABLE, jit

N_STATES = 4
N_MEASURED = 3

# Status codes of control_numerics
OK, NON_FINITE, NOT_POSITIVE_DEFINITE = 0, 1, 2

_PADE13 = np.array([64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
                    129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
                    40840800.0, 960960.0, 16380.0, 182.0, 1.0])
_THETA13 = 5.371920351148152   # largest 1-norm for which [13/13] Pade is accurate to unit round-off


# -- small dense linear algebra ---------------------------------------------------------------
@jit
def _matmul(a, b, out):
    n, m, p = a.shape[0], a.shape[1], b.shape[1]
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for k in range(m):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@jit
def _matmul_states(a, b, out):
    """_matmul of two N_STATES x N_STATES matrices: constant trip counts, which numba unrolls
    (the same operations in the same order)."""
    n = N_STATES
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@jit
def _lu_solve_inplace(a, b):
    """Solve a x = b for a square ``a`` (overwritten by its LU factors, partial pivoting);
    ``b`` (n x m) becomes x.  Returns False if a pivot is zero or not finite."""
    n = a.shape[0]
    m = b.shape[1]
    for col in range(n):
        piv = col
        big = abs(a[col, col])
        for row in range(col + 1, n):
            if abs(a[row, col]) > big:
                big = abs(a[row, col])
                piv = row
        if not (big > 0.0) or not math.isfinite(big):
            return False
        if piv != col:
            for j in range(n):
                a[col, j], a[piv, j] = a[piv, j], a[col, j]
            for j in range(m):
                b[col, j], b[piv, j] = b[piv, j], b[col, j]
        inv = 1.0 / a[col, col]
        for row in range(col + 1, n):
            f = a[row, col] * inv
            if f != 0.0:
                for j in range(col + 1, n):
                    a[row, j] -= f * a[col, j]
                for j in range(m):
                    b[row, j] -= f * b[col, j]
    for col in range(n - 1, -1, -1):
        inv = 1.0 / a[col, col]
        for j in range(m):
            acc = b[col, j]
            for k in range(col + 1, n):
                acc -= a[col, k] * b[k, j]
            b[col, j] = acc * inv
    return True


@jit
def expm_into(a, out, work):
    """out = expm(a).  ``work`` holds at least 6 matrices of a's shape.  Returns False when
    ``a`` is not finite (the reference raises or returns nan there)."""
    n = a.shape[0]
    norm = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            col += abs(a[i, j])
        norm = max(norm, col)
    if not math.isfinite(norm):
        return False
    s = 0
    if norm > _THETA13:
        s = max(0, int(math.ceil(math.log2(norm / _THETA13))))
    scale = 0.5 ** s
    b = _PADE13
    x, a2, a4, a6, u, v = work[0], work[1], work[2], work[3], work[4], work[5]
    for i in range(n):
        for j in range(n):
            x[i, j] = a[i, j] * scale
    _matmul(x, x, a2)
    _matmul(a2, a2, a4)
    _matmul(a4, a2, a6)
    # U = X [A6 (b13 A6 + b11 A4 + b9 A2) + b7 A6 + b5 A4 + b3 A2 + b1 I]
    # V =    A6 (b12 A6 + b10 A4 + b8 A2) + b6 A6 + b4 A4 + b2 A2 + b0 I
    for i in range(n):
        for j in range(n):
            u[i, j] = b[13] * a6[i, j] + b[11] * a4[i, j] + b[9] * a2[i, j]
            v[i, j] = b[12] * a6[i, j] + b[10] * a4[i, j] + b[8] * a2[i, j]
    _matmul(a6, u, out)
    for i in range(n):
        for j in range(n):
            u[i, j] = out[i, j] + b[7] * a6[i, j] + b[5] * a4[i, j] + b[3] * a2[i, j]
        u[i, i] += b[1]
    _matmul(a6, v, out)
    for i in range(n):
        for j in range(n):
            v[i, j] = out[i, j] + b[6] * a6[i, j] + b[4] * a4[i, j] + b[2] * a2[i, j]
        v[i, i] += b[0]
    _matmul(x, u, a2)            # a2 := U
    # (V - U) R = (V + U)
    for i in range(n):
        for j in range(n):
            a4[i, j] = v[i, j] - a2[i, j]
            out[i, j] = v[i, j] + a2[i, j]
    if not _lu_solve_inplace(a4, out):
        return False
    for _ in range(s):
        _matmul(out, out, a6)
        for i in range(n):
            for j in range(n):
                out[i, j] = a6[i, j]
    return True


@jit
def zoh_into(a, dt, ad, gamma, work):
    """Ad = expm(A Ts), Gamma = int_0^Ts expm(A t) dt (linearize.zero_order_hold), from the
    exponential of X = [[A Ts, I Ts], [0, 0]] computed on its 4x4 blocks.

    Every power of X is [[M^k, nu M^(k-1)], [0, 0]] (M = A Ts, nu = Ts, both scaled by 2^-s),
    so the [13/13] Pade approximant of expm_into stays block upper triangular with a
    multiple of I in the corner: U = [[Um, Un], [0, 0]], V = [[Vm, Vn], [0, b0 I]], and
    (V - U) R = V + U gives R = [[P^-1 (Vm + Um), P^-1 2 Un], [0, I]] with P = Vm - Um;
    a squaring is [[E, F], [0, I]]^2 = [[E^2, E F + F], [0, I]].  The same approximant and
    scaling (the 1-norm of X) as the 8x8 computation at a quarter of its work.  ``work``:
    16 slots of at least n x 2n.  Returns False when A is not finite.  n is the constant
    N_STATES (see riccati_first_gain)."""
    n = N_STATES
    norm = dt    # the identity block's columns
    for j in range(n):
        col = 0.0
        for i in range(n):
            col += abs(a[i, j] * dt)
        norm = max(norm, col)
    if not math.isfinite(norm):
        return False
    s = 0
    if norm > _THETA13:
        s = max(0, int(math.ceil(math.log2(norm / _THETA13))))
    scale = 0.5 ** s
    nu = dt * scale
    b = _PADE13
    m1, m2, m3, m4, m5, m6 = (work[0, :, :n], work[1, :, :n], work[2, :, :n], work[3, :, :n],
                              work[4, :, :n], work[5, :, :n])
    t1m, t1n, t2m, t2n = work[6, :, :n], work[7, :, :n], work[8, :, :n], work[9, :, :n]
    um, un, vm, vn = work[10, :, :n], work[11, :, :n], work[12, :, :n], work[13, :, :n]
    rhs, lhs = work[14, :, :2 * n], work[15, :, :n]
    for i in range(n):
        for j in range(n):
            m1[i, j] = a[i, j] * dt * scale
    _matmul_states(m1, m1, m2)
    _matmul_states(m2, m1, m3)
    _matmul_states(m2, m2, m4)
    _matmul_states(m4, m1, m5)
    _matmul_states(m4, m2, m6)
    # blocks of X^2 = (M^2, nu M), X^4 = (M^4, nu M^3), X^6 = (M^6, nu M^5)
    for i in range(n):
        for j in range(n):
            t1m[i, j] = b[13] * m6[i, j] + b[11] * m4[i, j] + b[9] * m2[i, j]
            t1n[i, j] = nu * (b[13] * m5[i, j] + b[11] * m3[i, j] + b[9] * m1[i, j])
            t2m[i, j] = b[12] * m6[i, j] + b[10] * m4[i, j] + b[8] * m2[i, j]
            t2n[i, j] = nu * (b[12] * m5[i, j] + b[10] * m3[i, j] + b[8] * m1[i, j])
    # X^6 T = (M^6 Tm, M^6 Tn), then + b7 X^6 + b5 X^4 + b3 X^2 + b1 I  (V: b6, b4, b2, b0)
    _matmul_states(m6, t1m, um)
    _matmul_states(m6, t1n, un)
    _matmul_states(m6, t2m, vm)
    _matmul_states(m6, t2n, vn)
    for i in range(n):
        for j in range(n):
            um[i, j] += b[7] * m6[i, j] + b[5] * m4[i, j] + b[3] * m2[i, j]
            un[i, j] += nu * (b[7] * m5[i, j] + b[5] * m3[i, j] + b[3] * m1[i, j])
            vm[i, j] += b[6] * m6[i, j] + b[4] * m4[i, j] + b[2] * m2[i, j]
            vn[i, j] += nu * (b[6] * m5[i, j] + b[4] * m3[i, j] + b[2] * m1[i, j])
        um[i, i] += b[1]
        vm[i, i] += b[0]
    # U = X W = (M Wm, M Wn + nu b1 I), into t1m, t1n
    _matmul_states(m1, um, t1m)
    _matmul_states(m1, un, t1n)
    for i in range(n):
        t1n[i, i] += nu * b[1]
    for i in range(n):
        for j in range(n):
            lhs[i, j] = vm[i, j] - t1m[i, j]
            rhs[i, j] = vm[i, j] + t1m[i, j]
            rhs[i, n + j] = 2.0 * t1n[i, j]
    if not _lu_solve_inplace(lhs, rhs):
        return False
    for i in range(n):
        for j in range(n):
            ad[i, j] = rhs[i, j]
            gamma[i, j] = rhs[i, n + j]
    for _ in range(s):
        _matmul_states(ad, ad, m2)
        _matmul_states(ad, gamma, m3)
        for i in range(n):
            for j in range(n):
                ad[i, j] = m2[i, j]
                gamma[i, j] = m3[i, j] + gamma[i, j]
    return True


@jit
def riccati_first_gain(a, b, ctqc, ctfc, r, n_steps, gain, k, kn, closed):
    """First feedback gain L_FB_0 of the N-step problem with dr = 0 (rhlqt.first_move for
    one input): from K_N = C'FC backwards,
        s = R + b'K b,  L = b'K A / s,  K <- A'K (A - b L) + C'QC,  K <- (K + K') / 2.
    ``gain`` (n) receives L; ``k`` the cost to go K_0.  n is the constant N_STATES: numba
    unrolls the loops over it (a quarter of the step's time at N = 25; the same
    operations in the same order as with a run-time n)."""
    n = N_STATES
    for i in range(n):
        for j in range(n):
            k[i, j] = ctfc[i, j]
    for _ in range(n_steps):
        # btk = b' K
        s = r
        for j in range(n):
            acc = 0.0
            for i in range(n):
                acc += b[i] * k[i, j]
            kn[0, j] = acc
        for i in range(n):
            s += kn[0, i] * b[i]
        for j in range(n):
            acc = 0.0
            for i in range(n):
                acc += kn[0, i] * a[i, j]
            gain[j] = acc / s
        for i in range(n):
            for j in range(n):
                closed[i, j] = a[i, j] - b[i] * gain[j]
        # kn = A' K, then K = kn closed + C'QC
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for m in range(n):
                    acc += a[m, i] * k[m, j]
                kn[i, j] = acc
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for m in range(n):
                    acc += kn[i, m] * closed[m, j]
                k[i, j] = acc + ctqc[i, j]
        for i in range(n):
            for j in range(i + 1, n):
                sym = 0.5 * (k[i, j] + k[j, i])
                k[i, j] = sym
                k[j, i] = sym


@jit
def kalman_measurement(x_prior, s_prior, y, c, v, x_post, s_post, w):
    """x_post, s_post of kalman.measurement_update: M = S C' (C S C' + V)^-1 by Cholesky,
    x+ = x + M (y - C x), Joseph form S+ = (I - MC) S (I - MC)' + M V M'.
    ``w`` is scratch of at least 4 rows of n columns (n >= measurements).  Returns False if
    C S C' + V is not positive definite.  n and the measurements are the constants N_STATES
    and N_MEASURED (see riccati_first_gain)."""
    n = N_STATES
    nm = N_MEASURED
    cs, inn, gain, imc = w[0], w[1], w[2], w[3]
    # cs = C S (nm x n);  inn = C S C' + V (nm x nm)
    for i in range(nm):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += c[i, m] * s_prior[m, j]
            cs[i, j] = acc
    for i in range(nm):
        for j in range(nm):
            acc = 0.0
            for m in range(n):
                acc += cs[i, m] * c[j, m]
            inn[i, j] = acc + v[i, j]
    # Cholesky inn = L L' in place (lower triangle)
    for j in range(nm):
        d = inn[j, j]
        for m in range(j):
            d -= inn[j, m] * inn[j, m]
        if not (d > 0.0) or not math.isfinite(d):
            return False
        d = math.sqrt(d)
        inn[j, j] = d
        for i in range(j + 1, nm):
            acc = inn[i, j]
            for m in range(j):
                acc -= inn[i, m] * inn[j, m]
            inn[i, j] = acc / d
    # gain' = inn^-1 C S: forward then back substitution, column by column of cs
    for col in range(n):
        for i in range(nm):
            acc = cs[i, col]
            for m in range(i):
                acc -= inn[i, m] * gain[m, col]
            gain[i, col] = acc / inn[i, i]
        for i in range(nm - 1, -1, -1):
            acc = gain[i, col]
            for m in range(i + 1, nm):
                acc -= inn[m, i] * gain[m, col]
            gain[i, col] = acc / inn[i, i]
    # gain[i, col] holds M[col, i].  x+ = x + M (y - C x)
    for i in range(nm):
        acc = y[i]
        for m in range(n):
            acc -= c[i, m] * x_prior[m]
        cs[i, 0] = acc       # innovation (cs is free now)
    for j in range(n):
        acc = x_prior[j]
        for i in range(nm):
            acc += gain[i, j] * cs[i, 0]
        x_post[j] = acc
    # imc = I - M C (n x n)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for m in range(nm):
                acc += gain[m, i] * c[m, j]
            imc[i, j] = (1.0 if i == j else 0.0) - acc
    # s_post = imc S imc' + M V M'
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += imc[i, m] * s_prior[m, j]
            cs[i, j] = acc           # cs := imc S (n x n; w rows are n wide)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += cs[i, m] * imc[j, m]
            s_post[i, j] = acc
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for a in range(nm):
                mv = 0.0
                for b in range(nm):
                    mv += gain[b, i] * v[b, a]
                acc += mv * gain[a, j]
            s_post[i, j] += acc
    return True


@jit
def kalman_time(x_post, s_post, x0, ad, bd, gamma, drift, du, w_cov, x_next, s_next, tmp):
    """kalman.time_update: x+ = x0 + Ad (x - x0) + Bd du + Gamma f0, S+ = Ad S Ad' + W, symmetrized
    (n: N_STATES, see riccati_first_gain)."""
    n = N_STATES
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += ad[i, j] * (x_post[j] - x0[j])
        g = 0.0
        for j in range(n):
            g += gamma[i, j] * drift[j]
        x_next[i] = x0[i] + acc + bd[i] * du + g
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += ad[i, m] * s_post[m, j]
            tmp[i, j] = acc
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for m in range(n):
                acc += tmp[i, m] * ad[j, m]
            s_next[i, j] = acc + w_cov[i, j]
    for i in range(n):
        for j in range(i, n):
            sym = 0.5 * (s_next[i, j] + s_next[j, i])
            s_next[i, j] = sym
            s_next[j, i] = sym


@jit
def jacobian_into(w0, v0, slope, p, a):
    """linearize.jacobian at the operating point (wheel speed w0, vehicle speed v0)."""
    i, r = p[phys.I], p[phys.R]
    j1, j2, m = p[phys.J1], p[phys.J2], p[phys.M]
    kr, cr = p[phys.KR], p[phys.CR]
    fz = p[phys.FZ]
    ds_dw = v0 / (r * w0 * w0)
    ds_dv = -1.0 / (r * w0)
    drag_dv = p[phys.CD] * p[phys.AREA] * p[phys.RHO] * abs(v0) / m
    a[0, 0] = -(2.0 * cr + i * i * p[phys.B1]) / (j1 * i * i)
    a[0, 1] = 2.0 * cr / (j1 * i)
    a[0, 2] = -2.0 * kr / (j1 * i)
    a[0, 3] = 0.0
    a[1, 0] = cr / (j2 * i)
    a[1, 1] = -(cr + p[phys.B2]) / j2 - r * fz * slope * ds_dw / j2
    a[1, 2] = kr / j2
    a[1, 3] = -r * fz * slope * ds_dv / j2
    a[2, 0] = 1.0 / i
    a[2, 1] = -1.0
    a[2, 2] = 0.0
    a[2, 3] = 0.0
    a[3, 0] = 0.0
    a[3, 1] = 2.0 * fz * slope * ds_dw / m
    a[3, 2] = 0.0
    a[3, 3] = 2.0 * fz * slope * ds_dv / m - drag_dv - p[phys.CR2]


@jit
def reference_advance(w, v, torque, tyre, p, dt, substeps, anchor_tau, measured_v):
    """operating_point.RigidReference.advance: linearly implicit Euler sub-steps with a
    forward-difference Jacobian, then the pull toward the measured vehicle speed."""
    h = dt / substeps
    for _ in range(substeps):
        dw, dv = phys.rigid_derivative(w, v, torque, tyre, p)
        eps_w = 1e-6 * max(1.0, abs(w))
        eps_v = 1e-6 * max(1.0, abs(v))
        fw0, fw1 = phys.rigid_derivative(w + eps_w, v, torque, tyre, p)
        fv0, fv1 = phys.rigid_derivative(w, v + eps_v, torque, tyre, p)
        j00, j01 = (fw0 - dw) / eps_w, (fv0 - dw) / eps_v
        j10, j11 = (fw1 - dv) / eps_w, (fv1 - dv) / eps_v
        a11, a12 = 1.0 - h * j00, -h * j01
        a21, a22 = -h * j10, 1.0 - h * j11
        det = a11 * a22 - a12 * a21
        w += h * (a22 * dw - a12 * dv) / det
        v += h * (a11 * dv - a21 * dw) / det
    if anchor_tau > 0.0 and math.isfinite(measured_v):
        v += (measured_v - v) * (dt / (anchor_tau + dt))
    return w, v


# -- the fused step ----------------------------------------------------------------------------
# out[] of control_numerics
OUT_X_HAT = 0          # 4: posterior estimate
OUT_X0 = 4             # 4: operating point
OUT_COMPENSATION = 8   # compensation after the envelope
OUT_REQUESTED = 9      # requested compensation before it
OUT_SIZE = 10

# Packed arguments: one array each, so that a call unboxes a handful of arrays, not thirty.
# state  : reference (w, v) | measurement y (3)
STATE_REF, STATE_Y = 0, 2
STATE_SIZE = 5
# consts : vehicle params | b (4) | measured C (3x4) | V (3x3) | W (4x4)
# cfg    : max |du| [Nm], max rate [Nm/s], Ts [s], reference sub-steps, speed-anchor tau [s]
# weights: C'QC (4x4) | C'FC (4x4) of one regime
# ws     : scratch matrices, slots of 8x8 (WS_* below)
(WS_A, WS_AD, WS_GAMMA, WS_AUG, WS_PHI, WS_K, WS_KN, WS_CLOSED, WS_S_POST, WS_VEC) = range(10)
WS_EXPM = 10      # 6 slots (expm_into of an 8x8 matrix)
WS_ZOH = 16       # 16 slots (zoh_into)
WS_KALMAN = 32    # 4 slots
WS_SLOTS = 36
_N_PARAMS = len(phys.PARAMS_FIELDS)


def pack_consts(params_vec: np.ndarray, b: np.ndarray, c_meas: np.ndarray, v_cov: np.ndarray,
                w_cov: np.ndarray) -> np.ndarray:
    return np.concatenate([params_vec, np.ravel(b), np.ravel(c_meas), np.ravel(v_cov), np.ravel(w_cov)]
                          ).astype(np.float64)


def pack_weights(ctqc: np.ndarray, ctfc: np.ndarray) -> np.ndarray:
    return np.concatenate([np.ravel(ctqc), np.ravel(ctfc)]).astype(np.float64)


class Workspace:
    """Every array one control step writes, allocated once per controller: one buffer of
    8x8 slots (``buf``, what control_numerics takes) and named views into it."""

    def __init__(self) -> None:
        n = N_STATES
        self.buf = np.zeros((WS_SLOTS, 2 * n, 2 * n))
        b = self.buf
        self.a, self.ad, self.gamma = b[WS_A, :n, :n], b[WS_AD, :n, :n], b[WS_GAMMA, :n, :n]
        self.aug, self.phi = b[WS_AUG], b[WS_PHI]
        self.expm_work = b[WS_EXPM:WS_EXPM + 6]
        self.zoh_work = b[WS_ZOH:WS_ZOH + 16, :n, :]
        self.k, self.kn, self.closed = b[WS_K, :n, :n], b[WS_KN, :n, :n], b[WS_CLOSED, :n, :n]
        self.s_post = b[WS_S_POST, :n, :n]
        self.bd, self.gain, self.drift = b[WS_VEC, 0, :n], b[WS_VEC, 1, :n], b[WS_VEC, 2, :n]
        self.kalman_work = b[WS_KALMAN:WS_KALMAN + 4, :n, :n]
        self.out = np.zeros(OUT_SIZE)


@jit
def control_numerics(state, x_prior, s_prior, u0, slope, tyre, consts, cfg, controlling, weights, r, n_steps,
                     previous_nm, ws, out):
    """One control period after the road estimate and the switch (controller._control_step):

        x0 = flexible_from_rigid(reference, u0)          operating point
        A  = jacobian(x0, slope);  Ad, Bd, Gamma = ZOH   eq. 3, 5
        x_hat, S_post = measurement update(y)            eq. 12-15
        du = -L_FB_0 (x_hat - x0)   if controlling       eq. 9-11, dr = 0
        envelope;  prediction with Gamma f(x0, u0);  reference advance

    The reference (in ``state``), ``x_prior`` and ``s_prior`` are updated in place; ``out``
    receives the estimate, the operating point and the command.  Returns OK or an error code
    (nothing after the error is meaningful; the caller resets, as the reference does on its
    exception)."""
    n = N_STATES
    ref = state[STATE_REF:STATE_REF + 2]
    y = state[STATE_Y:STATE_Y + N_MEASURED]
    o = _N_PARAMS
    p = consts[:o]
    b = consts[o:o + n]
    o += n
    c_meas = consts[o:o + N_MEASURED * n].reshape((N_MEASURED, n))
    o += N_MEASURED * n
    v_cov = consts[o:o + N_MEASURED * N_MEASURED].reshape((N_MEASURED, N_MEASURED))
    o += N_MEASURED * N_MEASURED
    w_cov = consts[o:o + n * n].reshape((n, n))
    ctqc = weights[:n * n].reshape((n, n))
    ctfc = weights[n * n:2 * n * n].reshape((n, n))
    max_abs_nm, max_rate_nm_s, dt, substeps, anchor_tau = cfg[0], cfg[1], cfg[2], int(cfg[3]), cfg[4]
    a, ad, gamma = ws[WS_A, :n, :n], ws[WS_AD, :n, :n], ws[WS_GAMMA, :n, :n]
    k, kn, closed, s_post = ws[WS_K, :n, :n], ws[WS_KN, :n, :n], ws[WS_CLOSED, :n, :n], ws[WS_S_POST, :n, :n]
    bd, gain, drift = ws[WS_VEC, 0, :n], ws[WS_VEC, 1, :n], ws[WS_VEC, 2, :n]

    x0_1, x0_2, x0_3, x0_4 = phys.flexible_from_rigid(ref[0], ref[1], u0, tyre, p)
    jacobian_into(x0_2, x0_4, slope, p, a)
    if not zoh_into(a, dt, ad, gamma, ws[WS_ZOH:WS_ZOH + 16, :n, :]):
        return NON_FINITE
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += gamma[i, j] * b[j]
        bd[i] = acc
    x_hat = out[OUT_X_HAT:OUT_X_HAT + n]
    if not kalman_measurement(x_prior, s_prior, y, c_meas, v_cov, x_hat, s_post,
                              ws[WS_KALMAN:WS_KALMAN + 4, :n, :n]):
        return NOT_POSITIVE_DEFINITE
    x0 = out[OUT_X0:OUT_X0 + n]
    x0[0], x0[1], x0[2], x0[3] = x0_1, x0_2, x0_3, x0_4
    requested = 0.0
    if controlling:
        riccati_first_gain(ad, bd, ctqc, ctfc, r, n_steps, gain, k, kn, closed)
        for j in range(n):
            requested -= gain[j] * (x_hat[j] - x0[j])
    finite = math.isfinite(requested)
    for j in range(n):
        finite = finite and math.isfinite(x_hat[j])
    if not finite:
        return NON_FINITE
    # envelope.TorqueEnvelope.limit
    step = max_rate_nm_s * dt
    target = min(max(requested, -max_abs_nm), max_abs_nm)
    compensation = min(max(target, previous_nm - step), previous_nm + step)
    out[OUT_COMPENSATION] = compensation
    out[OUT_REQUESTED] = requested
    d1, d2, d3, d4 = phys.derivative(x0_1, x0_2, x0_3, x0_4, u0, tyre, p)
    drift[0], drift[1], drift[2], drift[3] = d1, d2, d3, d4
    kalman_time(x_hat, s_post, x0, ad, bd, gamma, drift, compensation, w_cov, x_prior, s_prior, kn)
    w, v = reference_advance(ref[0], ref[1], u0, tyre, p, dt, substeps, anchor_tau, x_hat[3])
    ref[0] = w
    ref[1] = v
    finite = math.isfinite(w) and math.isfinite(v)
    for j in range(n):
        finite = finite and math.isfinite(x_prior[j])
    return OK if finite else NON_FINITE


_compiled_s: float | None = None


def ensure_compiled() -> float:
    """Compile (or load from the on-disk cache) the ECU kernels once per process, before the
    first control period; returns the seconds it took (0 when already done or without numba)."""
    global _compiled_s
    if _compiled_s is not None or not AVAILABLE:
        return 0.0
    t0 = time.perf_counter()
    p = phys.pack_params(VehicleParams())
    tyre = np.array([10.0, 1.9, 1.0, 0.97])
    ws = Workspace()
    eye = np.eye(4)
    c_meas = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    consts = pack_consts(p, np.array([5.0, 0.0, 0.0, 0.0]), c_meas, np.eye(3), eye)
    state = np.array([20.0, 5.8, 275.0, 20.0, 5.8])
    control_numerics(state, np.array([275.0, 20.0, 0.01, 5.8]), eye.copy(), 90.0, 20.0, tyre, consts,
                     np.array([80.0, 4000.0, 0.02, 2.0, 2.0]), True, pack_weights(eye, eye), 0.01, 2, 0.0, ws.buf, ws.out)
    # the pieces alone, on the workspace's views (what tests and benchmarks call)
    zoh_into(ws.a, 0.02, ws.ad, ws.gamma, ws.zoh_work)
    expm_into(ws.aug, ws.phi, ws.expm_work)
    riccati_first_gain(ws.ad, ws.bd, eye, eye, 1.0, 2, ws.gain, ws.k, ws.kn, ws.closed)
    kalman_measurement(np.zeros(4), eye, np.zeros(3), c_meas, np.eye(3), ws.out[:4], ws.s_post, ws.kalman_work)
    _compiled_s = time.perf_counter() - t0
    return _compiled_s


# -- the whole period: road estimate, switch and numerics (controller._control_step) ----------
# For callers that run many periods without Python in between (the offline closed loop,
# apps/closed_loop_kernel.py).  The same operations, in the same order, as the readable
# estimator code the per-period controller runs (friction.py, rls.py, slope.py, regimes.py,
# operating_point.RigidReference.rebase_road), so the two agree to round-off
# (tests/core/test_closed_loop_kernel.py).
#
# est[]: what the controller has learnt (controller.ControllerState, without the mass
# estimate), as floats; a regime is its index in settings.regimes, NO_COMPENSATION is
# len(settings.regimes), "no candidate" is -1.
(EST_PREV_ENGINE, EST_PREV_WHEEL, EST_PREV_VEHICLE, EST_HAS_PREV,
 EST_SLIP, EST_FORCE, EST_SPEED, EST_ACCEL, EST_HAS_FILTERED,
 EST_RLS_SLOPE, EST_RLS_COV, EST_MEASURED_SLIP, EST_HAS_MEASURED_SLIP,
 EST_ACTIVE, EST_CANDIDATE, EST_CANDIDATE_FOR_S, EST_ROAD,
 EST_COMPENSATION, EST_PREVIOUS_DEMAND, EST_INITIALIZED,
 EST_MASS_THETA, EST_MASS_COV, EST_MASS_APPLIED_KG, EST_MASS_SETTLING) = range(24)
EST_SIZE = 24
NO_CANDIDATE = -1
# ecfg[]: the estimator's settings
(ECFG_ALPHA, ECFG_MIN_SLIP, ECFG_MIN_WHEEL, ECFG_FORGETTING, ECFG_MAX_COV, ECFG_SLOPE_LOW, ECFG_SLOPE_HIGH,
 ECFG_INITIAL_SLOPE, ECFG_INITIAL_COV, ECFG_HYSTERESIS, ECFG_DWELL, ECFG_ALL_ROADS, ECFG_FIXED, ECFG_CONTROLS,
 ECFG_RAMP_OUT_RATE, ECFG_MASS_ENABLED, ECFG_MASS_FORGETTING, ECFG_MASS_MAX_COV, ECFG_MASS_MIN_SPEED,
 ECFG_MASS_LOW_KG, ECFG_MASS_HIGH_KG, ECFG_MASS_STEP_REL, ECFG_MASS_SETTLING_PERIODS) = range(23)
ECFG_SIZE = 23
_TIME_ROUND_OFF_S = 1e-9    # regimes._TIME_ROUND_OFF_S
_MIN_TANGENT_SLIP = 1e-4    # slope.MIN_SLIP


@jit
def friction_update(est, engine, wheel, vehicle, applied_nm, p, dt, alpha):
    """friction.FrictionEstimator.update on est[]; returns (sample?, slip, mu)."""
    had_previous = est[EST_HAS_PREV] != 0.0
    x1_prev, x2_prev, v_prev = est[EST_PREV_ENGINE], est[EST_PREV_WHEEL], est[EST_PREV_VEHICLE]
    est[EST_PREV_ENGINE], est[EST_PREV_WHEEL], est[EST_PREV_VEHICLE] = engine, wheel, vehicle
    est[EST_HAS_PREV] = 1.0
    if not had_previous:
        return False, 0.0, 0.0
    x1 = 0.5 * (engine + x1_prev)
    x2 = 0.5 * (wheel + x2_prev)
    v = 0.5 * (vehicle + v_prev)
    half_i = 0.5 * p[phys.I]
    momentum_rate = (half_i * p[phys.J1] * (engine - x1_prev) + p[phys.J2] * (wheel - x2_prev)) / dt
    wheel_force_torque = half_i * (applied_nm - p[phys.B1] * x1) - p[phys.B2] * x2 - momentum_rate
    slip = phys.slip_ratio(x2, v, p)
    force = wheel_force_torque / p[phys.R]
    speed = v
    accel = (vehicle - v_prev) / dt
    if est[EST_HAS_FILTERED] != 0.0:
        slip = est[EST_SLIP] + alpha * (slip - est[EST_SLIP])
        force = est[EST_FORCE] + alpha * (force - est[EST_FORCE])
        speed = est[EST_SPEED] + alpha * (speed - est[EST_SPEED])
        accel = est[EST_ACCEL] + alpha * (accel - est[EST_ACCEL])
    est[EST_SLIP], est[EST_FORCE], est[EST_SPEED], est[EST_ACCEL] = slip, force, speed, accel
    est[EST_HAS_FILTERED] = 1.0
    return True, slip, force / p[phys.FZ]


@jit
def tangent_ratio(tyre, slip):
    """slope.ratio_at: tangent over secant of a tyre at ``slip``."""
    return phys.friction_slope(tyre, slip) * slip / phys.friction(tyre, slip)


@jit
def tangent_active(secant, tyre, slip):
    """slope.tangent_from_secant."""
    if slip < _MIN_TANGENT_SLIP:
        return secant
    return secant * tangent_ratio(tyre, slip)


@jit
def tangent_all_roads(secant, tyres, slip):
    """slope.tangent_from_secant_all_roads (``tyres``: one row per road model)."""
    if slip < _MIN_TANGENT_SLIP or secant <= 0.0:
        return secant
    n = tyres.shape[0]
    xs = np.empty(n)
    rs = np.empty(n)
    for k in range(n):
        x = math.log(phys.friction(tyres[k], slip) / slip)
        r = tangent_ratio(tyres[k], slip)
        j = k   # insertion sort on (x, r), as Python sorts the tuples
        while j > 0 and (xs[j - 1] > x or (xs[j - 1] == x and rs[j - 1] > r)):
            xs[j], rs[j] = xs[j - 1], rs[j - 1]
            j -= 1
        xs[j], rs[j] = x, r
    x = math.log(secant)
    if x <= xs[0]:
        return secant * rs[0]
    for k in range(n - 1):
        if x <= xs[k + 1]:
            w = (x - xs[k]) / (xs[k + 1] - xs[k]) if xs[k + 1] > xs[k] else 0.0
            return secant * (rs[k] + w * (rs[k + 1] - rs[k]))
    return secant * rs[n - 1]


@jit
def switch_update(est, slope, dt, min_slopes, hysteresis, dwell_s):
    """regimes.next_regime on est[] (min_slopes: Table I's thresholds, falling)."""
    n = min_slopes.shape[0]
    active = int(est[EST_ACTIVE])
    if active == n:
        low, high = -math.inf, min_slopes[n - 1]
    else:
        low = min_slopes[active]
        high = math.inf if active == 0 else min_slopes[active - 1]
    if low * (1.0 - hysteresis) <= slope < high * (1.0 + hysteresis):
        est[EST_CANDIDATE], est[EST_CANDIDATE_FOR_S] = NO_CANDIDATE, 0.0
        return
    target = n
    for k in range(n):
        if slope >= min_slopes[k]:
            target = k
            break
    held_for = est[EST_CANDIDATE_FOR_S] + dt if target == int(est[EST_CANDIDATE]) else dt
    if held_for >= dwell_s - _TIME_ROUND_OFF_S:
        est[EST_ACTIVE], est[EST_CANDIDATE], est[EST_CANDIDATE_FOR_S] = target, NO_CANDIDATE, 0.0
    else:
        est[EST_CANDIDATE], est[EST_CANDIDATE_FOR_S] = target, held_for


@jit
def peak_slip(tyre):
    """tyre.MagicFormula.peak_slip."""
    lo, hi = 0.0, 1.0
    if phys.friction_slope(tyre, hi) > 0.0:
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if phys.friction_slope(tyre, mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@jit
def rebase_reference(ref, old_tyre, new_tyre, p):
    """operating_point.RigidReference.rebase_road on ref[0:2]; False where the readable code
    raises (a friction outside the new curve's 0..peak: only NaN gets there)."""
    w, v = ref[0], ref[1]
    mu = phys.friction(old_tyre, phys.slip_ratio(w, v, p))
    s_peak = peak_slip(new_tyre)
    peak = phys.friction(new_tyre, s_peak)
    target = min(abs(mu), peak)
    if not 0.0 <= target <= peak:
        return False
    lo, hi = 0.0, s_peak
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if phys.friction(new_tyre, mid) < target:
            lo = mid
        else:
            hi = mid
    slip = math.copysign(0.5 * (lo + hi), mu)
    ref[0] = v / (p[phys.R] * (1.0 - slip))
    return True


@jit
def mass_update(est, ecfg, p):
    """controller._estimate_mass on est[] with the filtered sample in it (ecu/mass.py): the
    RLS of 1 / M, and the model's mass (p[M], p[FZ], in place) following it in steps."""
    v = est[EST_SPEED]
    net_force_n = 2.0 * est[EST_FORCE] - 0.5 * p[phys.CD] * p[phys.AREA] * p[phys.RHO] * v * abs(v)
    specific_accel = est[EST_ACCEL] + p[phys.CR1] + p[phys.CR2] * v
    covariance = est[EST_MASS_COV]
    forgetting = ecfg[ECFG_MASS_FORGETTING]
    gain = covariance * net_force_n / (forgetting + net_force_n * covariance * net_force_n)
    theta = est[EST_MASS_THETA] + gain * (specific_accel - net_force_n * est[EST_MASS_THETA])
    covariance = min((1.0 - gain * net_force_n) * covariance / forgetting, ecfg[ECFG_MASS_MAX_COV])
    est[EST_MASS_THETA], est[EST_MASS_COV] = theta, covariance
    estimate = min(max(1.0 / theta, ecfg[ECFG_MASS_LOW_KG]), ecfg[ECFG_MASS_HIGH_KG])
    applied = est[EST_MASS_APPLIED_KG]
    if abs(estimate - applied) > ecfg[ECFG_MASS_STEP_REL] * applied:
        applied = estimate
    est[EST_MASS_APPLIED_KG] = applied
    if applied != p[phys.M]:       # controller._use_mass: M, and Fz = M g / 4 (VehicleParams)
        p[phys.M] = applied
        p[phys.FZ] = applied * p[phys.G] / 4.0


@jit
def _safe_output(est, dt, ecfg):
    """controller._safe_output: the compensation ramps toward 0 at the ramp-out rate."""
    step = ecfg[ECFG_RAMP_OUT_RATE] * dt
    previous = est[EST_COMPENSATION]
    est[EST_COMPENSATION] = min(max(0.0, previous - step), previous + step)
    return est[EST_COMPENSATION], math.nan, int(est[EST_ACTIVE])


@jit
def ecu_period(est, state, x_prior, s_prior, engine, wheel, vehicle, u0, ecfg, min_slopes, regime_roads,
               tyres, weights, input_weights, initial_cov, consts, cfg, n_steps, ws, out):
    """controller.AntiShuffleController.step for inputs without a torque report: returns (compensation, slope estimate, active regime).  ``state`` holds the
    reference (w, v) and the measurement, as for control_numerics; the mass estimate moves
    the model's mass in ``consts`` (the caller's copy); a fault leaves the estimator to
    re-initialize, as the readable step does on its exception."""
    n = N_STATES
    p = consts[:_N_PARAMS]
    dt = cfg[2]
    if not (math.isfinite(engine) and math.isfinite(wheel) and math.isfinite(vehicle) and math.isfinite(u0)):
        est[EST_INITIALIZED] = 0.0
        return _safe_output(est, dt, ecfg)
    ref = state[STATE_REF:STATE_REF + 2]
    road = int(est[EST_ROAD])
    if est[EST_INITIALIZED] == 0.0:          # controller._initialize
        ref[0], ref[1] = wheel, vehicle
        twist = phys.flexible_from_rigid(wheel, vehicle, u0, tyres[road], p)[2]
        x_prior[0], x_prior[1], x_prior[2], x_prior[3] = engine, wheel, twist, vehicle
        for i in range(n):
            for j in range(n):
                s_prior[i, j] = initial_cov[i, j]
        est[EST_PREVIOUS_DEMAND] = u0
        est[EST_HAS_PREV], est[EST_HAS_FILTERED] = 0.0, 0.0
        est[EST_MASS_SETTLING] = ecfg[ECFG_MASS_SETTLING_PERIODS]
        est[EST_INITIALIZED] = 1.0

    # road estimate (eq. 17-19)
    applied_nm = est[EST_PREVIOUS_DEMAND] + est[EST_COMPENSATION]
    sampled, slip, mu = friction_update(est, engine, wheel, vehicle, applied_nm, p, dt, ecfg[ECFG_ALPHA])
    if sampled and slip > ecfg[ECFG_MIN_SLIP] and wheel > ecfg[ECFG_MIN_WHEEL]:
        covariance = est[EST_RLS_COV]
        forgetting = ecfg[ECFG_FORGETTING]
        gain = covariance * 1.0 / (forgetting + 1.0 * covariance * 1.0)
        slope = est[EST_RLS_SLOPE] + gain * (mu / slip - 1.0 * est[EST_RLS_SLOPE])
        covariance = min((1.0 - gain * 1.0) * covariance / forgetting, ecfg[ECFG_MAX_COV])
        if not ecfg[ECFG_SLOPE_LOW] <= slope <= ecfg[ECFG_SLOPE_HIGH]:
            est[EST_RLS_SLOPE], est[EST_RLS_COV] = ecfg[ECFG_INITIAL_SLOPE], ecfg[ECFG_INITIAL_COV]
            est[EST_INITIALIZED] = 0.0
            return _safe_output(est, dt, ecfg)
        est[EST_RLS_SLOPE], est[EST_RLS_COV] = slope, covariance
    if sampled and ecfg[ECFG_MASS_ENABLED] != 0.0:
        if est[EST_MASS_SETTLING] > 0.0:
            est[EST_MASS_SETTLING] -= 1.0
        elif vehicle > ecfg[ECFG_MASS_MIN_SPEED]:
            mass_update(est, ecfg, p)
    operating_slip = phys.slip_ratio(ref[0], ref[1], p)
    secant = est[EST_RLS_SLOPE]
    if ecfg[ECFG_ALL_ROADS] != 0.0:
        if sampled:
            est[EST_MEASURED_SLIP], est[EST_HAS_MEASURED_SLIP] = slip, 1.0
        tangent_slip = est[EST_MEASURED_SLIP] if est[EST_HAS_MEASURED_SLIP] != 0.0 else operating_slip
        slope_estimate = tangent_all_roads(secant, tyres, tangent_slip)
    else:
        slope_estimate = tangent_active(secant, tyres[road], operating_slip)

    # the switch (Table I); a fixed controller keeps its regime and road model
    fixed = ecfg[ECFG_FIXED] >= 0.0
    n_regimes = min_slopes.shape[0]
    if not fixed:
        switch_update(est, slope_estimate, dt, min_slopes, ecfg[ECFG_HYSTERESIS], ecfg[ECFG_DWELL])
        active = int(est[EST_ACTIVE])
        if active != n_regimes and regime_roads[active] != road:
            if not rebase_reference(ref, tyres[road], tyres[regime_roads[active]], p):
                est[EST_INITIALIZED] = 0.0
                return _safe_output(est, dt, ecfg)
            road = regime_roads[active]
            est[EST_ROAD] = road
    active = int(est[EST_ACTIVE])
    model_slope = phys.friction_slope(tyres[road], operating_slip) if fixed else slope_estimate

    # the numerics from the operating point on
    controlling = ecfg[ECFG_CONTROLS] != 0.0 and active != n_regimes
    k = active if controlling else n_regimes    # row n_regimes: no weights
    state[STATE_Y], state[STATE_Y + 1], state[STATE_Y + 2] = engine, wheel, vehicle
    status = control_numerics(state, x_prior, s_prior, u0, model_slope, tyres[road], consts, cfg, controlling,
                              weights[k], input_weights[k], n_steps, est[EST_COMPENSATION], ws, out)
    if status != OK:
        est[EST_INITIALIZED] = 0.0
        return _safe_output(est, dt, ecfg)
    est[EST_COMPENSATION] = out[OUT_COMPENSATION]
    est[EST_PREVIOUS_DEMAND] = u0
    return out[OUT_COMPENSATION], slope_estimate, active
