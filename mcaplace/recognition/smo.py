"""libsvm's C-SVC solver for precomputed kernels, compiled with numba.

It is the algorithm of libsvm's `Solver` (Fan, Chen and Lin 2005): SMO with the second-order working set
selection, libsvm's two-variable update and clipping, its stopping rule (maximal violating pair below
`eps`), its shrinking heuristics and its intercept. It exists because the grid search fits the same
training set at 12 values of C: here a fit starts from the solution at the previous C (libsvm always starts
from zero), nothing is copied or validated per fit, and the passes over the variables are vectorised.
`benchmarks/run.py` checks that the grid search still chooses what scikit-learn's libsvm chooses.

Notation: the dual variables `alpha` of min 1/2 a'Qa - 1'a, 0 <= a <= C, y'a = 0, with Q = yy' * K, and
v = -y * gradient, so that v_t = y_t - sum_k K_tk y_k alpha_k. A variable may move "up" (take part as i)
or "down" (as j); the pair (i, j) violates optimality by v_i - v_j.
"""

from __future__ import annotations

import os

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from mcaplace.resources import cache_root

NAME = "libsvm C-SVC (SMO, second-order working set, shrinking), warm-started across C: mcaplace.recognition.smo"
TAU = 1e-12      # libsvm's floor for a non-positive curvature
BIG = 1e300      # "cannot move" marker; finite, so that fastmath may assume no infinities


def _probe():
    return 0


def _can_cache() -> bool:
    """Point numba's cache at the user's cache folder and say whether compiled code can be cached there.

    Never in the installed package: numba's default writes `__pycache__/*.nbi` beside the source, and such a
    folder left behind by `pip uninstall` becomes an empty namespace package that hides the next install.
    Where no folder is writable (a read-only install without a writable home), each process compiles the
    solver again (seconds) instead of failing. NUMBA_CACHE_DIR, when set, is used as it is.
    """
    from numba.core import config

    if not config.CACHE_DIR:
        folder = cache_root() / "numba"
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            return False
        if not os.access(folder, os.W_OK):
            return False
        config.CACHE_DIR = str(folder)
    try:
        probe = njit(cache=True)(_probe)
    except RuntimeError:
        return False
    # numba falls back to the source tree when the folder above cannot be used: then do not cache at all.
    where = os.path.abspath(probe._cache._cache_path)
    return not where.startswith(os.path.dirname(os.path.abspath(__file__)) + os.sep)


JIT = dict(cache=_can_cache(), nogil=True, fastmath=True)


def _llvm_minmax(name):
    # numba's max() on floats does not vectorise in a reduction; LLVM's maxnum/minnum with fast flags does.
    @intrinsic
    def minmax(typingctx, a, b):
        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), ir.DoubleType()])
            fn = builder.module.declare_intrinsic(name, [ir.DoubleType()], fnty)
            return builder.call(fn, args, fastmath=("fast",))
        return types.float64(types.float64, types.float64), codegen
    return minmax


fmax = _llvm_minmax("llvm.maxnum")
fmin = _llvm_minmax("llvm.minnum")


@njit(**JIT)
def _last_index(x, value):
    # The last t with x[t] == value: libsvm's ">=" comparisons keep the last of tied candidates.
    k = -1
    for t in range(len(x)):
        k = t if x[t] == value else k
    return k


@njit(**JIT)
def _can_move(alpha_t, y_t, C):
    up = (alpha_t < C) if y_t > 0 else (alpha_t > 0)
    down = (alpha_t > 0) if y_t > 0 else (alpha_t < C)
    return up, down


