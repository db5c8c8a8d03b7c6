"""Dynamic self-scheduling for the particle kernels.

Numba's ``prange`` splits its iterations among the threads up front (the omp layer
ignores ``parallel_chunksize``: each thread still gets a fixed, contiguous block), so
a parallel region lasts as long as its slowest thread. Where one core is busy with
something else (another process, or a virtual machine's co-tenant taking its time) the
other waits at the end of every region: G2P + advection at R = 80 took 13.2 ms a
substep beside a busy process where it takes 5.5 ms alone. Here the work is cut into
more pieces than threads, and each thread takes the next piece from a shared atomic
counter until none are left (7.7 ms beside the same process). Each piece does the same
arithmetic whichever thread runs it, so the results are the same bits.
"""

from llvmlite import ir  # noqa: F401  (the intrinsic's codegen builds LLVM IR)
from numba import types
from numba.core.extending import intrinsic


@intrinsic
def fetch_add(typingctx, counter, i, value):
    """``old = counter[i]; counter[i] += value; return old``, atomically (an int64
    array's element; LLVM's atomicrmw add, monotonic: the counter orders nothing else,
    and the parallel region's end is the barrier that publishes the pieces' writes)."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64
            and isinstance(i, types.Integer) and isinstance(value, types.Integer)):
        return None
    sig = types.int64(counter, i, value)

    def codegen(context, builder, signature, args):
        arr = context.make_array(signature.args[0])(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.int64)
        val = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("add", builder.gep(arr.data, [idx]), val, "monotonic")

    return sig, codegen


PIECES_PER_THREAD = 8  # pieces a kernel's work is cut into, per thread
