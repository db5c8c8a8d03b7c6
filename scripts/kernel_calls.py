"""What ``kernel_against.py`` and ``issue12_kernel_ab.py`` share: one kernel's last call in
a frame, captured, and a reset of its array arguments between timed calls. (Both scripts
find this module beside them: Python puts a script's folder on the path.)"""

from __future__ import annotations

import importlib

import numpy as np


def last_call(sim, module, kernel):
    """(positional arguments, keywords) of the last call of ``neuroflip.sim.<module>.
    <kernel>`` in ``sim``'s next frame, the arrays copied as they were passed."""
    mod = importlib.import_module(f"neuroflip.sim.{module}")
    fn = getattr(mod, kernel)
    calls = []

    def spy(*a, **k):
        calls.append(([x.copy() if isinstance(x, np.ndarray) else x for x in a], dict(k)))
        return fn(*a, **k)

    setattr(mod, kernel, spy)
    try:
        sim.advance_frame()
    finally:
        setattr(mod, kernel, fn)
    if not calls:
        raise SystemExit(f"{kernel} was not called in a frame")
    return calls[-1]


def restorer(args):
    """A function that puts every array of ``args`` back as it is now (the kernels write
    their outputs into their arguments)."""
    saved = [x.copy() if isinstance(x, np.ndarray) else None for x in args]

    def reset():
        for x, s in zip(args, saved):
            if s is not None:
                x[...] = s

    return reset
