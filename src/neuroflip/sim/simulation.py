"""The FLIP simulation: a thin owner of the arrays that calls one kernel per stage."""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import replace

import numba
import numpy as np

from neuroflip.sim import boundary, levelset, overlap, particles, poisson, sched, transfer
from neuroflip.sim.errors import SimulationError
from neuroflip.sim.grid import SOLID
from neuroflip.sim.scene import SceneSpec, SimParams, build_initial_state, resolve_volume_mode
from neuroflip.sim.solvers import PCGSolver, PressureSolver, SolveResult

# Stages that move particles (the ones the thread-scaling benchmark reports).
PARTICLE_STAGES = ("p2g", "g2p", "advect", "g2p_advect")

RECORD_FIELDS = frozenset({"p_prev", "phi", "u_star", "u_prev"})

# the fast path gathers the particle arrays into cell order every this many steps, or
# sooner where the particles have moved too far for the last order's chunks (between
# sorts particles move less than a cell a step: the arrays stay nearly sorted, and P2G
# splats them in storage order, in the index ranges of the last sort's chunks)
REORDER_EVERY = 4
# the least width, in x-slabs, of those chunks: two colours of chunks write apart while
# the particles of two chunks of one colour stay three slabs apart, so chunks of four
# slabs let the particles at their ends move a slab towards each other
CHUNK_SLABS = 4


def cell_centred_box(u, v, w, lo, hi, scale):
    """(3, bx, by, bz) face-averaged velocity over the box [lo, hi), times scale
    (dt/dx gives u_til, the velocity as a Courant number)."""
    (i0, j0, k0), (i1, j1, k1) = lo, hi
    return np.stack([
        0.5 * (u[i0 + 1:i1 + 1, j0:j1, k0:k1] + u[i0:i1, j0:j1, k0:k1]),
        0.5 * (v[i0:i1, j0 + 1:j1 + 1, k0:k1] + v[i0:i1, j0:j1, k0:k1]),
        0.5 * (w[i0:i1, j0:j1, k0 + 1:k1 + 1] + w[i0:i1, j0:j1, k0:k1]),
    ]) * scale


class _StageTimer:
    """``Simulation._timed``'s context: a plain class (a generator-based context manager
    cost ~5 us a use in the step's eleven timed blocks)."""

    __slots__ = ("ms", "stage", "t0")

    def __init__(self, ms, stage):
        self.ms, self.stage = ms, stage

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, kind, value, tb):
        if kind is None:  # (as the generator's: a block that raised adds nothing)
            self.ms[self.stage] += (time.perf_counter() - self.t0) * 1e3
        return False


