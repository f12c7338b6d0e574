"""What a pass of the hypothesis filter holds, read out: its probability merged by cell and direction
(`held`, `top`), a frame's best distinct places with their probability and the direction of travel
(`answer`, `summary`), and the two passes of a batch combined (`combine`: the two-filter smoother). numpy and
numba only.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mcaplace.recognition.smo import JIT


@njit(**JIT)
def _held(a, start, alive, span, n_cells, cells, forward, backward):
    """The held probability on cells (unsorted, repeated where windows overlap), in either direction of
    travel. Returns how many entries."""
    N, n_v, W = a.shape
    half = n_v // 2
    n = 0
    for k in range(N):
        if not alive[k]:
            continue
        for j in range(span[k, 0], span[k, 1]):
            g = start[k] + j
            if g < 0 or g >= n_cells:
                continue
            f = 0.0
            b = 0.0
            for v in range(half):
                b += a[k, v, j]
            for v in range(half, n_v):
                f += a[k, v, j]
            if f + b <= 0.0:
                continue
            cells[n] = g
            forward[n] = f
            backward[n] = b
            n += 1
    return n


@njit(**JIT)
def _merge(keys, forward, backward, n):
    """Sort the first n entries by key and add up those of the same key, in place. Returns how many remain."""
    if n == 0:
        return 0
    order = np.argsort(keys[:n], kind="mergesort")
    k2, f2, b2 = keys[:n][order], forward[:n][order], backward[:n][order]
    m = 0
    keys[0], forward[0], backward[0] = k2[0], f2[0], b2[0]
    for i in range(1, n):
        if k2[i] == keys[m]:
            forward[m] += f2[i]
            backward[m] += b2[i]
        else:
            m += 1
            keys[m], forward[m], backward[m] = k2[i], f2[i], b2[i]
    return m + 1


@njit(**JIT)
def summary(frames, mass, k, window, distinct):
    """The k best distinct places of a probability over sorted distinct `frames` (-1 padded), each the
    likeliest frame left once better ones and their `distinct` neighbours are taken, with its probability
    within +-window frames."""
    n = frames.shape[0]
    places = np.full(k, -1, np.int64)
    values = np.zeros(k)
    taken = np.zeros(n, np.bool_)
    for rank in range(k):
        b = -1
        top = -1.0
        for i in range(n):
            if not taken[i] and mass[i] > top:
                b, top = i, mass[i]
        if b < 0:
            break
        places[rank] = frames[b]
        total = 0.0
        for i in range(n):
            d = frames[i] - frames[b]
            if -window <= d <= window:
                total += mass[i]
            if -distinct <= d <= distinct:
                taken[i] = True
        values[rank] = total
    return places, values


@njit(**JIT)
def held(a, start, alive, span, n_cells, cells, forward, backward):
    """The held probability over cells (sorted distinct, into the buffers), by direction. Returns how many."""
    return _merge(cells, forward, backward, _held(a, start, alive, span, n_cells, cells, forward, backward))


@njit(**JIT)
def top(cells, forward, backward, n, m):
    """Keep the m likeliest of the n cells (in place, still sorted). Returns how many remain."""
    if n <= m:
        return n
    mass = forward[:n] + backward[:n]
    threshold = np.sort(mass)[n - m]
    # Cells tied at the threshold take only the places left by those above it (new windows hold the pool's
    # density on several cells: taken in order of cell, the ties pushed likelier cells out).
    ties = m - int((mass > threshold).sum())
    j = 0
    for i in range(n):
        if mass[i] > threshold or (mass[i] == threshold and ties > 0):
            ties -= mass[i] == threshold
            cells[j], forward[j], backward[j] = cells[i], forward[i], backward[i]
            j += 1
    return j


@njit(**JIT)
def answer(cells, forward, backward, n, lo, hi, dwell, k, window, distinct):
    """A frame's k best distinct places (reference frames), their probability within +-window frames, and the
    direction of travel at the best (1 forward, -1 backward, 0 none). A cell of several frames (the reference
    stood still there) is at the frame `dwell` frames into it in the direction of travel (a query that stopped
    there too has been there `dwell` frames); cells that see one frame add up on it."""
    frames = np.empty(2 * n, np.int64)
    fw = np.zeros(2 * n)
    bw = np.zeros(2 * n)
    for i in range(n):
        c = cells[i]
        step = min(dwell, hi[c] - lo[c] - 1)
        frames[2 * i] = lo[c] + step
        fw[2 * i] = forward[i]
        frames[2 * i + 1] = hi[c] - 1 - step
        bw[2 * i + 1] = backward[i]
    m = _merge(frames, fw, bw, 2 * n)
    total = fw[:m] + bw[:m]
    places, values = summary(frames[:m], total, k, window, distinct)
    direction = 0
    if places[0] >= 0:
        f = 0.0
        b = 0.0
        for i in range(m):
            if abs(frames[i] - places[0]) <= window:
                f += fw[i]
                b += bw[i]
        # Where both ways hold the same (a query's first frame: no speed is known yet), there is none.
        direction = 1 if f > b * (1.0 + 1e-9) else -1 if b > f * (1.0 + 1e-9) else 0
    return places, values, direction


@njit(**JIT)
def combine(fc, ff, fb, fn, f_density, f_elsewhere, bc, bf, bb, bn, b_density, b_elsewhere, n_cells,
            stationary_elsewhere, cells, forward, backward):
    """The smoothed probability of one frame (the two-filter smoother): the forward pass's filtered
    probability times the reversed pass's prediction of it (before it saw the frame), over the chain's
    stationary probability, into the buffers. The reversed pass drives the other way: its forward is this
    pass's backward. Returns (how many cells, the probability of elsewhere, the probability of the route's
    places that neither pass follows)."""
    per_state = (1.0 - stationary_elsewhere) / max(2 * n_cells, 1)
    i = 0
    j = 0
    m = 0
    total = 0.0
    while i < fn or j < bn:
        if j >= bn or (i < fn and fc[i] < bc[j]):
            c, f_fw, f_bw, b_fw, b_bw = fc[i], ff[i] + f_density, fb[i] + f_density, b_density, b_density
            i += 1
        elif i >= fn or bc[j] < fc[i]:
            c, f_fw, f_bw, b_fw, b_bw = bc[j], f_density, f_density, bb[j] + b_density, bf[j] + b_density
            j += 1
        else:
            c, f_fw, f_bw, b_fw, b_bw = fc[i], ff[i] + f_density, fb[i] + f_density, bb[j] + b_density, bf[j] + b_density
            i += 1
            j += 1
        cells[m] = c
        forward[m] = f_fw * b_fw / per_state
        backward[m] = f_bw * b_bw / per_state
        total += forward[m] + backward[m]
        m += 1
    rest = max(n_cells - m, 0) * 2 * f_density * b_density / per_state
    elsewhere = f_elsewhere * b_elsewhere / max(stationary_elsewhere, 1e-300)
    total += rest + elsewhere
    for q in range(m):
        forward[q] /= total
        backward[q] /= total
    return m, elsewhere / total, rest / total
