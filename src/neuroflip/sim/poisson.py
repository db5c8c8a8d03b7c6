"""The liquid-cell Poisson system of DESIGN.md, in dimensionless form.

For every FLUID cell c with k_c non-SOLID neighbours (AIR neighbours have
p_hat = 0):   sum_{n non-solid} p_hat_n - k_c p_hat_c = d_hat_c,
with d_hat = dt * div(u*) and p_hat = p dt^2 / (rho dx^2). The unknowns are
the FLUID cells only, numbered in C (i, j, k) order inside the active box, so
that the i-1, j-1, k-1 neighbours of a cell always come earlier (what MIC(0)
needs). A = -L is symmetric positive definite on every FLUID region that
touches AIR; a region that touches none (a closed, full tank) is singular and
is solved with zero-mean d_hat and zero-mean p_hat.

The free-surface condition is either cell-centred (an AIR neighbour holds
p_hat = 0 at its centre) or ghost-fluid (Gibou et al. 2002, Enright, Nguyen &
Fedkiw 2003): p_hat = 0 where the level set crosses zero between the cell and
its AIR neighbour, a fraction theta = phi_c / (phi_c - phi_n) of the way; the
ghost value p_n = p_c (1 - 1/theta) makes the row's AIR coefficient 1/theta
instead of 1, so ``diag`` = (non-SOLID neighbours) + sum over AIR ones of
(1/theta - 1). It changes the diagonal only: A stays symmetric positive definite.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit, prange

from neuroflip.sim.errors import ConfigError
from neuroflip.sim.grid import AIR, FLUID, SOLID

# neighbour slots: i-1, i+1, j-1, j+1, k-1, k+1 (``_step_along``)

# The smallest theta of the ghost-fluid condition. theta -> 0 (the surface right at a
# FLUID cell's centre) sends its row's coefficient 1/theta, and the face gradient
# -p_c/theta, to infinity; with 0.01 the diagonal stays below 6 + 99 (PCG's condition
# number grows by at most that factor), and moving a surface that close to the centre
# onto theta = 0.01 shifts it by at most 1% of a cell, far below the level set's own
# error. Bridson's book clamps at the same order.
THETA_MIN = 0.01
MASS_FIX_MODES = ("shift", "surface")  # solver.mass_fix: true = shift
NO_PHI = np.zeros((0, 0, 0))  # "no level set": the cell-centred condition
NO_SOURCE = np.zeros(0)  # "no volume source": the correction is off


@njit(inline="always", cache=True)
def ghost_theta(phi_c, phi_n, theta_min):
    """Where the surface lies between a FLUID cell and its AIR neighbour, as a fraction of
    the distance between their centres (phi linear between them), clamped to
    [theta_min, 1]; 1 where phi does not change sign (the cell-centred condition)."""
    if phi_c < 0.0 and phi_n > 0.0:
        return max(phi_c / (phi_c - phi_n), theta_min)
    return 1.0


@njit(parallel=True, cache=True)
def _number_fluid_cells(flags, lo, hi, index):
    """FLUID cells of the box numbered in (i, j, k) order: their grid coordinates (n, 3)
    and the box-local index (-1 where not FLUID). Each x-slab counts its cells, a prefix
    sum gives each slab its first number, and the slabs are numbered in parallel. The
    grids through their flat views at unsigned offsets (numba checks every signed index
    for wraparound; the counting rows then vectorise)."""
    bx = max(hi[0] - lo[0], 0)
    by, bz = max(hi[1] - lo[1], 0), max(hi[2] - lo[2], 0)
    ny, nz = flags.shape[1], flags.shape[2]
    ff, xf = flags.reshape(-1), index.reshape(-1)
    first = np.zeros(bx + 1, np.int64)
    for a in prange(bx):
        c = 0
        for b in range(by):
            row = np.uint64(((lo[0] + a) * ny + lo[1] + b) * nz + lo[2])
            for k in range(np.uint64(bz)):
                c += 1 if ff[row + k] == FLUID else 0
        first[a + 1] = c
    for a in range(bx):
        first[a + 1] += first[a]
    cells = np.empty((first[bx], 3), np.int32)
    for a in prange(bx):
        m = first[a]
        i = lo[0] + a
        for b in range(by):
            row = np.uint64((i * ny + lo[1] + b) * nz + lo[2])
            at = np.uint64((a * by + b) * bz)
            for k in range(np.uint64(bz)):
                if ff[row + k] == FLUID:
                    xf[at + k] = m
                    cells[m, 0], cells[m, 1], cells[m, 2] = i, lo[1] + b, lo[2] + np.int64(k)
                    m += 1
                else:
                    xf[at + k] = -1
    return cells


@njit(inline="always", cache=True)
def _step_along(d, i, j, k, nx, ny, nz, s0, s1, t0, t1):
    """Neighbour d (i-1, i+1, j-1, j+1, k-1, k+1) of cell (i, j, k): whether it lies in
    the grid, and its flat offset from the cell in the grid (strides s0, s1, 1) and in the
    box (t0, t1, 1)."""
    if d == 0:
        return i > 0, -s0, -t0
    if d == 1:
        return i < nx - 1, s0, t0
    if d == 2:
        return j > 0, -s1, -t1
    if d == 3:
        return j < ny - 1, s1, t1
    if d == 4:
        return k > 0, np.int64(-1), np.int64(-1)
    return k < nz - 1, np.int64(1), np.int64(1)


@njit(parallel=True, cache=True)
def _neighbours(flags, cells, index, lo, open_mask, nbr, diag, touches_air, phi, theta_min):
    """FLUID neighbours, diagonal and AIR contact of every FLUID cell. ``phi`` (phi_hat on
    the grid) gives the ghost-fluid coefficient of each AIR neighbour in the grid; an
    empty phi is the cell-centred condition. Outside an open side is AIR at its centre.
    The grids are read through their flat views at unsigned offsets (numba checks every
    signed index for wraparound: 3x slower here, the same values)."""
    nx, ny, nz = flags.shape
    by, bz = index.shape[1], index.shape[2]
    ghost = phi.size > 0
    ff, pf, xf = flags.reshape(-1), phi.reshape(-1), index.reshape(-1)
    s0, s1, t0, t1 = np.int64(ny * nz), np.int64(nz), np.int64(by * bz), np.int64(bz)
    for c in prange(cells.shape[0]):
        i, j, k = np.int64(cells[c, 0]), np.int64(cells[c, 1]), np.int64(cells[c, 2])
        q = (i * ny + j) * nz + k
        qb = ((i - lo[0]) * by + (j - lo[1])) * bz + (k - lo[2])
        pc = pf[np.uint64(q)] if ghost else 0.0
        kc = 0.0
        air = False
        for d in range(6):
            inside, dq, db = _step_along(d, i, j, k, nx, ny, nz, s0, s1, t0, t1)
            nbr[c, d] = -1
            if not inside:
                if open_mask[d]:  # outside an open side is AIR
                    kc += 1.0
                    air = True
                continue
            f = ff[np.uint64(q + dq)]
            if f == SOLID:
                continue
            if f == FLUID:
                kc += 1.0
                nbr[c, d] = xf[np.uint64(qb + db)]
            else:
                kc += 1.0 / ghost_theta(pc, pf[np.uint64(q + dq)], theta_min) if ghost \
                    else 1.0
                air = True
        diag[c] = kc
        touches_air[c] = air


@njit(inline="always", cache=True)
def _root(parent, r):
    """The root of run r in the forest ``parent`` (path halving)."""
    while parent[r] != r:
        parent[r] = parent[parent[r]]
        r = parent[r]
    return r


@njit(cache=True)
def _components(nbr, touches_air):
    """Connected FLUID regions (labels) and, per region, whether it touches AIR and its
    number of cells (float64): the labels of ``_components_dfs``, numbered in the order of
    each region's first cell, and the counts of ``np.bincount`` of them.
    The cells are numbered in (i, j, k) order, so a row's FLUID cells along k come in
    runs of consecutive numbers (cell c continues the run of c - 1 where its k - 1
    neighbour is c - 1). One pass over the cells finds the runs and joins them in a
    union-find forest through each cell's i - 1 and j - 1 neighbours (earlier cells; the
    relation is symmetric, so the plus sides add nothing), skipping the pair of runs it
    has just joined (a run's cells mostly meet one run in the row before); then each run
    takes its root's label, given in the order the roots are first met."""
    n = nbr.shape[0]
    run = np.empty(n, np.int32)
    parent = np.empty(n + 1, np.int32)
    first = np.empty(n + 1, np.int64)  # each run's first cell
    run_air = np.zeros(n, np.bool_)
    nr = 0
    last_i, last_j = -1, -1  # (the runs the current run was last joined to)
    for c in range(n):
        if c > 0 and nbr[c, 4] == c - 1:
            r = nr - 1
        else:
            r = nr
            parent[r] = r
            first[r] = c
            nr += 1
            last_i, last_j = -1, -1
        run[c] = r
        run_air[r] |= touches_air[c]
        for d in (0, 2):
            m = nbr[c, d]
            if m < 0:
                continue
            b = run[m]
            if b == (last_i if d == 0 else last_j):
                continue
            if d == 0:
                last_i = b
            else:
                last_j = b
            ra, rb = _root(parent, r), _root(parent, b)
            if ra != rb:  # (the larger root under the smaller)
                if ra < rb:
                    parent[rb] = ra
                else:
                    parent[ra] = rb
    first[nr] = n
    label = np.empty(n, np.int32)
    of_root = np.full(nr, -1, np.int32)
    air = np.zeros(nr, np.bool_)
    counts = np.zeros(nr, np.float64)
    ncomp = 0
    for r in range(nr):  # (run r's root is a run <= r: met first at its own turn)
        root = _root(parent, r)
        q = of_root[root]
        if q < 0:
            q = of_root[root] = ncomp
            ncomp += 1
        air[q] |= run_air[r]
        counts[q] += first[r + 1] - first[r]
        label[first[r]:first[r + 1]] = q
    return label, air[:ncomp].copy(), counts[:ncomp].copy()


@njit(cache=True)
def _components_dfs(nbr, touches_air):
    """``_components``' labels and AIR contact (no counts) by a depth-first search from each
    unlabelled cell in order (the kernel before 2026-12-24, kept as the reference of its
    test)."""
    n = nbr.shape[0]
    label = np.full(n, -1, np.int32)
    stack = np.empty(n, np.int32)
    has_air = []
    ncomp = 0
    for s in range(n):
        if label[s] >= 0:
            continue
        label[s] = ncomp
        top = 0
        stack[0] = s
        air = False
        while top >= 0:
            c = stack[top]
            top -= 1
            air = air or touches_air[c]
            for d in range(6):
                m = nbr[c, d]
                if m >= 0 and label[m] < 0:
                    label[m] = ncomp
                    top += 1
                    stack[top] = m
        has_air.append(air)
        ncomp += 1
    out = np.empty(ncomp, np.bool_)
    for q in range(ncomp):
        out[q] = has_air[q]
    return label, out


@njit(parallel=True, cache=True)
def _divergence(u, v, w, cells, scale, out):
    """scale times each cell's face-velocity divergence (the faces' differences summed in
    the order u, v, w), through the grids' flat views at unsigned offsets (no
    wraparound checks)."""
    ny, nz = u.shape[1], u.shape[2]
    uf, vf, wf = u.reshape(-1), v.reshape(-1), w.reshape(-1)
    su, sv0, sv1, sw0, sw1 = (np.uint64(ny * nz), np.uint64((ny + 1) * nz), np.uint64(nz),
                              np.uint64(ny * (nz + 1)), np.uint64(nz + 1))
    one = np.uint64(1)
    for c in prange(cells.shape[0]):
        i, j, k = np.uint64(cells[c, 0]), np.uint64(cells[c, 1]), np.uint64(cells[c, 2])
        qu = i * su + j * np.uint64(nz) + k
        qv = i * sv0 + j * sv1 + k
        qw = i * sw0 + j * sw1 + k
        out[c] = scale * (uf[qu + su] - uf[qu] + vf[qv + sv1] - vf[qv]
                          + wf[qw + one] - wf[qw])


@njit(parallel=True, cache=True)
def _volume_source(source, cells, density, touches_air, stiffness):
    """source = stiffness * (f - 1), f the particles' volume fraction (d_hat -= source):
    overfull cells (f > 1) then expand and, inside the liquid, underfull ones contract.
    Cells at the surface are underfull by nature (partly filled): only their excess
    counts. (The grid through its flat view at unsigned offsets.)"""
    ny, nz = density.shape[1], density.shape[2]
    df = density.reshape(-1)
    for c in prange(cells.shape[0]):
        q = (np.uint64(cells[c, 0]) * np.uint64(ny) + np.uint64(cells[c, 1])) * np.uint64(nz) \
            + np.uint64(cells[c, 2])
        e = df[q] - 1.0
        source[c] = stiffness * e if (e > 0.0 or not touches_air[c]) else 0.0


@njit(inline="always", cache=True)
def laplacian_at(p, c, nbr, diag):
    """(L p)_c = sum_{FLUID n} p_n - diag_c p_c (AIR neighbours enter through diag_c)."""
    s = -diag[c] * p[c]
    for d in range(6):
        m = nbr[c, d]
        if m >= 0:
            s += p[m]
    return s


@njit(parallel=True, cache=True)
def apply_laplacian(p, nbr, diag, out):
    """out = L p over every FLUID cell."""
    for c in prange(p.shape[0]):
        out[c] = laplacian_at(p, c, nbr, diag)


@njit(parallel=True, cache=True)
def norm2(x):
    """Euclidean norm without BLAS (OpenBLAS threads would fight numba's on few cores)."""
    s = 0.0
    for i in prange(x.shape[0]):
        s += x[i] * x[i]
    return np.sqrt(s)


@njit(parallel=True, cache=True)
def residual_norm(d, p, nbr, diag):
    """||d - L p||_2, fused."""
    s = 0.0
    for c in prange(p.shape[0]):
        r = d[c] - laplacian_at(p, c, nbr, diag)
        s += r * r
    return np.sqrt(s)


@njit(parallel=True, cache=True)
def _face_changes(p, nbr, diag, out):
    for c in prange(p.shape[0]):
        m = 0.0
        nf = 0
        for d in range(6):
            n = nbr[c, d]
            if n >= 0:
                nf += 1
                a = abs(p[n] - p[c])
                if a > m:
                    m = a
        air = diag[c] - nf  # the cell's summed AIR coupling (1 or 1/theta per AIR face)
        if air > 1e-12:
            a = abs(p[c]) * air
            if a > m:
                m = a
        out[c] = m


def max_face_change(p, nbr, diag) -> float:
    """An upper bound of the largest change p_hat makes to a face velocity, in cells per
    step (u -= (dx/dt) grad p_hat, so a FLUID-FLUID face changes by |p_n - p_c| and an
    AIR face by |p_c| / theta, bounded here by |p_c| times the cell's summed AIR
    coupling). PCG's solutions of the s13 data stay below 1 (0.83 at the largest impact
    sampled); a prediction far beyond that blows the next step's CFL up."""
    if not len(p):
        return 0.0
    out = np.empty(len(p))
    _face_changes(np.asarray(p, np.float64), nbr, diag, out)
    return float(out.max())


@njit(cache=True)
def conserve_region_volume(p, d, nbr, diag, label, singular, counts, surface=False):
    """Make each AIR-touching region's summed residual zero, in place; returns per region
    the constant added (``surface=False``) or each surface cell's flux change (True).

    Summed over a FLUID region, d - L p is the net flux through its free surface (the
    interior fluxes cancel, SOLID faces carry none), i.e. the volume a step would gain
    or lose beyond what d asks for. Raising p_c by delta_c changes that sum by
    delta_c * a_c, a_c the cell's AIR coupling (diag minus its FLUID-neighbour count,
    ghost terms 1/theta included), and the flux through its AIR faces by as much.

    ``surface=False`` (solver.mass_fix=true or shift): one constant c_r = -R_r / A_r
    over the region (A_r = sum a_c): interior gradients untouched, but each AIR face's
    flux changes by c_r / theta, so most of the correction leaves through the faces where
    the surface nearly meets a cell centre (1/theta up to 100 per face).
    ``surface=True`` (solver.mass_fix=surface): each of the region's N_r surface cells
    (a_c > 0) gets delta_c = phi_r / a_c with phi_r = -R_r / N_r, so every surface cell
    passes the same flux change and no face more than |phi_r|; interior cells untouched.
    Measured in the loop (README, issue 13), the surface mode is the worse of the two on
    every scene: the blow-ups of the shift mode with the volume correction on do not come
    from its 1/theta faces.

    Closed regions (no AIR) cannot leak; their p gets zero mean. One pass over the
    cells and a pass over the regions."""
    nr = singular.shape[0]
    res = np.zeros(nr)
    air = np.zeros(nr)
    nsurf = np.zeros(nr)
    mean = np.zeros(nr)
    coupling = np.empty(p.shape[0])  # a_c
    for c in range(p.shape[0]):
        q = label[c]
        lap = -diag[c] * p[c]
        k = 0
        for m in range(6):
            n = nbr[c, m]
            if n >= 0:
                lap += p[n]
                k += 1
        res[q] += d[c] - lap
        a = diag[c] - k
        coupling[c] = a
        air[q] += a
        if a > 0.5:  # an AIR face couples by 1/theta >= 1
            nsurf[q] += 1
        mean[q] += p[c]
    shift = np.zeros(nr)
    for q in range(nr):
        if singular[q]:
            shift[q] = -mean[q] / counts[q]
        elif surface and nsurf[q] > 0:
            shift[q] = -res[q] / nsurf[q]
        elif air[q] > 0:
            shift[q] = -res[q] / air[q]
    for c in range(p.shape[0]):
        q = label[c]
        if surface and not singular[q]:
            if coupling[c] > 0.5:
                p[c] += shift[q] / coupling[c]
        else:
            p[c] += shift[q]
    return shift


@njit(cache=True)
def project_out_mean(x, label, singular, counts):
    """Remove the mean of x over every singular (air-free) region, in place."""
    nc = singular.shape[0]
    sums = np.zeros(nc)
    for c in range(x.shape[0]):
        sums[label[c]] += x[c]
    for c in range(x.shape[0]):
        q = label[c]
        if singular[q]:
            x[c] -= sums[q] / counts[q]


@njit(inline="always", cache=True)
def _gradient_at_face(vel, axis, i, j, k, n, p_grid_index, p, lo, scale, flags, open_mask,
                      phi, ghost, theta_min, assign=False):
    """One face of ``_apply_gradient``: u -= scale * (p_right - p_left) at face (i, j, k)
    of the axis, where the face lies between two non-solid cells, one FLUID. ``assign``:
    the face was zero (u = 0 - scale * (...), the same number), and every other face
    visited becomes 0 (the solid and closed-wall faces the difference skips)."""
    idx = i if axis == 0 else (j if axis == 1 else k)
    # left cell
    li = i - 1 if axis == 0 else i
    lj = j - 1 if axis == 1 else j
    lk = k - 1 if axis == 2 else k
    pl = 0.0
    lf = False
    inside_l = idx > 0
    if idx == 0:
        if open_mask[2 * axis] == 0:
            if assign:
                vel[i, j, k] = 0.0
            return
    else:
        f = flags[li, lj, lk]
        if f == SOLID:
            if assign:
                vel[i, j, k] = 0.0
            return
        if f == FLUID:
            lf = True
            pl = p[p_grid_index[li - lo[0], lj - lo[1], lk - lo[2]]]
    pr = 0.0
    rf = False
    inside_r = idx < n
    if idx == n:
        if open_mask[2 * axis + 1] == 0:
            if assign:
                vel[i, j, k] = 0.0
            return
    else:
        f = flags[i, j, k]
        if f == SOLID:
            if assign:
                vel[i, j, k] = 0.0
            return
        if f == FLUID:
            rf = True
            pr = p[p_grid_index[i - lo[0], j - lo[1], k - lo[2]]]
    if not (lf or rf):
        if assign:
            vel[i, j, k] = 0.0
        return
    if ghost and lf != rf and inside_l and inside_r:
        if lf:  # AIR on the right
            pr = pl * (1.0 - 1.0 / ghost_theta(phi[li, lj, lk], phi[i, j, k], theta_min))
        else:
            pl = pr * (1.0 - 1.0 / ghost_theta(phi[i, j, k], phi[li, lj, lk], theta_min))
    vel[i, j, k] = (0.0 if assign else vel[i, j, k]) - scale * (pr - pl)


@njit(parallel=True, cache=True)
def _apply_gradient(vel, axis, p_grid_index, p, lo, scale, flags, open_mask, phi, theta_min):
    """u -= scale * (p_right - p_left) on faces between two non-solid cells, one FLUID. An
    AIR side holds 0, or with ``phi`` (non-empty: the ghost-fluid condition) the ghost
    value p_c (1 - 1/theta) of the rows of the system. Every face of the box: the
    reference for ``_apply_gradient_fluid``."""
    n = flags.shape[axis]
    bx, by, bz = p_grid_index.shape
    ghost = phi.size > 0
    i1 = lo[0] + bx + (1 if axis == 0 else 0)
    j1 = lo[1] + by + (1 if axis == 1 else 0)
    k1 = lo[2] + bz + (1 if axis == 2 else 0)
    for i in prange(lo[0], i1):
        for j in range(lo[1], j1):
            for k in range(lo[2], k1):
                _gradient_at_face(vel, axis, i, j, k, n, p_grid_index, p, lo, scale, flags,
                                  open_mask, phi, ghost, theta_min)


@njit(inline="always", cache=True)
def _cell_faces(vel, vf, s0, s1, axis, c, i, j, k, n, nbr, p_grid_index, p, lo, scale, flags,
                open_mask, phi, ghost, theta_min, assign=False):
    """FLUID cell c's faces of ``_apply_gradient_fluid`` on one axis: its low face, and its
    high face where the cell beyond is not FLUID. The plain difference through the flat
    view vf (strides s0, s1, 1) at an unsigned offset; the others through the box loop's
    face. ``assign``: as ``_gradient_at_face``'s."""
    left = nbr[c, 2 * axis]
    if left >= 0:
        q = np.uint64(i) * s0 + np.uint64(j) * s1 + np.uint64(k)
        vf[q] = (0.0 if assign else vf[q]) - scale * (p[c] - p[left])
    else:
        _gradient_at_face(vel, axis, i, j, k, n, p_grid_index, p, lo, scale, flags,
                          open_mask, phi, ghost, theta_min, assign)
    if nbr[c, 2 * axis + 1] < 0:
        hi_i = i + 1 if axis == 0 else i
        hi_j = j + 1 if axis == 1 else j
        hi_k = k + 1 if axis == 2 else k
        _gradient_at_face(vel, axis, hi_i, hi_j, hi_k, n, p_grid_index, p, lo, scale,
                          flags, open_mask, phi, ghost, theta_min, assign)


@njit(parallel=True, cache=True)
def _apply_gradient_fluid(vel, axis, cells, nbr, p_grid_index, p, lo, scale, flags, open_mask,
                          phi, theta_min):
    """``_apply_gradient`` visiting the FLUID cells only (a face it changes has a FLUID
    side): each cell takes its low face on the axis, and its high face where the cell
    beyond is not FLUID (else that cell's low face). A face between two FLUID cells
    (``nbr``) is the plain difference; the others (walls, obstacles, open sides, the
    surface) go through the box loop's face. Every face once, the same arithmetic: the
    same velocities, 5x faster than the box loop here. (vel C-ordered.)"""
    n = flags.shape[axis]
    ghost = phi.size > 0
    vf = vel.reshape(-1)
    s0, s1 = np.uint64(vel.shape[1] * vel.shape[2]), np.uint64(vel.shape[2])
    for c in prange(cells.shape[0]):
        _cell_faces(vel, vf, s0, s1, axis, c, cells[c, 0], cells[c, 1], cells[c, 2], n, nbr,
                    p_grid_index, p, lo, scale, flags, open_mask, phi, ghost, theta_min)


@njit(parallel=True, cache=True)
def _apply_gradient_cells(u, v, w, cells, nbr, p_grid_index, p, lo, scale, flags, open_mask,
                          phi, theta_min, assign=False):
    """``_apply_gradient_fluid`` on the three face grids in one pass over the FLUID cells
    (one launch, the cells and their pressures read once; each grid's faces as its own
    call changes them). (u, v, w C-ordered.) ``assign``: every face of a FLUID cell
    written as if it had been zero (``_gradient_at_face``), whatever it held."""
    ghost = phi.size > 0
    uf, vf, wf = u.reshape(-1), v.reshape(-1), w.reshape(-1)
    su0, su1 = np.uint64(u.shape[1] * u.shape[2]), np.uint64(u.shape[2])
    sv0, sv1 = np.uint64(v.shape[1] * v.shape[2]), np.uint64(v.shape[2])
    sw0, sw1 = np.uint64(w.shape[1] * w.shape[2]), np.uint64(w.shape[2])
    nx, ny, nz = flags.shape
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        _cell_faces(u, uf, su0, su1, 0, c, i, j, k, nx, nbr, p_grid_index, p, lo, scale,
                    flags, open_mask, phi, ghost, theta_min, assign)
        _cell_faces(v, vf, sv0, sv1, 1, c, i, j, k, ny, nbr, p_grid_index, p, lo, scale,
                    flags, open_mask, phi, ghost, theta_min, assign)
        _cell_faces(w, wf, sw0, sw1, 2, c, i, j, k, nz, nbr, p_grid_index, p, lo, scale,
                    flags, open_mask, phi, ghost, theta_min, assign)


@njit(parallel=True, cache=True)
def scatter_to_grid(x, cells, out):
    for c in prange(cells.shape[0]):
        out[cells[c, 0], cells[c, 1], cells[c, 2]] = x[c]


@njit(parallel=True, cache=True)
def scale_at_cells(grid, cells, factor):
    """grid *= factor at the cells (n, 3) alone (where the grid may be nonzero)."""
    for c in prange(cells.shape[0]):
        grid[cells[c, 0], cells[c, 1], cells[c, 2]] *= factor


@njit(parallel=True, cache=True)
def rescatter_to_grid(x, cells, old_cells, out):
    """``out``, zero but at ``old_cells``, becomes x at ``cells`` and zero elsewhere: the
    old cells zeroed, then the scatter (``to_grid`` into a kept grid, with no new grid)."""
    for c in prange(old_cells.shape[0]):
        out[old_cells[c, 0], old_cells[c, 1], old_cells[c, 2]] = 0.0
    for c in prange(cells.shape[0]):
        out[cells[c, 0], cells[c, 1], cells[c, 2]] = x[c]


@njit(parallel=True, cache=True)
def gather_from_grid(grid, cells, out):
    for c in prange(cells.shape[0]):
        out[c] = grid[cells[c, 0], cells[c, 1], cells[c, 2]]


def mass_fix_mode(value) -> str | None:
    """``solver.mass_fix``: false/off (None), true (the shift mode) or a mode name."""
    if value is None or value is False or str(value).lower() in ("false", "off", "none"):
        return None
    if value is True or str(value).lower() == "true":
        return MASS_FIX_MODES[0]  # shift
    if value in MASS_FIX_MODES:
        return str(value)
    raise ConfigError("solver.mass_fix", value, f"false, true or one of {MASS_FIX_MODES}")


@dataclass
class PoissonSystem:
    """One step's pressure system over the FLUID cells, plus what a solver asked for.

    d_hat, diag, nbr are per FLUID cell; ``extras`` holds grid fields (p_prev,
    phi, u_star, u_prev; dimensionless) only when the solver's ``needs`` name them.
    """

    flags: np.ndarray  # uint8 (nx, ny, nz)
    lo: np.ndarray  # active box of cells [lo, hi)
    hi: np.ndarray
    cells: np.ndarray  # (n, 3) int32, C order
    index: np.ndarray  # box-local int32, -1 where not FLUID
    nbr: np.ndarray  # (n, 6) int32, FLUID neighbour or -1
    diag: np.ndarray  # (n,) float64: k_c plus the ghost-fluid terms
    d_hat: np.ndarray  # (n,) dt * div(u*) (minus the volume source), singular regions zero-mean
    label: np.ndarray  # (n,) region of each cell
    singular: np.ndarray  # (regions,) bool: region touches no AIR
    counts: np.ndarray  # (regions,) cells per region
    dt: float
    dx: float
    rho: float
    extras: dict = field(default_factory=dict)
    frame: int = 0  # frames completed before this step (the NN solver's warm-up counts them)
    # phi_hat on the grid behind the ghost-fluid terms of diag (the face gradients need
    # the same); empty for the cell-centred condition
    ghost_phi: np.ndarray = field(default_factory=lambda: NO_PHI)
    theta_min: float = THETA_MIN
    # the volume correction's share of d_hat (d_hat = dt div u* - source): an exact
    # projection leaves dt div u = source (divergence_error); empty when it is off
    source: np.ndarray = field(default_factory=lambda: NO_SOURCE)
    # the same source when the correction moves the particles instead
    # (sim.volume_mode=position): d_hat keeps no share of it; the simulator solves for the
    # particles' displacement with it (Simulation._volume_displacement). Empty otherwise
    position_source: np.ndarray = field(default_factory=lambda: NO_SOURCE)
    # the simulator's own grids at assembly (not crops, not copies): p_prev, phi, flags,
    # u (the three face grids of u*) and u_old (before the forces); solvers that build
    # their input in place read them (the NN solver's features). None for stored frames
    live: dict | None = None
    gravity: float = 9.81  # m/s^2, the step's (the network's gravity units read it)

    @property
    def n(self) -> int:
        return int(self.cells.shape[0])

    def detached(self) -> PoissonSystem:
        """A copy that later steps cannot change: ``flags``, the extras and ``live`` are
        views of the simulation's grids (a bench that keeps systems must keep these)."""
        return replace(self, flags=self.flags.copy(), ghost_phi=self.ghost_phi.copy(),
                       extras={k: np.array(v, copy=True) for k, v in self.extras.items()},
                       live=self.live_copy())

    def live_copy(self) -> dict | None:
        """Copies of the ``live`` grids (None without them)."""
        if self.live is None:
            return None
        return {k: ([a.copy() for a in v] if isinstance(v, (list, tuple))
                    else np.array(v, copy=True)) for k, v in self.live.items()}

    @property
    def has_singular(self) -> bool:
        return bool(self.singular.any())

    def laplacian(self, p: np.ndarray) -> np.ndarray:
        out = np.empty_like(p)
        apply_laplacian(p, self.nbr, self.diag, out)
        return out

    def conserve_volume(self, p: np.ndarray, mode: str = "shift") -> np.ndarray:
        """``conserve_region_volume`` on p (per FLUID cell, float64), in place: ``mode``
        shift (one constant per region) or surface (each surface cell passes the same flux
        change); returns each region's shift."""
        if mode not in MASS_FIX_MODES:
            raise ValueError(f"mass fix mode {mode!r}: one of {MASS_FIX_MODES}")
        return conserve_region_volume(p, self.d_hat, self.nbr, self.diag, self.label,
                                      self.singular, self.counts, mode == "surface")

    def max_face_change(self, p: np.ndarray) -> float:
        """:func:`max_face_change` of p on this system (cells per step)."""
        return max_face_change(p, self.nbr, self.diag)

    def relative_residual(self, p: np.ndarray) -> float:
        """||d_hat - L p|| / ||d_hat|| (0 when d_hat is zero and p solves it)."""
        nd = float(norm2(self.d_hat))
        nr = float(residual_norm(self.d_hat, p, self.nbr, self.diag))
        return nr / nd if nd > 0 else (0.0 if nr == 0 else np.inf)

    def to_grid(self, p: np.ndarray) -> np.ndarray:
        out = np.zeros(self.flags.shape)
        scatter_to_grid(p, self.cells, out)
        return out

    def to_box(self, x: np.ndarray) -> np.ndarray:
        """A per-cell vector as an array over the active box (0 outside FLUID cells)."""
        out = np.zeros(self.index.shape)
        c = self.cells - self.lo.astype(np.int32)
        out[c[:, 0], c[:, 1], c[:, 2]] = x
        return out

    def box_fields(self) -> dict:
        """The raw fields of DESIGN.md's frame record over the active box: flags, div
        (d_hat) and the extras the system carries (p_prev, phi, u_star, u_prev). The frame
        record and the NN solver's features both read them from here."""
        sl = tuple(slice(int(a), int(b)) for a, b in zip(self.lo, self.hi))
        return {"flags": self.flags[sl], "div": self.to_box(self.d_hat), **self.extras}

    def from_grid(self, grid: np.ndarray) -> np.ndarray:
        out = np.empty(self.n)
        gather_from_grid(grid, self.cells, out)
        return out

    def matrix_csr(self):
        """A = -L as CSR arrays (data, indices, indptr): SPD where every region has AIR."""
        n = self.n
        rows = [np.arange(n)]
        cols = [np.arange(n)]
        vals = [self.diag.astype(np.float64)]
        for d in range(6):
            m = self.nbr[:, d]
            ok = m >= 0
            rows.append(np.nonzero(ok)[0])
            cols.append(m[ok])
            vals.append(-np.ones(int(ok.sum())))
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        v = np.concatenate(vals)
        order = np.lexsort((c, r))
        r, c, v = r[order], c[order], v[order]
        indptr = np.zeros(n + 1, np.int64)
        np.add.at(indptr, r + 1, 1)
        return v, c.astype(np.int64), np.cumsum(indptr)


# serial builds of the assembly's parallel kernels, for a task of a parallel region
# (``assemble_task``; prange runs as range: the same numbers per cell). Not cached on their
# own: the caller's cache holds their code.
_neighbours_serial = njit(_neighbours.py_func)
_divergence_serial = njit(_divergence.py_func)
_volume_source_serial = njit(_volume_source.py_func)


@njit(cache=True)
def assemble_task(flags, cells, index, lo, open_mask, u, v, w, dt_dx, phi, theta_min,
                  density, stiffness, nbr, diag, touches_air, d_hat, source, label, singular,
                  counts, meta):
    """``assemble``'s work after the numbering (``cells``, ``index``: its
    ``_number_fluid_cells``) on the calling thread, into the caller's buffers, for the
    position mode (``volume_mode="position"``; ``stiffness`` 0: no source): nbr, diag,
    touches_air, d_hat and source (n each; source the position source), label (n), and
    the regions' singular and counts flags in their first meta[0] entries (n room);
    meta[1] = 1 where some region is singular, meta[2] = 1 where the source is nonzero
    somewhere. The same numbers as ``assemble`` (its kernels, serial)."""
    _neighbours_serial(flags, cells, index, lo, open_mask, nbr, diag, touches_air, phi,
                       theta_min)
    lab, has_air, cnt = _components(nbr, touches_air)
    m = has_air.shape[0]
    meta[0] = m
    any_singular = False
    for q in range(m):
        singular[q] = not has_air[q]
        counts[q] = cnt[q]
        any_singular |= singular[q]
    label[:] = lab
    meta[1] = 1 if any_singular else 0
    _divergence_serial(u, v, w, cells, dt_dx, d_hat)
    has_source = False
    if stiffness > 0:
        _volume_source_serial(source, cells, density, touches_air, stiffness)
        if any_singular:
            project_out_mean(d_hat, label, singular[:m], counts[:m])
            project_out_mean(source, label, singular[:m], counts[:m])
        for c in range(source.shape[0]):
            if source[c] != 0.0:
                has_source = True
                break
    elif any_singular:
        project_out_mean(d_hat, label, singular[:m], counts[:m])
    meta[2] = 1 if has_source else 0


def _c_order(*grids):
    """The grids as C-ordered arrays (themselves where they are: the kernels read flat
    views)."""
    return tuple(np.ascontiguousarray(g) for g in grids)


def assemble(flags, lo, hi, open_mask, u, v, w, dt, dx, rho, phi=None,
             theta_min=THETA_MIN, density=None, stiffness=0.0,
             volume_mode="velocity") -> PoissonSystem:
    """Number the FLUID cells of the box, find their neighbours and regions, and take
    d_hat = dt * div(u*) from the face velocities (m/s). ``phi`` (phi_hat on the grid)
    selects the ghost-fluid free surface; None, the cell-centred one. ``density`` (the
    particles' volume fraction on the grid) with ``stiffness`` > 0 adds the volume
    correction's source to d_hat (it changes the right-hand side only); with
    ``volume_mode`` position, the source is kept apart as ``position_source`` instead and
    d_hat is the velocity's alone."""
    ghost_phi = NO_PHI if phi is None else np.ascontiguousarray(phi, np.float64)
    lo = np.asarray(lo, np.int64)
    hi = np.asarray(hi, np.int64)
    index = np.empty(tuple(np.maximum(hi - lo, 0)), np.int32)
    cells = _number_fluid_cells(np.ascontiguousarray(flags), lo, hi, index)
    n = cells.shape[0]
    nbr = np.empty((n, 6), np.int32)
    diag = np.empty(n)
    touches_air = np.empty(n, np.bool_)
    _neighbours(flags, cells, index, lo, open_mask, nbr, diag, touches_air, ghost_phi,
                float(theta_min))
    label, has_air, counts = _components(nbr, touches_air)
    singular = ~has_air
    d_hat = np.empty(n)
    _divergence(*_c_order(u, v, w), cells, dt / dx, d_hat)
    source = NO_SOURCE
    if density is not None and stiffness > 0:
        source = np.empty(n)
        _volume_source(source, cells, np.ascontiguousarray(density), touches_air,
                       float(stiffness))
        if volume_mode == "velocity":
            d_hat -= source
    if singular.any():
        project_out_mean(d_hat, label, singular, counts)
        if source.shape[0]:  # what the projection then asks of the divergence
            project_out_mean(source, label, singular, counts)
    position_source = NO_SOURCE
    if volume_mode == "position":
        source, position_source = NO_SOURCE, source
    elif volume_mode != "velocity":
        raise ValueError(f"volume_mode {volume_mode!r}: velocity or position")
    return PoissonSystem(flags, lo, hi, cells, index, nbr, diag, d_hat, label, singular,
                         counts, dt, dx, rho, ghost_phi=ghost_phi, theta_min=float(theta_min),
                         source=source, position_source=position_source)


def embed_in_box(s: PoissonSystem):
    """The debug twin of a system (``sim.fluid_only: false``): every cell of its box an
    unknown, the non-FLUID ones as decoupled identity rows (p = 0), the way a solver that
    does not restrict itself to FLUID cells iterates over a masked grid. Returns the big
    system and the positions of the FLUID cells in it; the FLUID block, its ordering and
    hence its MIC(0) factor are unchanged, so the solution is the same."""
    shape = tuple(int(x) for x in np.maximum(s.hi - s.lo, 0))
    N = int(np.prod(shape))
    pos = np.ravel_multi_index(tuple((s.cells - s.lo.astype(s.cells.dtype)).T), shape)
    cells = (np.indices(shape).reshape(3, N).T + s.lo).astype(s.cells.dtype)
    nbr = np.full((N, 6), -1, np.int32)
    nbr[pos] = np.where(s.nbr >= 0, pos[np.maximum(s.nbr, 0)], -1)
    diag = np.ones(N)
    diag[pos] = s.diag
    d_hat = np.zeros(N)
    d_hat[pos] = s.d_hat
    label = np.full(N, s.singular.shape[0], s.label.dtype)
    label[pos] = s.label
    big = PoissonSystem(s.flags, s.lo, s.hi, cells,
                        np.arange(N, dtype=np.int32).reshape(shape), nbr, diag, d_hat, label,
                        np.append(s.singular, False), np.append(s.counts, float(N - s.n)),
                        s.dt, s.dx, s.rho, s.extras, s.frame, s.ghost_phi, s.theta_min)
    return big, pos


def operator_tables(flags, open_mask, diag_grid=None):
    """FLUID cells (n, 3) of an array of flags in C order, their FLUID neighbours (n, 6;
    -1 where not FLUID) and the diagonal; beyond the array's sides lies AIR where
    ``open_mask`` says so, else SOLID. The part of ``assemble`` a stored frame needs: its
    diagonal is the stored ``diag`` (ghost terms included) where given, else k_c (the
    cell-centred condition, and records made before ``diag`` was stored)."""
    lo = np.zeros(3, np.int64)
    hi = np.array(flags.shape, np.int64)
    index = np.empty(flags.shape, np.int32)
    cells = _number_fluid_cells(np.ascontiguousarray(flags), lo, hi, index)
    n = cells.shape[0]
    nbr = np.empty((n, 6), np.int32)
    diag = np.empty(n)
    touches_air = np.empty(n, np.bool_)
    _neighbours(flags, cells, index, lo, np.asarray(open_mask, np.uint8), nbr, diag, touches_air,
                NO_PHI, THETA_MIN)
    if diag_grid is not None:
        diag = np.ascontiguousarray(np.asarray(diag_grid)[cells[:, 0], cells[:, 1], cells[:, 2]],
                                    np.float64)
    return cells, nbr, diag, index, touches_air


def assemble_from_divergence(flags, d_hat_grid, open_mask, dt=1.0, dx=1.0, rho=1.0,
                             diag_grid=None):
    """The system of a stored frame record: FLUID cells of ``flags`` with their stored
    d_hat (and ``diag`` where stored); beyond the array's sides lies AIR where
    ``open_mask`` says so, else SOLID."""
    cells, nbr, diag, index, touches_air = operator_tables(flags, open_mask, diag_grid)
    lo = np.zeros(3, np.int64)
    hi = np.array(flags.shape, np.int64)
    label, has_air, counts = _components(nbr, touches_air)
    singular = ~has_air
    d_hat = np.ascontiguousarray(d_hat_grid[cells[:, 0], cells[:, 1], cells[:, 2]], np.float64)
    return PoissonSystem(flags, lo, hi, cells, index, nbr, diag, d_hat, label, singular, counts,
                         dt, dx, rho)


def apply_pressure_gradient(system: PoissonSystem, p_hat, u, v, w, open_mask):
    """u_til -= p_hat_right - p_hat_left, i.e. u -= (dx / dt) * (p_hat_r - p_hat_l) in m/s."""
    _apply_gradient_cells(u, v, w, system.cells, system.nbr, system.index, p_hat, system.lo,
                          system.dx / system.dt, system.flags, open_mask, system.ghost_phi,
                          system.theta_min)


def apply_displacement_gradient(system: PoissonSystem, q_hat, u, v, w, open_mask,
                                assign=False):
    """The position correction's face displacements (m): ``u -= dx * (q_r - q_l)``, what
    ``apply_pressure_gradient`` would move the liquid by in one step of dt, for q_hat
    solving the system with the volume source alone (sim.volume_mode=position).
    ``assign``: every face of a FLUID cell set as if (u, v, w) had been zero there (the
    solid and closed-wall ones to 0), the rest left as they are: the fast path's, whose
    extrapolation then writes every other face of the box."""
    _apply_gradient_cells(u, v, w, system.cells, system.nbr, system.index, q_hat, system.lo,
                          system.dx, system.flags, open_mask, system.ghost_phi,
                          system.theta_min, assign)


def divergence(system: PoissonSystem, u, v, w) -> np.ndarray:
    """div u (1/s) per FLUID cell of the system."""
    out = np.empty(system.n)
    _divergence(*_c_order(u, v, w), system.cells, 1.0 / system.dx, out)
    return out


def divergence_error(system: PoissonSystem, u, v, w) -> np.ndarray:
    """div u minus the divergence the projection was asked for (1/s): div u itself
    without the volume correction; with it, its source's share taken out."""
    d = divergence(system, u, v, w)
    if system.source.shape[0]:
        d -= system.source / system.dt
    return d


__all__ = ["AIR", "FLUID", "SOLID", "PoissonSystem", "assemble", "apply_pressure_gradient",
           "apply_displacement_gradient",
           "divergence", "divergence_error", "apply_laplacian", "project_out_mean"]