@njit(**JIT)
def _smo_active(K, R, y, C, eps, alpha, v, max_iter, check_every):
    """SMO iterations on one (active) set of variables, in place. Returns (status, iterations, m, M):
    status 0 when converged (m - M < eps) or out of iterations, 1 when enough variables can be shrunk."""
    n = len(y)
    up = np.empty(n)      # 0 where the variable may move up, -BIG elsewhere (added to v, so max skips it)
    down = np.empty(n)    # 0 where it may move down, +BIG elsewhere
    for t in range(n):
        u, d = _can_move(alpha[t], y[t], C)
        up[t] = 0.0 if u else -BIG
        down[t] = 0.0 if d else BIG
    QD = np.empty(n)
    v_up = np.empty(n)
    gain = np.empty(n)
    for t in range(n):
        QD[t] = K[t, t]
    it = 0
    ci = 0.0
    cj = 0.0
    Ki = K[0]
    Kj = K[0]
    while True:
        # The last step's gradient update fused with the search for the maximal violating pair.
        m = -2 * BIG
        M = 2 * BIG
        for t in range(n):
            vt = v[t] - (ci * Ki[t] + cj * Kj[t])
            v[t] = vt
            a = vt + up[t]
            v_up[t] = a
            m = fmax(m, a)
            M = fmin(M, vt + down[t])
        if m - M < eps or it >= max_iter:
            return 0, it, m, M
        if check_every > 0 and it > 0 and it % check_every == 0:
            shrinkable = 0
            for t in range(n):
                shrinkable += ((up[t] == 0.0 and down[t] != 0.0 and v[t] < M)
                               or (down[t] == 0.0 and up[t] != 0.0 and v[t] > m))
            if shrinkable >= max(1, n // 10):
                return 1, it, m, M
        i = _last_index(v_up, m)
        # Second-order choice of j: the largest objective decrease (m - v_j)^2 / curvature(i, j).
        Ki = K[i]
        Ri = R[i]
        best = 0.0
        for t in range(n):
            gd = m - (v[t] + down[t])
            g = gd * gd * Ri[t] if gd > 0 else 0.0
            gain[t] = g
            best = fmax(best, g)
        if best <= 0:
            return 0, it, m, M
        j = _last_index(gain, best)
        it += 1
        # libsvm's analytic two-variable update with clipping to the box (Cp = Cn = C).
        yi = y[i]
        yj = y[j]
        Kj = K[j]
        Qij = yi * yj * Ki[j]
        ai = alpha[i]
        aj = alpha[j]
        Gi = -yi * v[i]
        Gj = -yj * v[j]
        if yi != yj:
            quad = QD[i] + QD[j] + 2.0 * Qij
            if quad <= 0:
                quad = TAU
            delta = (-Gi - Gj) / quad
            diff = ai - aj
            alpha[i] += delta
            alpha[j] += delta
            if diff > 0:
                if alpha[j] < 0:
                    alpha[j] = 0.0
                    alpha[i] = diff
                if alpha[i] > C:
                    alpha[i] = C
                    alpha[j] = C - diff
            else:
                if alpha[i] < 0:
                    alpha[i] = 0.0
                    alpha[j] = -diff
                if alpha[j] > C:
                    alpha[j] = C
                    alpha[i] = C + diff
        else:
            quad = QD[i] + QD[j] - 2.0 * Qij
            if quad <= 0:
                quad = TAU
            delta = (Gi - Gj) / quad
            s = ai + aj
            alpha[i] -= delta
            alpha[j] += delta
            if s > C:
                if alpha[i] > C:
                    alpha[i] = C
                    alpha[j] = s - C
                if alpha[j] > C:
                    alpha[j] = C
                    alpha[i] = s - C
            else:
                if alpha[j] < 0:
                    alpha[j] = 0.0
                    alpha[i] = s
                if alpha[i] < 0:
                    alpha[i] = 0.0
                    alpha[j] = s
        ci = yi * (alpha[i] - ai)
        cj = yj * (alpha[j] - aj)
        for t in (i, j):
            u, d = _can_move(alpha[t], y[t], C)
            up[t] = 0.0 if u else -BIG
            down[t] = 0.0 if d else BIG


@njit(**JIT)
def _rho(y, C, alpha, v):
    """libsvm's calculate_rho: the mean of y * gradient over free variables, else the middle of its bounds."""
    n_free = 0
    upper = BIG
    lower = -BIG
    total = 0.0
    for t in range(len(y)):
        yG = -v[t]
        if alpha[t] >= C:
            if y[t] < 0:
                upper = min(upper, yG)
            else:
                lower = max(lower, yG)
        elif alpha[t] <= 0:
            if y[t] > 0:
                upper = min(upper, yG)
            else:
                lower = max(lower, yG)
        else:
            n_free += 1
            total += yG
    return total / n_free if n_free > 0 else (upper + lower) / 2


@njit(**JIT)
def _gather(A, rows, cols):
    """A[np.ix_(rows, cols)], contiguous."""
    out = np.empty((len(rows), len(cols)))
    for p in range(len(rows)):
        row = A[rows[p]]
        for q in range(len(cols)):
            out[p, q] = row[cols[q]]
    return out


@njit(**JIT)
def solve(K, R, y, C, eps, alpha, v):
    """Solve from a feasible start (alpha, v), in place; returns (rho, iterations).

    Shrinking as libsvm does it: every min(n, 1000) iterations, variables at a bound that cannot form a
    violating pair are set aside (here: the iterations go on over a compact copy of the active rows);
    when the active set is solved to 10 eps the first time, and again at the end, every gradient is rebuilt
    and the whole problem is checked."""
    n = len(y)
    max_iter = max(10_000_000, 100 * n)  # libsvm's limit
    active = np.arange(n)
    full = True
    unshrunk = False
    total = 0
    while True:
        if full:
            Ka, Ra, ya, aa, va = K, R, y, alpha, v
        else:
            Ka, Ra = _gather(K, active, active), _gather(R, active, active)
            ya, aa, va = y[active], alpha[active], v[active]
        stop = eps if (full or unshrunk) else 10 * eps
        status, it, m, M = _smo_active(Ka, Ra, ya, C, stop, aa, va, max_iter - total, min(len(ya), 1000))
        total += it
        if not full:
            alpha[active] = aa
            v[active] = va
        if status == 1:
            keep = np.empty(len(active), np.bool_)
            for p in range(len(active)):
                t = active[p]
                u, d = _can_move(alpha[t], y[t], C)
                keep[p] = not ((u and not d and v[t] < M) or (d and not u and v[t] > m))
            active = active[keep]
            full = False
            continue
        if full or total >= max_iter:
            break
        for t in range(n):  # the set-aside gradients are stale: rebuild all of them, then check everything
            v[t] = y[t]
        for k in range(n):
            if alpha[k] > 0:
                c = y[k] * alpha[k]
                row = K[k]
                for t in range(n):
                    v[t] -= c * row[t]
        unshrunk = True
        full = True
        active = np.arange(n)
    return _rho(y, C, alpha, v), total


@njit(**JIT)
def inverse_curvature(K):
    """R[i, t] = 1 / (K_ii + K_tt - 2 K_it), floored at TAU as libsvm does: the working set selection's
    divisions, done once per kernel instead of once per iteration."""
    n = len(K)
    R = np.empty((n, n))
    for i in range(n):
        for t in range(n):
            R[i, t] = 1.0 / fmax(K[i, i] + K[t, t] - 2.0 * K[i, t], TAU)
    return R


@njit(**JIT)
def c_sweep(K, y, train, test, Cs, eps):
    """Held-out accuracy of one cross-validation fold for every C (ascending) at one kernel.

    Each fit starts from the previous C's solution scaled by the ratio of the Cs (feasible, and exact for
    the variables at their bound). Once a solution has no variable at its bound C it is the hard-margin
    solution, the same for every larger C, and the sweep stops fitting."""
    Kt = _gather(K, train, train)
    Ks = _gather(K, test, train)
    R = inverse_curvature(Kt)
    yt = y[train]
    alpha = np.zeros(len(train))
    v = yt.copy()
    ya = np.empty(len(train))
    accuracy = np.empty(len(Cs))
    fold_accuracy = 0.0
    saturated = False
    for ci in range(len(Cs)):
        C = Cs[ci]
        if not saturated:
            if ci > 0:
                r = C / Cs[ci - 1]
                for t in range(len(train)):
                    alpha[t] = min(alpha[t] * r, C)  # min: a bound stays a bound despite rounding
                    v[t] = yt[t] + r * (v[t] - yt[t])
            rho, _ = solve(Kt, R, yt, C, eps, alpha, v)
            for t in range(len(train)):
                ya[t] = alpha[t] * yt[t]
            correct = 0
            for a in range(len(test)):
                f = -rho
                row = Ks[a]
                for b in range(len(train)):
                    f += row[b] * ya[b]
                correct += (f > 0) == (y[test[a]] > 0)
            fold_accuracy = correct / len(test)
            saturated = True
            for t in range(len(train)):
                if alpha[t] >= C * (1 - 1e-8):
                    saturated = False
                    break
        accuracy[ci] = fold_accuracy
    return accuracy


def compiled() -> bool:
    """Whether the solver's machine code is cached already (else the first fit compiles it, for seconds)."""
    try:
        return bool(JIT["cache"]) and os.path.exists(solve._cache._cache_file._index_path)
    except AttributeError:  # another numba's internals: assume so, and say nothing
        return True


def ensure_compiled() -> None:
    """Compile and cache the solver in a child process if it is not cached yet, so that every process,
    this one included, then runs the cached machine code: code compiled in a process differs from the same
    code loaded from the cache in its last bits (fastmath reductions), and a model trained while the first
    process compiled would not be the model every later run trains from the same inputs."""
    if not JIT["cache"] or compiled():
        return
    import subprocess
    import sys

    subprocess.run([sys.executable, "-c", "from mcaplace.recognition.svm_array import warm_up; warm_up()"],
                   check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def fit(K: np.ndarray, y: np.ndarray, C: float, eps: float = 1e-3):
    """C-SVC on a precomputed kernel K with labels y in {+1, -1}, from zero as libsvm starts.

    Returns (support indices, signed dual coefficients, intercept): f(x) = K(x, sv) @ dual + intercept."""
    K = np.ascontiguousarray(K, np.float64)
    y = np.asarray(y, np.float64)
    alpha = np.zeros(len(y))
    v = y.copy()
    rho, _ = solve(K, inverse_curvature(K), y, float(C), float(eps), alpha, v)
    support = np.nonzero(alpha > 0)[0]
    return support, alpha[support] * y[support], -float(rho)
