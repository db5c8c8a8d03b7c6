"""The network in the loop: the paper's Algorithm 2 behind the simulator's solver interface.

The first ``warmup_frames`` frames (K = 8) are solved by PCG to initialise the
pressure; after that every step builds the features of every FLUID cell with
the same kernel as training, runs one batched forward pass and hands p_hat
back. The relative residual of the prediction is measured (one stencil pass):
a NaN/inf, or a residual above ``max_residual``, stops the run with the frame
named (``fallback: error``), or that step is re-solved by PCG from zero
(``fallback: pcg``), or -- the guarded mode, ``fallback: correct`` -- PCG starts
from the network's pressure and iterates until the residual meets
``max_residual``, so a user buys back accuracy with a few iterations. Fallbacks
and corrections are counted (metrics columns ``pcg_fallbacks``,
``nn_corrections``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from neuroflip.learn import step_region
from neuroflip.learn.cpu_mlp import BLOCK
from neuroflip.learn.cpu_mlp import supports as cpu_mlp_supports
from neuroflip.learn.features import (
    NEEDS,
    VARIANTS,
    LocalInputs,
    build_features,
    build_features_live,
    local_pressure,
)
from neuroflip.learn.inference import ENGINES, FoldedMLP
from neuroflip.learn.model import LOCAL_FLOOR, load_pressure_module
from neuroflip.learn.units import to_units, unit_scale
from neuroflip.sim.errors import ConfigError, SimulationError
from neuroflip.sim.poisson import mass_fix_mode
from neuroflip.sim.solvers import PCGSolver, PressureSolver, SolveResult

ASSETS = Path(__file__).resolve().parent.parent / "assets"
DEFAULT_CHECKPOINT = ASSETS / "nn_default.ckpt"


def carried_networks() -> list[str]:
    """Names of the networks the package carries beside the shipped one (assets/nn_NAME.ckpt)."""
    return sorted(p.stem[3:] for p in ASSETS.glob("nn_*.ckpt") if p != DEFAULT_CHECKPOINT)


def resolve_checkpoint(checkpoint) -> Path:
    """The checkpoint file of ``solver.checkpoint``: null = the shipped network; a path;
    or the name of another network the package carries (``local56``: the shipped one
    before 2026-12-17, assets/nn_local56.ckpt) where no such file exists."""
    if not checkpoint:
        return DEFAULT_CHECKPOINT
    path = Path(checkpoint)
    if not path.exists() and str(checkpoint) in carried_networks():
        return ASSETS / f"nn_{checkpoint}.ckpt"
    return path


PRECISIONS = ("fp32", "bf16")


def native_bf16() -> bool:
    """True where the CPU multiplies bf16 natively (AMX or AVX512-BF16, from the kernel's
    CPU flags); elsewhere bf16 matmuls are emulated and slower than fp32."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def _positive(value) -> bool:
    try:
        return float(value) > 0
    except (TypeError, ValueError):
        return False


