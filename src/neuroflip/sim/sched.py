"""Dynamic self-scheduling for the fused G2P + advection.

Numba's ``prange`` splits its iterations among the threads up front (the omp layer
ignores ``parallel_chunksize``: each thread still gets a fixed, contiguous block), so
a parallel region lasts as long as its slowest thread. Where one core is busy with
something else (another process, or a virtual machine's co-tenant taking its time),
the other waits at the end of every region. Here the work is cut into more pieces than
threads, and each thread takes the next piece from a shared atomic counter until none
are left. At R = 80 beside a busy process, G2P + advection took 12.0 -> 9.4 and
8.2 -> 7.2 ms a substep in two measurements, the same alone. Each piece does the same
arithmetic whichever thread runs it, so the results are the same bits. (P2G's splat and
the velocity extrapolation were tried the same way: no gain, and 20-30% slower
respectively, so they keep their static split.)
"""

from numba import types
from numba.core.extending import intrinsic


def _fetch_add(ordering):
    """The typing and code of an atomic fetch-and-add with LLVM's memory ``ordering``."""

    def typer(typingctx, counter, i, value):
        if not (isinstance(counter, types.Array) and counter.dtype == types.int64
                and isinstance(i, types.Integer) and isinstance(value, types.Integer)):
            return None
        sig = types.int64(counter, i, value)

        def codegen(context, builder, signature, args):
            arr = context.make_array(signature.args[0])(context, builder, args[0])
            idx = context.cast(builder, args[1], signature.args[1], types.int64)
            val = context.cast(builder, args[2], signature.args[2], types.int64)
            return builder.atomic_rmw("add", builder.gep(arr.data, [idx]), val, ordering)

        return sig, codegen

    return typer


@intrinsic
def fetch_add_seq(typingctx, counter, i, value):
    """``fetch_add`` with sequentially consistent ordering: a flag between two tasks of a
    region (``learn.step_region``). Adding 1 publishes what the task wrote before it;
    adding 0 reads the flag, and what the other task wrote before setting it is then
    visible (the compiler moves no load or store across it)."""
    return _fetch_add("seq_cst")(typingctx, counter, i, value)


@intrinsic
def fetch_add(typingctx, counter, i, value):
    """``old = counter[i]; counter[i] += value; return old``, atomically (an int64
    array's element; LLVM's atomicrmw add, monotonic: the counter orders nothing else,
    and the parallel region's end is the barrier that publishes the pieces' writes)."""
    return _fetch_add("monotonic")(typingctx, counter, i, value)


PIECES_PER_THREAD = 8  # pieces a kernel's work is cut into, per thread
