"""Short vector adds for the particle kernels' scatters (numba intrinsics).

P2G adds, per particle and face, a weight and a weighted velocity to each of eight box
entries; the interleaved buffers hold them side by side (weight, weight * velocity) for
two faces along k, so four adjacent doubles. LLVM does not fuse four scalar
read-add-writes into one vector one (its cost model keeps them apart); ``add4`` and
``add2`` do: one load, one add, one store of a vector. Each element's sum is the scalar
one's (an IEEE add per lane), so the results are the same to the bit.
"""

from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic


def _vector_add(width):
    def typer(typingctx, arr, idx, *values):
        if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C"
                and arr.dtype == types.float64 and isinstance(idx, types.Integer)
                and len(values) == width and all(v == types.float64 for v in values)):
            return None
        sig = types.void(arr, idx, *values)

        def codegen(context, builder, signature, args):
            ary = context.make_array(signature.args[0])(context, builder, args[0])
            vty = ir.VectorType(ir.DoubleType(), width)
            ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), vty.as_pointer())
            add = ir.Constant(vty, ir.Undefined)
            for lane, value in enumerate(args[2:]):
                add = builder.insert_element(add, value, ir.Constant(ir.IntType(32), lane))
            builder.store(builder.fadd(builder.load(ptr, align=8), add), ptr, align=8)
            return context.get_dummy_value()

        return sig, codegen

    return typer


@intrinsic
def add4(typingctx, arr, idx, a, b, c, d):
    """arr[idx:idx + 4] += (a, b, c, d), as one vector add (arr: flat C float64, no bounds
    check: the caller's indices are in range)."""
    return _vector_add(4)(typingctx, arr, idx, a, b, c, d)


@intrinsic
def add2(typingctx, arr, idx, a, b):
    """arr[idx:idx + 2] += (a, b), as one vector add."""
    return _vector_add(2)(typingctx, arr, idx, a, b)