class NNSolver(PressureSolver):
    name = "nn"
    # the features are read from the simulator's grids (PoissonSystem.live); a system
    # without them (a stored frame) needs the crops of the frame record instead
    needs = frozenset()
    # phi_0..phi_6 of every FLUID cell: inside the liquid or beside the surface, so the
    # step sweeps the liquid's side only (levelset.signed_distance_box, sweep="inside")
    reads_phi = "inside"
    CROPS = frozenset({"p_prev", "phi", "u_star", "u_prev"})
    embeddable = False

    def __init__(self, checkpoint=None, warmup_frames=8, device="cpu", threads=None,
                 max_residual=10.0, fallback="error", pcg_tol=1e-5, features=None,
                 warm_start=False, chunk=32768, precision="fp32", mass_fix=False,
                 max_courant=None, iterations=1, fused_inputs=True, engine="auto",
                 fused_forward=True):
        path = resolve_checkpoint(checkpoint)
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError("solver.device", device, "cpu (no CUDA device is visible)")
        try:
            self.module = load_pressure_module(str(path), map_location=device)
        except FileNotFoundError:
            raise ConfigError("solver.checkpoint", str(path), "an existing checkpoint file") \
                from None
        except ValueError as e:
            raise ConfigError("solver.checkpoint", str(path), f"a readable checkpoint ({e})") \
                from None
        self.variant = self.module.hparams.features
        self.units = self.module.hparams.get("units", "p_hat")
        self.mass_fix = mass_fix_mode(mass_fix)
        if features is not None and features != self.variant:
            raise ConfigError("solver.features", features, f"the checkpoint's own variant "
                              f"({self.variant}); {path} was trained with it")
        if fallback not in ("error", "pcg", "correct"):
            raise ConfigError("solver.fallback", fallback, "error, pcg or correct")
        if not _positive(max_residual):
            raise ConfigError("solver.max_residual", max_residual, "a number > 0")
        if max_courant is not None and not _positive(max_courant):
            raise ConfigError("solver.max_courant", max_courant, "null or a number > 0")
        # a prediction whose largest face-velocity change (cells per step) exceeds this is
        # a failure like a residual beyond max_residual (the residual alone misses a few
        # faces' blow-up: the CFL stage stopped runs after steps with residual < 2)
        self.max_courant = None if max_courant is None else float(max_courant)
        # the network applied this many times per step, each pass reading the previous
        # pass's pressure as p_prev (a learned smoother's sweeps; 1 = the paper)
        try:
            self.iterations = int(iterations)
        except (TypeError, ValueError):
            self.iterations = 0
        if self.iterations < 1:
            raise ConfigError("solver.iterations", iterations, "an integer >= 1")
        if precision not in PRECISIONS:
            raise ConfigError("solver.precision", precision, f"one of {list(PRECISIONS)}")
        # bf16: the folded linear layers and their input in bf16 (output read as fp32);
        # only where the CPU has it natively, else fp32 (a CUDA device always has it)
        self.bf16 = precision == "bf16" and (device.startswith("cuda") or native_bf16())
        self.precision = "bf16" if self.bf16 else "fp32"
        self.net = self.module.net.to(device).eval()
        dtype = torch.bfloat16 if self.bf16 else torch.float32
        # the forward pass: torch's layers, or (auto, on the CPU in fp32) one numba kernel
        # (learn/cpu_mlp.py: 1.1-1.6x torch's fp32 on this machine's 27-wide networks)
        if engine not in ("auto", *ENGINES):
            raise ConfigError("solver.engine", engine, f"auto or one of {list(ENGINES)}")
        fits = device == "cpu" and not self.bf16 and cpu_mlp_supports(
            FoldedMLP(self.net, dtype, device, chunk).layers)
        if engine == "numba" and not fits:
            raise ConfigError("solver.engine", engine, "torch or auto: the numba engine runs "
                              "fp32 on the CPU, equal-width ReLU layers and one linear output")
        self.engine = "numba" if (engine == "numba" or (engine == "auto" and fits)) else "torch"
        self.forward = FoldedMLP(self.net, dtype, device, chunk, engine=self.engine)
        self._x = None  # the features' buffer, reused across steps
        # a ``local`` network in the loop reads its 21 inputs straight from the system
        # (learn/features.py: LocalInputs), not from the 36 beta2r features
        self.fast = bool(fused_inputs) and self.forward.local
        self._local = LocalInputs(LOCAL_FLOOR) if self.fast else None
        # ...and, on the numba engine, builds them block by block inside the forward
        # kernel (cpu_mlp._local_forward: the same pressure, no (n, 21) inputs written)
        self.fused_forward = bool(fused_forward) and self.fast and self.forward.cpu is not None
        self.device = device
        self.checkpoint = str(path)
        if threads:
            torch.set_num_threads(int(threads))
        self.warmup_frames = int(warmup_frames)
        self.chunk = max(1, int(chunk))
        self.max_residual = float(max_residual)
        self.fallback = fallback
        self.pcg = PCGSolver(tol=pcg_tol)
        # the guard's correction: PCG from p_hat until the residual meets the bound
        self.corrector = PCGSolver(tol=self.max_residual)
        self.fallbacks = 0
        self.corrections = 0
        self.name = f"nn:{path.stem}" if checkpoint else "nn"
        self.last_timing = {}
        self._given = None  # a pressure the step's region computed (region_forward)

    def region_forward(self, frame, dt, dx, gravity):
        """The simulator's offer to run this step's forward pass in its own region, beside
        the assembly, the inside sweep and the position solve (``learn/step_region.py``):
        a ``RegionForward`` where this step's solve is the fused numba forward pass of a
        ``local`` network, once (past the warm-up, ``iterations`` 1), else None. Its
        pressure comes back through ``RegionForward.give``, which the next ``predict``
        takes in place of its own forward pass (the same numbers)."""
        if not (self.fused_forward and self.iterations == 1) or frame < self.warmup_frames:
            return None
        units_frame = self.units == "frame"
        try:
            fixed = 1.0 if units_frame else unit_scale(self.units, dt, dx, gravity)
        except ValueError:  # (predict says why, with the frame)
            return None
        return RegionForward(self, units_frame, fixed)

    def features(self, system, p_prev=None) -> np.ndarray:
        """float32 (n, dim) features of the system's FLUID cells: from the simulator's
        grids in one pass where the system carries them, else from its crops; ``p_prev``
        (per FLUID cell) in place of the step's previous pressure where given."""
        if system.live is not None:
            if self._x is None or self._x.shape[0] < system.n:  # room to grow by a quarter
                self._x = np.empty((int(system.n * 1.25) + 1, VARIANTS[self.variant]),
                                   np.float32)
            if p_prev is None:
                return build_features_live(self.variant, system, self._x)
            live = system.live
            system.live = {**live, "p_prev": system.to_grid(p_prev)}
            try:
                return build_features_live(self.variant, system, self._x)
            finally:
                system.live = live
        fields = system.box_fields()  # the same fields a frame record stores
        if p_prev is not None:
            fields = {**fields, "p_prev": system.to_box(p_prev)}
        missing = [f for f in NEEDS[self.variant] if fields.get(f) is None]
        if missing:
            raise RuntimeError(f"the system carries neither the simulator's grids nor "
                               f"{missing}: build it with capture={sorted(self.CROPS)}")
        cells = system.cells - system.lo.astype(system.cells.dtype)
        return build_features(self.variant, cells, fields,
                              (system.nbr, system.diag, system.d_hat))

    def predict(self, system) -> np.ndarray:
        """p_hat per FLUID cell from ``iterations`` forward passes (one, the paper's, by
        default; each later pass reads the last one's pressure as p_prev) and, with
        ``mass_fix``, each AIR-touching region's net surface flux made an exact solve's."""
        t0 = time.perf_counter()
        given, self._given = self._given, None
        if given is not None and given[0] is system:  # (the step's region ran the
            given = given[1]                          # forward pass: region_forward)
            if self.mass_fix and len(given):
                system.conserve_volume(given, self.mass_fix)
            self.last_timing = {"features_ms": 0.0,
                                "forward_ms": (time.perf_counter() - t0) * 1e3,
                                "cells": int(system.n), "fused": True, "in_region": True}
            return given
        try:
            scale = unit_scale(self.units, system.dt, system.dx, system.gravity,
                               system.d_hat if self.units == "frame" else None)
        except ValueError as e:
            raise SimulationError(system.frame + 1, "pressure solve (nn)", system.gravity,
                                  str(e)) from None
        p = None
        t_feat = 0.0
        fast = self.fast and system.live is not None
        for _ in range(self.iterations):
            ta = time.perf_counter()
            if fast and self.fused_forward:  # (inputs and layers in one kernel: all forward)
                p = self._local.pressure(system, scale, self.forward.cpu, p)
                continue
            if fast:
                x, lscale, p0 = self._local(system, scale, p)
                t_feat += time.perf_counter() - ta
                h = self.forward.layers_out(x)
                p = local_pressure(h, lscale, p0, float(scale), np.empty(len(h)))
                continue
            x = to_units(self.features(system, p), self.variant, scale)
            t_feat += time.perf_counter() - ta
            p = self.forward(x) if len(x) else np.zeros(0)
            if scale != 1.0:
                p *= scale
        t1 = t0 + t_feat
        if self.mass_fix and len(p):
            system.conserve_volume(p, self.mass_fix)
        t2 = time.perf_counter()
        self.last_timing = {"features_ms": (t1 - t0) * 1e3, "forward_ms": (t2 - t1) * 1e3,
                            "cells": int(system.n), "fused": fast and self.fused_forward}
        return p

    def _solve(self, system, x0):
        if system.frame < self.warmup_frames:
            return self.pcg._solve(system, x0)
        p = self.predict(system)
        res = system.relative_residual(p) if np.all(np.isfinite(p)) else np.inf
        ok = np.isfinite(res) and res <= self.max_residual
        change = None  # measured only where the residual passed and the guard is on
        if ok and self.max_courant is not None:
            change = system.max_face_change(p)
            ok = change <= self.max_courant
        if ok:
            return p, self.iterations, res, True
        if self.fallback == "correct":
            self.corrections += 1
            q, it, r, ok = self.corrector._solve(system, p if np.isfinite(res) else None)
            return q, self.iterations + it, r, ok
        if self.fallback == "pcg":
            self.fallbacks += 1
            q, it, r, ok = self.pcg._solve(system, x0)
            return q, it, r, ok
        why = (f"relative residual {res:.3g}, beyond solver.max_residual={self.max_residual}"
               if change is None else f"largest face-velocity change {change:.3g} cells per "
               f"step, beyond solver.max_courant={self.max_courant}")
        raise SimulationError(system.frame + 1, "pressure solve (nn)", res,
                              f"the network's pressure has {why}")

    def solve(self, system, x0=None) -> SolveResult:
        before, corrected = self.fallbacks, self.corrections
        r = super().solve(system, x0)
        r.fallback = self.fallbacks > before
        r.corrected = self.corrections > corrected
        return r


