"""How benchmarks print what they measured against their targets: one line each,
``target: NAME = VALUE (OP BOUND) met|not met``, so a reader or a script can grep them."""

from __future__ import annotations

import math
import operator

OPS = {"<=": operator.le, "<": operator.lt, ">=": operator.ge, ">": operator.gt}


def target(name: str, value: float, op: str, bound: float) -> dict:
    """Print the target line and return it as a record ({name, value, op, bound, met})."""
    met = bool(math.isfinite(value) and OPS[op](value, bound))
    print(f"target: {name} = {value:.4g} ({op} {bound:g}) {'met' if met else 'not met'}")
    return {"name": name, "value": float(value), "op": op, "bound": float(bound), "met": met}