class Simulation:
    """FLIP on a MAC grid with a pluggable pressure solver.

    ``capture`` names extra fields (of RECORD_FIELDS) that every system should carry
    beyond what the solver needs (data generation asks for all of them).
    """

    def __init__(self, spec: SceneSpec, params: SimParams, solver: PressureSolver,
                 mesh_loader=None, array_loader=None, capture=frozenset()):
        self.spec, self.params, self.solver = spec, params, solver
        init = build_initial_state(spec, params.seed, mesh_loader, array_loader, params.jitter,
                                   params.surface_band)
        self.init = init
        self.grid = g = init.grid
        self.dx = g.dx
        self.extent = g.extent
        self.open_mask = g.open_mask
        self.pos = init.positions
        self.vel = init.velocities
        self.solid = init.solid
        self.has_obstacles = bool(init.solid.any())
        self.base_flags = (init.solid * SOLID).astype(np.uint8)
        self.flags = self.base_flags.copy()
        shape = g.shape
        self.u = [np.zeros(g.face_shape(a)) for a in range(3)]
        self.valid = [np.zeros(g.face_shape(a), np.uint8) for a in range(3)]
        self.density = np.zeros(shape)
        self.count = np.zeros(shape, np.int32)
        self._phi = np.full(shape, float(params.band))
        # the level set's distances beyond the surface cells are read by no stage of the
        # step: only the network's inputs (a solver with reads_phi, the liquid's side), a
        # frame record (capture "phi") and readers of the ``phi`` property between steps
        # (meshes, renders, benches) use them. The fast path's step sweeps what the first
        # two need (``phi_sweep``) and ``phi`` sweeps the rest when it is read.
        self._phi_pending = False
        # the last solve's pressure on the grid (kept from step to step: nonzero only at
        # the cells of ``_p_cells``, the last system's FLUID cells)
        self.p_prev = np.zeros(shape)
        self._p_cells = np.zeros((0, 3), np.int32)
        self.dt_prev = None
        self.solid_sdf = (levelset.solid_distance(init.solid, params.band) * self.dx
                          if self.has_obstacles else None)
        self.layers = int(math.ceil(params.cfl)) + 2
        self.lo = np.zeros(3, np.int64)
        self.hi = np.zeros(3, np.int64)
        self.capture = frozenset(capture) | frozenset(getattr(solver, "needs", ()))
        # what each step sweeps of phi: True every distance, "inside" the liquid's side
        # only (a network's inputs: phi at FLUID cells and their neighbours), False the
        # surface cells only (``Simulation.phi`` sweeps the rest when it is read)
        reads = getattr(solver, "reads_phi", True)
        self.phi_sweep = (True if "phi" in self.capture or reads is True else
                          "inside" if reads == "inside" else False)
        # the fast path fills the faces beyond the liquid before the projection only where
        # a frame record reads them (u_star, u_prev over the box): every other reader of
        # those velocities (G2P's u_old, at the particles P2G splatted from; the
        # divergence and the network's inputs, at FLUID cells' faces; the projection and
        # the extrapolation after it, from the FLUID faces) reads faces P2G gave a weight,
        # but for a corner weight below P2G's 1e-9 (``_extrapolate_first``)
        self._extrapolate_first = (params.kernels != "fast"
                                   or not self.capture.isdisjoint(("u_star", "u_prev")))
        self.time = 0.0
        self.frame = 0
        self.steps = 0
        self.removed_particles = 0
        self.unconverged_steps = 0  # solves that stopped above their tolerance
        self.stage_ms = defaultdict(float)
        self.fast = params.kernels == "fast"
        # sim.volume_mode with auto resolved for this solver (velocity | position)
        self.volume_mode = resolve_volume_mode(params.volume_mode,
                                               bool(getattr(solver, "exact", False)))
        # the fast path's particle order: every particle's cell (transfer.cell_key) and the
        # particles' (min, max), both written by the fused G2P + advection (the cells only
        # where the next P2G sorts: ``_keys_fresh`` says whether they are the particles'
        # cells now); spare (pos, vel, key) buffers for the reorder
        self._shape = np.asarray(self.grid.shape, np.int64)  # (the kernels' grid shape)
        self._key = np.empty(self.pos.shape[0], np.int64)
        transfer.cell_keys(self.pos, self.dx, self._shape, self._key)
        self._keys_fresh = True
        self._bounds = None
        self._chunk_bounds = None  # the fused G2P's bounds per piece of P2G's chunks
        self._spare = None
        self.reorder_every = REORDER_EVERY
        self._cuts = None  # the particle ranges of the last sort's chunks (p2g_chunks)
        self._since_sort = 0
        self._splat = transfer.SplatBuffers()
        self._u_old = None
        self._disp = None  # the position correction's face displacements and masks
        self._disp_valid = None
        self._volume_solver = None
        self._q_cells = np.zeros((0, 3), np.int32)  # the cells the last potential went to
        self._pending_sweep = None  # sim.overlap: the level set's inside sweep, left for later
        self._volume_started = None  # sim.overlap: the position solve's factor and first pass
        self.last_system = None
        self.snapshot_live = False  # keep copies of each system's live grids (benches)
        self.last_result = None
        self._transfer_to_grid()
        self._build_level_set()
        self.volume0 = self.volume()

    # ------------------------------------------------------------ helpers
    def _overlap(self):
        """sim.overlap: whether the step runs the level set's inside sweep beside the
        position solve's factor and first pass (sim/overlap.py). auto: where numba runs
        two threads (on more, each piece's own parallel loops win), on: any count; both
        need the position correction, and a threading layer that takes parallel calls
        inside a parallel region (omp, tbb; workqueue aborts on them)."""
        mode = self.params.overlap
        if mode == "off" or self.volume_mode != "position" or not self.params.volume_correction:
            return False
        if mode == "auto" and numba.get_num_threads() != 2:
            return False
        try:
            return numba.threading_layer() in ("omp", "tbb")
        except ValueError:  # (no parallel region has run yet)
            return False

    @property
    def phi(self):
        """phi_hat (cells, negative inside the liquid) of the last step: the distances out
        to ``band`` (swept now, the first time they are read after a step that built the
        surface cells only)."""
        if self._phi_pending:
            self._phi_pending = False
            p = self.params
            levelset.liquid_level_set_into(self._phi, self.density, self.lo, self.hi, p.band,
                                           p.surface_fit, p.thin_sheets)
        return self._phi

    @phi.setter
    def phi(self, value):
        self._phi = value
        self._phi_pending = False

    def _timed(self, stage):
        """``with self._timed(stage):`` adds the block's wall time to ``stage_ms[stage]``."""
        return _StageTimer(self.stage_ms, stage)

    def _update_box(self):
        old_lo, old_hi = self.lo, self.hi
        if self.params.active_region:
            self.lo, self.hi = particles.active_box(self.pos, self.grid.shape, self.dx,
                                                    self.layers + 2, self._bounds)
        else:
            self.lo, self.hi = np.zeros(3, np.int64), np.array(self.grid.shape, np.int64)
        if self.fast:  # the new box is overwritten by the stages; clear what lies outside
            self._clear_outside(old_lo, old_hi)
            return
        # clear what the previous box left behind
        for a in range(3):
            sl = boundary.box_slices(old_lo, old_hi, a)
            self.u[a][sl] = 0.0
            self.valid[a][sl] = 0
        sl = boundary.box_slices(old_lo, old_hi)
        self.density[sl] = 0.0
        self.count[sl] = 0
        self._phi[sl] = self.params.band
        self.flags[sl] = self.base_flags[sl]

    def _clear_outside(self, old_lo, old_hi):
        """Reset the grids over the old box minus the new one (the fast path's stages
        write every cell and face of the new box)."""
        if (old_lo >= self.lo).all() and (old_hi <= self.hi).all():
            return  # (the old box lies inside the new one: nothing left behind)
        for a in range(3):
            e = np.zeros(3, np.int64)
            e[a] = 1
            for lo, hi in boundary.box_difference(old_lo, old_hi + e, self.lo, self.hi + e):
                sl = tuple(slice(l, h) for l, h in zip(lo, hi))
                self.u[a][sl] = 0.0
                self.valid[a][sl] = 0
        for lo, hi in boundary.box_difference(old_lo, old_hi, self.lo, self.hi):
            sl = tuple(slice(l, h) for l, h in zip(lo, hi))
            self.density[sl] = 0.0
            self.count[sl] = 0
            self._phi[sl] = self.params.band
            self.flags[sl] = self.base_flags[sl]

    # ------------------------------------------------------------ stages
    def _transfer_to_grid(self):
        self._phi_pending = False  # (the step rebuilds phi from the new density)
        self._update_box()
        out = (*self.u, *self.valid, self.density, self.count)
        if self.fast and not self._extrapolate_first:
            # no stage reads P2G's face masks, or a face no particle reached, before the
            # extrapolation after the projection rewrites them: the reached faces alone
            out = (*self.u, None, None, None, self.density, self.count)
        if not self.fast:
            transfer.p2g(self.pos, self.vel, self.dx, self.grid.shape, self.lo, self.hi, out)
            return
        self._since_sort += 1
        bounds, self._chunk_bounds = self._chunk_bounds, None
        if not self._sort_due(self._since_sort):
            slabs = None if bounds is None else transfer.chunk_slabs_from_bounds(
                *bounds, self.dx, self.grid.shape[0], self.lo)
            if slabs is None:  # (the check reads the cells)
                self._ensure_keys()
            if transfer.p2g_chunks(self.pos, self.vel, self._key, self._cuts, self.dx,
                                   self.grid.shape, self.lo, self.hi, out,
                                   buffers=self._splat, slabs=slabs):
                return  # (no sort: the last one's chunks still write apart)
        # put the arrays in cell order, so that every particle loop reads the grid in order
        self._ensure_keys()  # (a sort the last G2P did not foresee: p2g_chunks refused)
        start, order = transfer.cell_order(self._key, self.lo, self.hi)
        if self._spare is None or self._spare[0].shape != self.pos.shape:
            self._spare = (np.empty_like(self.pos), np.empty_like(self.vel),
                           np.empty_like(self._key))
        pos, vel, key = self._spare
        transfer.gather_rows(self.pos, order, pos)
        transfer.gather_rows(self.vel, order, vel)
        # (no gather of the cells: no stage reads them before the next G2P writes them)
        self._spare = (self.pos, self.vel, self._key)
        self.pos, self.vel, self._key = pos, vel, key
        self._keys_fresh = False
        bshape = self.hi - self.lo
        edges = transfer.slab_chunks(start, bshape, 8 * numba.get_num_threads(), CHUNK_SLABS)
        self._cuts = transfer.chunk_cuts(start, edges, bshape)
        self._since_sort = 0
        transfer.p2g_sorted(self.pos, self.vel, start, self.dx, self.grid.shape, self.lo,
                            self.hi, out, buffers=self._splat, edges=edges)

    def _sort_due(self, since_sort):
        """Whether P2G sorts the particles on the step ``since_sort`` steps after the last
        sort (G2P asks for the next step's, to write the cells that sort reads)."""
        return self._cuts is None or since_sort >= self.reorder_every

    def _ensure_keys(self):
        """The particles' cells into ``_key`` where the last G2P did not write them."""
        if not self._keys_fresh:
            transfer.cell_keys(self.pos, self.dx, self._shape, self._key)
            self._keys_fresh = True

    def _mark_cells(self):
        if self.fast:
            boundary.mark_box(self.flags, self.base_flags, self.count, self.lo, self.hi)
        else:
            boundary.mark_fluid(self.flags, self.count, self.lo, self.hi)

    def _build_level_set(self):
        p = self.params
        if self.fast:  # phi already holds band outside the box (_update_box)
            # sim.overlap: the inside sweep waits for the assembled system, to run beside
            # the position solve (the seeds, which the system reads, are written now)
            defer = self.phi_sweep == "inside" and self._overlap()
            pending = levelset.liquid_level_set_into(
                self._phi, self.density, self.lo, self.hi, p.band, p.surface_fit,
                p.thin_sheets, sweep=self.phi_sweep, defer=defer)
            self._pending_sweep = pending if defer else None
            self._phi_pending = self.phi_sweep is not True
        else:
            self.phi = levelset.liquid_level_set(self.density, self.lo, self.hi, p.band,
                                                 p.surface_fit, p.thin_sheets)
        # (the sign of phi, and its value at the surface cells: the same without sweeps)
        if self.params.free_surface == "ghost":
            boundary.unmark_outside(self.flags, self._phi, self.lo, self.hi)

    def _extrapolate(self, after_projection, u=None, valid=None, also=None, plus_dt=None):
        """Fill the faces beyond the liquid from the known ones; ``u``, ``valid``: other
        face fields than the velocity's (the position correction's displacement).
        ``also`` (fast path, after the projection): a second field known on the same
        faces, the displacement, filled in the same pass (as its own call would), and with
        ``plus_dt`` made u + also / plus_dt in that pass (sim.volume_path=mid)."""
        u = self.u if u is None else u
        valid = self.valid if valid is None else valid
        for a in range(3):
            if after_projection:
                boundary.fluid_face_mask(valid[a], a, self.flags, self.lo, self.hi)
            if self.fast:
                # before the projection P2G's reduction left every unreached face at zero,
                # and the marks need no reset (the mask after the projection rewrites them
                # before any read): no last pass
                boundary.extrapolate_fast(u[a], valid[a], a, self.lo, self.hi, self.layers,
                                          None if also is None else also[a],
                                          finish=after_projection, plus_dt=plus_dt)
            else:
                boundary.extrapolate(u[a], valid[a], a, self.lo, self.hi, self.layers)

    def _velocity_before_forces(self):
        """A copy of the face velocities before the forces (FLIP's u_old). The fast path
        copies the active box's faces only, into arrays kept between steps: every reader
        (G2P at the particles, the features and u_prev at FLUID cells) lies inside it."""
        if not self.fast:
            return [a.copy() for a in self.u]
        if self._u_old is None:
            self._u_old = [np.zeros_like(a) for a in self.u]
        boundary.copy_box_faces(*self.u, *self._u_old, self.lo, self.hi)
        return self._u_old

    def _enforce_boundaries(self, u=None):
        u = self.u if u is None else u
        if not self.has_obstacles:  # (the wall planes alone: one call for the three grids)
            boundary.enforce_walls(*u, self.lo, self.hi, self.open_mask, 0.0)
            return
        for a in range(3):
            boundary.enforce_solid_faces(u[a], a, self.flags, self.lo, self.hi,
                                         self.open_mask, self.has_obstacles, 0.0)

    def _apply_forces(self, dt):
        boundary.add_body_force(self.u[1], 1, self.lo, self.hi, -self.params.gravity * dt)
        m = self.spec.motion
        if m:  # the tank's frame: its acceleration appears as a body force
            w = 2.0 * math.pi / float(m["period"])
            a_tank = -float(m["amplitude"]) * w * w * math.sin(w * (self.time + 0.5 * dt))
            axis = "xyz".index(m["axis"])
            boundary.add_body_force(self.u[axis], axis, self.lo, self.hi, -a_tank * dt)

    def _build_system(self, dt, u_old):
        ghost = self.params.free_surface == "ghost"
        vc = self.params.volume_correction
        s = poisson.assemble(self.flags, self.lo, self.hi, self.open_mask, *self.u, dt,
                             self.dx, self.params.rho, phi=self._phi if ghost else None,
                             density=self.density if vc else None,
                             stiffness=self.params.volume_stiffness if vc else 0.0,
                             volume_mode=self.volume_mode)
        self._step_system(s, u_old)
        # extras are crops to the active box, which holds every FLUID cell and its
        # neighbours (but at the grid's own sides, beyond which lies SOLID or AIR)
        need = self.capture
        sl = boundary.box_slices(self.lo, self.hi)
        if "p_prev" in need:  # (a copy: the next step rewrites the grid in place)
            s.extras["p_prev"] = self.p_prev[sl].copy()
        if "phi" in need:
            s.extras["phi"] = self._phi[sl]
        if "u_star" in need:
            s.extras["u_star"] = cell_centred_box(*self.u, self.lo, self.hi, dt / self.dx)
        if "u_prev" in need:
            s.extras["u_prev"] = cell_centred_box(*u_old, self.lo, self.hi, dt / self.dx)
        return s

    def _step_system(self, s, u_old):
        """The step's own fields of its system ``s``: its frame, gravity and the live grids."""
        s.frame = self.frame
        s.gravity = float(self.params.gravity)
        s.live = {"p_prev": self.p_prev, "phi": self._phi, "flags": self.flags, "u": self.u,
                  "u_old": u_old}
        return s

    def _region_plan(self, pending, dt):
        """Where the solver's forward pass can run in the step's region with the assembly,
        the inside sweep and the position solve (``learn/step_region.py``): its plan (the
        solver's ``region_forward``), else None. The fast path with sim.overlap's sweep
        pending, the position mode, and no system a caller keeps (capture, benches'
        snapshots); the solver says whether this step's solve is its forward pass."""
        offer = getattr(self.solver, "region_forward", None)
        if (offer is None or pending is None or not self.fast or self.capture
                or self.snapshot_live or self.volume_mode != "position"
                or not self.params.fluid_only):
            return None
        return offer(self.frame, dt, self.dx, float(self.params.gravity))

    def _assemble_in_region(self, plan, pending, dt, u_old, volume_due):
        """The step's system, its network pressure handed to the solver, and the position
        solve's start (``_volume_started``), from one region (``learn/step_region.py``,
        which ``plan`` runs: the simulator does not import the network's code):
        ``poisson.assemble``'s fields (the numbering here, the rest in the region), the
        pending sweep's distances in phi. The same numbers as the stages one by one."""
        p = self.params
        ghost = p.free_surface == "ghost"
        vc = p.volume_correction
        stiffness = float(p.volume_stiffness) if vc else 0.0
        lo, hi = np.asarray(self.lo, np.int64), np.asarray(self.hi, np.int64)
        flags = np.ascontiguousarray(self.flags)
        index = np.empty(tuple(np.maximum(hi - lo, 0)), np.int32)
        cells = poisson._number_fluid_cells(flags, lo, hi, index)
        n = cells.shape[0]
        nbr = np.empty((n, 6), np.int32)
        diag, d_hat, x, negsrc, precon, work, out = (np.empty(n) for _ in range(7))
        touches_air = np.empty(n, np.bool_)
        source = np.empty(n) if stiffness > 0 else poisson.NO_SOURCE
        label = np.empty(n, np.int32)
        singular = np.empty(n, np.bool_)
        counts = np.empty(n)
        meta = np.zeros(4, np.int64)
        pp = np.empty(n, np.float32)
        r = np.empty(n, np.float32)
        sync = plan.new_sync()
        scale_out = np.zeros(1)
        ghost_phi = np.ascontiguousarray(self._phi, np.float64) if ghost else poisson.NO_PHI
        position = bool(volume_due) and stiffness > 0
        self._ensure_volume()
        vs = self._volume_solver
        it = np.zeros(1, np.int64)
        done = np.zeros(1, np.uint8)
        u, v, w = poisson._c_order(*self.u)
        dist, state, dirty, rlo, rhi, band = pending.arrays
        density = np.ascontiguousarray(self.density) if vc else self.density
        plan.run((
            dist, state, dirty, rlo, rhi, band, pending.lo, pending.ind,
            flags, cells, index, lo, hi, self.open_mask, u, v, w, dt / self.dx, self._phi,
            ghost_phi, poisson.THETA_MIN, density, stiffness, nbr, diag, touches_air,
            d_hat, source, label, singular, counts, meta,
            position, bool(p.volume_warm_start), x, negsrc, vs.tol, vs.max_iters, precon,
            vs.tau, vs.sigma, it, self.fast, self._q_prev, self._q_cells, *self._disp,
            self.dx, done, self.p_prev, pp, r, work, *plan.scale_args(), scale_out,
            *plan.forward_args(), out, sync))
        m = int(meta[0])
        system = self._step_system(poisson.PoissonSystem(
            self.flags, lo, hi, cells, index, nbr, diag, d_hat, label, singular[:m].copy(),
            counts[:m].copy(), dt, self.dx, p.rho, ghost_phi=ghost_phi,
            theta_min=float(poisson.THETA_MIN), source=poisson.NO_SOURCE,
            position_source=source), u_old)
        plan.give(system, out, sync)
        if position and meta[2] != 0:
            q_sys = self._position_system(system, negsrc)
            self._volume_started = (q_sys, x, precon, int(it[0]), bool(done[0]))
        return system

    def crop_border(self, lo, hi):
        """uint8[6]: 1 where beyond a side of the box [lo, hi) lies AIR (an open side of the
        grid that the box touches), else 0 (SOLID, or an inner edge no FLUID cell touches)."""
        n = np.array(self.grid.shape)
        touch = [lo[0] == 0, hi[0] == n[0], lo[1] == 0, hi[1] == n[1], lo[2] == 0, hi[2] == n[2]]
        return np.array([1 if (t and o) else 0 for t, o in zip(touch, self.open_mask)], np.uint8)

    def frame_record(self, system=None, result=None, frame=None):
        """The frame record (DESIGN.md) of the last substep, or of the given step's system
        and result (``frame``: the frame it belongs to), cropped to the active box.

        Needs ``capture`` to include RECORD_FIELDS. Returns (arrays, attrs)."""
        s = self.last_system if system is None else system
        r = self.last_result if result is None else result
        missing = RECORD_FIELDS - set(s.extras)
        if missing:
            raise RuntimeError(f"frame_record needs capture to include {sorted(missing)}")
        return ({**s.box_fields(), "p": s.to_box(r.p), "diag": s.to_box(s.diag)},
                {"frame": self.frame if frame is None else frame, "step": self.steps,
                 "time": self.time, "dt": s.dt, "dx": s.dx, "rho": s.rho,
                 "gravity": float(s.gravity), "origin": np.asarray(s.lo, np.int64),
                 "border": self.crop_border(s.lo, s.hi), "residual": r.residual,
                 "iterations": r.iterations})

    def _solve(self, system, embedded=None) -> SolveResult:
        if embedded is not None:
            big, pos = embedded
            x0 = None
            if self.solver.warm_start:  # the FLUID cells' guess; the identity rows start at 0
                x0 = np.zeros(big.n)
                x0[pos] = system.from_grid(self.p_prev)
            result = self.solver.solve(big, x0)
            result.p = np.ascontiguousarray(result.p[pos])
        else:
            x0 = system.from_grid(self.p_prev) if self.solver.warm_start else None
            result = self.solver.solve(system, x0)
        if not np.all(np.isfinite(result.p)):
            bad = result.p[~np.isfinite(result.p)][0]
            raise SimulationError(self.frame + 1, "pressure solve", bad,
                                  f"{self.solver.name} returned a non-finite pressure")
        return result

    def _project(self, system, result):
        poisson.apply_pressure_gradient(system, result.p, *self.u, self.open_mask)
        poisson.rescatter_to_grid(result.p, system.cells, self._p_cells, self.p_prev)
        self._p_cells = system.cells

    def _volume_displacement(self, system):
        """sim.volume_mode=position: the particles' displacement (m, on the faces) that
        takes the volume source out, from a second solve with the step's operator and the
        source alone (Kugelstadt et al. 2019's density projection, on this grid's ghost-fluid
        operator). It changes positions only: no velocity carries it to later steps, so an
        inexact pressure solve cannot integrate it. None where nothing is to correct.
        On the FLUID faces only: ``_extrapolate_after_projection`` fills the rest."""
        started, self._volume_started = self._volume_started, None
        if started is not None:  # (sim.overlap: its factor and first pass are done)
            q_sys, x, precon, total, done = started
            if done:  # (and what follows here, on the sweep's other thread: the fast path)
                if self.params.volume_warm_start:
                    self._q_cells = q_sys.cells
                return self._disp
            q = self._volume_solver.finish(q_sys, x, precon, total)[0]
        else:
            prepared = self._volume_system(system)
            if prepared is None:
                return None
            q_sys, x0 = prepared
            q = self._volume_solver.solve(q_sys, x0).p
        if self.params.volume_warm_start:  # (only the last scatter's cells are nonzero)
            poisson.rescatter_to_grid(q, q_sys.cells, self._q_cells, self._q_prev)
            self._q_cells = q_sys.cells
        if self.fast:  # every box face written, none read first (no zeroing pass: 0.1 ms)
            # the FLUID cells' faces set here, the rest by _extrapolate_after_projection's
            # pass (extrapolated, or zeroed where no layer reaches), which reads only these
            poisson.apply_displacement_gradient(q_sys, q, *self._disp, self.open_mask,
                                                assign=True)
            return self._disp
        for a in range(3):  # (the box's faces: every reader lies inside it)
            self._disp[a][boundary.box_slices(self.lo, self.hi, a)] = 0.0
        poisson.apply_displacement_gradient(q_sys, q, *self._disp, self.open_mask)
        return self._disp

    def _volume_system(self, system):
        """(the position solve's system, its initial guess), or None where the step has
        no volume source to correct."""
        src = system.position_source
        if src.shape[0] == 0 or not np.any(src):
            return None
        self._ensure_volume()
        q_sys = self._position_system(system, -src)
        # sim.volume_warm_start: from the last step's potential (the source changes little
        # from step to step; a potential is a displacement's, no dt to rescale)
        x0 = q_sys.from_grid(self._q_prev) if self.params.volume_warm_start else None
        return q_sys, x0

    @staticmethod
    def _position_system(system, d_hat):
        """The position solve's system: the step's operator with ``d_hat`` (minus its
        position source), no source, extras or live grids of its own."""
        return replace(system, d_hat=d_hat, position_source=poisson.NO_SOURCE, extras={},
                       live=None)

    def _ensure_volume(self):
        """The position solve's solver and grids, made on first use."""
        if self._disp is None:
            self._disp = [np.zeros_like(a) for a in self.u]
            self._disp_valid = None if self.fast else [np.zeros_like(a) for a in self.valid]
            self._volume_solver = PCGSolver(tol=self.params.volume_tol, max_iters=200)
            self._q_prev = np.zeros(self.grid.shape)

    def _position_task_args(self, q_sys, x0):
        """``overlap.position_task``'s arguments for the position system ``q_sys`` from
        ``x0`` (None: zero), with the buffers it writes: (args, x, precon, it, done)."""
        vs = self._volume_solver
        x = np.zeros(q_sys.n) if x0 is None else np.array(x0, dtype=np.float64)
        precon = np.empty(q_sys.n)
        it = np.zeros(1, np.int64)
        done = np.zeros(1, np.uint8)
        args = (q_sys.nbr, q_sys.diag, -q_sys.d_hat, x, vs.tol, vs.max_iters, precon,
                q_sys.label, q_sys.singular, q_sys.counts, q_sys.has_singular, vs.tau,
                vs.sigma, it, q_sys.d_hat, self.fast, self.params.volume_warm_start,
                self._q_prev, self._q_cells, q_sys.cells, *self._disp, q_sys.index, q_sys.lo,
                q_sys.dx, q_sys.flags, self.open_mask, q_sys.ghost_phi, q_sys.theta_min, done)
        return args, x, precon, it, done

    def _sweep_beside_volume_solve(self, pending, q_sys, x0):
        """sim.overlap: the level set's pending inside sweep on one thread, the position
        solve's MIC(0) factor and first PCG pass on the other (sim/overlap.py), which on
        the fast path also takes a converged pass on to the potential's rescatter and the
        displacement's gradient (``_volume_displacement``'s work, in the sweep's time);
        then the swept distances written. Returns what ``_volume_displacement`` finishes
        from."""
        args, x, precon, it, done = self._position_task_args(q_sys, x0)
        overlap.sweep_beside_pcg(*pending.arrays, *args)
        pending.finish(swept=True)
        return q_sys, x, precon, int(it[0]), bool(done[0])

    def _extrapolate_after_projection(self, disp, plus_dt=None):
        """The projected velocity, and the displacement ``disp`` where the step has one,
        beyond the FLUID faces, then the solid faces. Both are known on the same faces
        (the FLUID cells' faces, from the same flags): the fast path fills them in one
        pass, the reference path in a call each. ``plus_dt`` (fast path): disp comes out
        as u + disp / plus_dt (``_velocity_plus_displacement``'s grids: the solid faces
        0 in both, the others untouched by the boundaries, so the same numbers)."""
        if self.fast:
            self._extrapolate(after_projection=True, also=disp, plus_dt=plus_dt)
        else:
            self._extrapolate(after_projection=True)
            if disp is not None:
                self._extrapolate(True, disp, self._disp_valid)
        self._enforce_boundaries()
        if disp is not None:
            self._enforce_boundaries(disp)

    def _displace(self, disp):
        """Move the particles through the displacement field (its RK2 path, as a step of
        1 s through a velocity of the displacement), as _advect does: the reference path's
        second pass (the fast path's G2P takes it in its own pass)."""
        gone = np.zeros(self.pos.shape[0], np.bool_)
        particles.advect(self.pos, *disp, self.dx, 1.0, self.extent, self.open_mask, gone)
        self._advect(1.0, gone)

    def _transfer_to_particles(self, u_old):
        du = [self.u[a] - u_old[a] for a in range(3)]
        transfer.g2p(self.pos, self.vel, *self.u, *du, self.dx, self.params.flip_ratio)

    def _advect(self, dt, gone=None):
        if gone is None:  # (the fast path's G2P moved the particles already)
            gone = np.zeros(self.pos.shape[0], np.bool_)
            particles.advect(self.pos, *self.u, self.dx, dt, self.extent, self.open_mask, gone)
        if gone.any():
            keep = ~gone
            self.pos = np.ascontiguousarray(self.pos[keep])
            self.vel = np.ascontiguousarray(self.vel[keep])
            self._key = np.ascontiguousarray(self._key[keep])
            self.removed_particles += int(gone.sum())
        if self.has_obstacles:
            particles.push_out_of_solids(self.pos, self.solid_sdf, self.dx, self.extent)
        if self.fast and self.has_obstacles:  # pushed particles may have changed cell
            transfer.cell_keys(self.pos, self.dx, self._shape, self._key)
            self._keys_fresh = True
            self._bounds = None
            self._chunk_bounds = None  # (the pushed particles' bounds are not these)

    def _g2p_advect(self, u_old, dt, disp=None):
        """The fast path's G2P and advection in one pass (particles.g2p_advect), with the
        position correction's displacement ``disp`` where given, along sim.volume_path (the
        same pass: no second one over the particles; obstacles push the particles out once,
        after both moves, where the reference path's rk2 ``_displace`` pushes after each).
        On the mid path disp holds u + disp / dt already (``_extrapolate_after_projection``
        made it)."""
        n = self.pos.shape[0]
        gone = np.empty(n, np.bool_)  # (the pass writes every particle's)
        T = numba.get_num_threads()
        S = sched.PIECES_PER_THREAD * T
        cuts, per = particles.EQUAL_PIECES, 0
        if self._cuts is not None and self._cuts[-1] == n:
            # the pieces cut P2G's chunks (each into ``per``): their bounds give the
            # chunks' slabs for the next step's check (p2g_chunks), with no pass of its own
            m = self._cuts.shape[0] - 1
            per = -(-S // m)
            cuts = transfer.split_chunks(self._cuts, per)
            S = m * per
        bounds = np.empty((S, 2, 3))
        if disp is None:
            extra = ()
        else:
            extra = (*disp, particles.PATHS[self.params.volume_path])
        # the particles' cells where the next P2G sorts (obstacles: _advect finds them after
        # the push); the other steps' P2G checks its chunks with the bounds alone
        keys = not self.has_obstacles and self._sort_due(self._since_sort + 1)
        particles.g2p_advect(self.pos, self.vel, *self.u, *u_old, self.dx, dt,
                             self.params.flip_ratio, self.extent, self.open_mask, gone,
                             self._key, self._shape, bounds, *extra,
                             threads=T, cuts=cuts, keys=keys)
        self._keys_fresh = keys
        self._bounds = particles.total_bounds(bounds)
        self._chunk_bounds = (bounds, per) if per else None
        return gone

    def _velocity_plus_displacement(self, disp, dt):
        """sim.volume_path=mid: u + disp / dt on the box's faces, in place of disp (every
        reader lies inside the box): the grids the RK2 midpoint's sample reads, so that a
        particle moves by the velocity and the displacement where that sample lies."""
        for a in range(3):
            boundary.velocity_plus_displacement(disp[a], self.u[a], dt, a, self.lo, self.hi)
        return disp

    # ------------------------------------------------------------ the step
    def step(self, dt, frame_end=True):
        """One FLIP step of dt seconds (Algorithm 1 of the paper, solve at line 7);
        ``frame_end``: whether it ends a frame (advance_frame says; sim.volume_every=frame
        corrects the volume on those steps only)."""
        if self.dt_prev:  # p_hat scales with dt^2 (at the cells where it is nonzero)
            poisson.scale_at_cells(self.p_prev, self._p_cells, (dt / self.dt_prev) ** 2)
        with self._timed("p2g"):
            self._transfer_to_grid()
        with self._timed("mark"):
            self._mark_cells()
        with self._timed("level_set"):
            self._build_level_set()
        with self._timed("extrapolate"):
            if self._extrapolate_first:
                self._extrapolate(after_projection=False)
        u_old = self._velocity_before_forces()
        with self._timed("forces"):
            self._apply_forces(dt)
            self._enforce_boundaries()
        pending, self._pending_sweep = self._pending_sweep, None
        volume_due = self.params.volume_every == "step" or frame_end
        self._volume_started = None  # (nothing a failed step began is carried on)
        plan = self._region_plan(pending, dt)
        embedded = None
        if plan is not None:  # (the assembly, the sweep, the position solve and the
            # network's forward pass in one region: learn/step_region.py)
            with self._timed("volume"):
                system = self._assemble_in_region(plan, pending, dt, u_old, volume_due)
            pending = None
        else:
            with self._timed("assemble"):
                system = self._build_system(dt, u_old)
                # debug (sim.fluid_only: false): classical solvers iterate over every box
                # cell
                embedded = poisson.embed_in_box(system) if (
                    not self.params.fluid_only
                    and getattr(self.solver, "embeddable", True)) else None
        if pending is not None:  # (sim.overlap: the inside sweep was left for here)
            q = self._volume_system(system) if volume_due else None
            if q is None:
                with self._timed("level_set"):
                    pending.finish()
            else:
                with self._timed("volume"):  # the inside sweep beside the position solve
                    self._volume_started = self._sweep_beside_volume_solve(pending, *q)
        with self._timed("solve"):
            result = self._solve(system, embedded)
        # the live grids are the step's own: stale once it goes on (a bench that keeps
        # systems for later solves asks for copies)
        system.live = system.live_copy() if self.snapshot_live else None
        with self._timed("project"):
            self._project(system, result)
        with self._timed("volume"):  # (sim.volume_every=frame: the frame's last substep)
            disp = self._volume_displacement(system) if volume_due else None
        # the fast path's sim.volume_path=mid: the extrapolation leaves u + disp / dt in
        # disp, the grids G2P's midpoint sample reads (no pass of its own)
        mid = self.fast and disp is not None and self.params.volume_path == "mid"
        with self._timed("project"):
            self._extrapolate_after_projection(disp, dt if mid else None)
        if self.fast:  # (the displacement in the same pass)
            with self._timed("g2p_advect"):
                gone = self._g2p_advect(u_old, dt, disp)
                self._advect(dt, gone)
        elif disp is not None and self.params.volume_path == "mid":
            with self._timed("g2p"):
                self._transfer_to_particles(u_old)
            with self._timed("advect"):
                gone = np.zeros(self.pos.shape[0], np.bool_)
                particles.advect(self.pos, *self.u, self.dx, dt, self.extent, self.open_mask,
                                 gone, *self._velocity_plus_displacement(disp, dt))
                self._advect(dt, gone)
        elif disp is not None and self.params.volume_path == "start":
            with self._timed("volume"):  # where each particle stands now
                d0 = np.empty_like(self.pos)
                particles.displacement_at(self.pos, *disp, self.dx, d0)
            with self._timed("g2p"):
                self._transfer_to_particles(u_old)
            with self._timed("advect"):
                gone = np.zeros(self.pos.shape[0], np.bool_)
                particles.advect(self.pos, *self.u, self.dx, dt, self.extent, self.open_mask,
                                 gone)
                particles.displace(self.pos, d0, self.dx, self.extent, self.open_mask, gone)
                self._advect(dt, gone)
        else:
            with self._timed("g2p"):
                self._transfer_to_particles(u_old)
            with self._timed("advect"):
                self._advect(dt)
            if disp is not None:
                with self._timed("volume"):
                    self._displace(disp)
        self.time += dt
        self.dt_prev = dt
        self.steps += 1
        self.last_system, self.last_result = system, result
        if not result.converged:
            self.unconverged_steps += 1
        return system, result

    # ------------------------------------------------------------ frames
    def cfl_dt(self):
        umax = particles.max_speed(self.vel)
        if not math.isfinite(umax):
            raise SimulationError(self.frame + 1, "particle velocities", umax,
                                  "a particle velocity is not finite")
        return self.params.cfl * self.dx / (umax + math.sqrt(5.0 * self.dx * self.params.gravity))

    def advance_frame(self, on_step=None):
        """Substep to the next frame time; returns that frame's metrics row.

        ``on_step(system, result, k)``, where given, is called after each substep k
        (before the next one changes the grids the system's crops may view)."""
        t_end = (self.frame + 1) / self.spec.fps
        t0 = time.perf_counter()
        solve_ms = 0.0
        iters = 0
        residual = 0.0
        fallbacks = 0
        corrections = 0
        substeps = 0
        dt = 0.0
        while t_end - self.time > 1e-9 * max(1.0, t_end):
            remaining = t_end - self.time
            dt_cfl = self.cfl_dt()
            left = max(1, math.ceil(remaining / dt_cfl - 1e-9))
            if substeps + left > self.params.max_substeps:
                raise SimulationError(self.frame + 1, "cfl", round(dt_cfl, 8),
                                      f"CFL {self.params.cfl} needs {substeps + left} substeps, "
                                      f"more than sim.max_substeps={self.params.max_substeps}")
            dt = remaining / left
            system, result = self.step(dt, frame_end=left == 1)
            if on_step is not None:
                on_step(system, result, substeps)
            substeps += 1
            solve_ms += result.ms
            iters += result.iterations
            residual = max(residual, result.residual)
            fallbacks += int(result.fallback)
            corrections += int(result.corrected)
        self.frame += 1
        self.time = t_end
        row = self.metrics()
        row.update(frame=self.frame, substeps=substeps, dt=dt, solver_iters=iters,
                   solver_residual=residual, solve_ms=solve_ms, pcg_fallbacks=fallbacks,
                   nn_corrections=corrections,
                   step_ms=(time.perf_counter() - t0) * 1e3)
        return row

    def volume(self):
        # a cell beyond the surface cells has |phi| >= 1/sqrt(3) > 1/2 (an eikonal update
        # adds that much to its smallest neighbour), so a fraction of 0 or 1 whether swept
        # or not: no sweep is needed for the volume
        return float(levelset.volume_fraction(self._phi).sum() * self.dx ** 3)

    def kinetic_energy(self):
        m = self.params.rho * self.dx ** 3 / 8.0
        return float(0.5 * m * np.einsum("ij,ij->", self.vel, self.vel))

    def divergence_after_projection(self):
        if self.last_system is None or self.last_system.n == 0:
            return 0.0, 0.0
        d = np.abs(poisson.divergence_error(self.last_system, *self.u))
        return float(d.mean()), float(d.max())

    def metrics(self):
        vol = self.volume()
        dmean, dmax = self.divergence_after_projection()
        return {
            "frame": self.frame, "time": self.time, "substeps": 0, "dt": 0.0,
            "fluid_cells": int(self.last_system.n if self.last_system else
                               np.count_nonzero(self.count)),
            "particles": int(self.pos.shape[0]), "solver": self.solver.name,
            "solver_iters": 0, "solver_residual": 0.0, "solve_ms": 0.0, "step_ms": 0.0,
            "div_mean_abs": dmean, "div_max_abs": dmax, "volume": vol,
            "volume_ratio": vol / self.volume0 if self.volume0 > 0 else float("nan"),
            "kinetic_energy": self.kinetic_energy(), "pcg_fallbacks": 0, "nn_corrections": 0,
        }


METRIC_COLUMNS = ["frame", "time", "substeps", "dt", "fluid_cells", "particles", "solver",
                  "solver_iters", "solver_residual", "solve_ms", "step_ms", "div_mean_abs",
                  "div_max_abs", "volume", "volume_ratio", "kinetic_energy", "pcg_fallbacks",
                  "nn_corrections"]