class RegionForward:
    """What the step's region (``learn/step_region.py``) needs of an ``NNSolver`` for its
    forward pass, and the way its pressure goes back."""

    def __init__(self, solver, units_frame, fixed_scale):
        self.solver = solver
        self.cpu = solver.forward.cpu
        self.units_frame = bool(units_frame)
        self.fixed_scale = float(fixed_scale)
        self.block = BLOCK

    def scale_args(self):
        """(units_frame, fixed_scale): the unit scale is d_hat's rms, or this number."""
        return self.units_frame, self.fixed_scale

    def forward_args(self):
        """(floor, W0, b0, Wh, bh, Wo, bo) of the ``local`` network."""
        return (self.solver._local.floor, *self.cpu._weights())

    @staticmethod
    def new_sync():
        """The region's zeroed flags and counters (``step_region``'s slots)."""
        return np.zeros(step_region.SYNC_SLOTS, np.int64)

    def run(self, args):
        """``step_region.assemble_sweep_forward(*args, ni, nh)`` through the network's
        compiled entry point."""
        self.cpu.run(step_region.assemble_sweep_forward, "_region_entry", args)

    def give(self, system, p, sync):
        """The pressure (per FLUID cell) of ``system`` that the solver's next ``predict``
        of that system returns (a predict of another system drops it), once the region
        (its ``sync``) has run every block of the forward pass."""
        nblk = -(-system.n // self.block)
        if int(sync[step_region.BLOCKS_DONE]) != nblk:
            raise RuntimeError(f"the step's region ran {int(sync[step_region.BLOCKS_DONE])} "
                               f"of the forward pass's {nblk} blocks")
        self.solver._given = (system, p)


class HybridSolver(NNSolver):
    """The network's prediction as PCG's initial guess, then PCG to ``tol`` (accuracy
    guaranteed) or for a fixed ``iters`` count (tol: null)."""

    name = "hybrid"

    def __init__(self, checkpoint=None, tol=1e-5, iters=None, **kw):
        kw.setdefault("max_residual", float("inf"))
        super().__init__(checkpoint=checkpoint, **kw)
        if tol is None and iters is None:
            raise ConfigError("solver.iters", iters, "give tol, iters or both")
        self.refine = PCGSolver(tol=1e-300 if tol is None else tol,
                                max_iters=2000 if iters is None else int(iters))
        self.name = "hybrid" if checkpoint is None else f"hybrid:{Path(checkpoint).stem}"
        self.exact = tol is not None  # PCG to tol after the guess

    def _solve(self, system, x0):
        if system.frame < self.warmup_frames:
            return self.pcg._solve(system, x0)
        p0 = self.predict(system)
        if not np.all(np.isfinite(p0)):
            p0 = None  # a broken guess: start from zero, PCG still converges
        return self.refine._solve(system, p0)
