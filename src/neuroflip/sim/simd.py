"""Short-vector forms of the particle kernels' splats (numba intrinsics).

P2G adds, per particle and face, a weight and a weighted velocity to each of eight box
entries; the interleaved buffers hold them side by side (weight, weight * velocity) for
two faces along k, so four adjacent doubles. LLVM does not fuse the scalar expressions
and read-add-writes into vector ones (its cost model keeps them apart); these
intrinsics do: each corner pair's weights are one vector product and its add one vector
load, add and store. Every lane performs the scalar expression's operations in the
scalar's order (IEEE products and sums), so the results are the same to the bit.
"""

from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic


def _lanes(builder, values):
    """A vector of the given LLVM doubles."""
    vec = ir.Constant(ir.VectorType(ir.DoubleType(), len(values)), ir.Undefined)
    for lane, value in enumerate(values):
        vec = builder.insert_element(vec, value, ir.Constant(ir.IntType(32), lane))
    return vec


def _add_at(builder, data, offset, vec):
    ptr = builder.bitcast(builder.gep(data, [offset]), vec.type.as_pointer())
    builder.store(builder.fadd(builder.load(ptr, align=8), vec), ptr, align=8)


def _is_flat_f64(arr):
    return (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C"
            and arr.dtype == types.float64)


def _corner_splat(buf, b, di, dj, fx, fy, fz, x, lanes):
    """The typing and code of a trilinear splat whose corner pairs along k are vectors:
    ``lanes(builder, gz, fz, x, one)`` gives (zz, mm), the pair's z weights and the
    factor after them; each (i, j) corner adds ((x_a y_b) zz) mm at its offset (b, then
    + dj, + di, + di + dj)."""
    if not (_is_flat_f64(buf) and all(isinstance(t, types.Integer) for t in (b, di, dj))
            and all(t == types.float64 for t in (fx, fy, fz, x))):
        return None
    sig = types.void(buf, b, di, dj, fx, fy, fz, x)

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        b, di, dj, fx, fy, fz, x = args[1:]
        one = ir.Constant(ir.DoubleType(), 1.0)
        gx, gy, gz = (builder.fsub(one, f) for f in (fx, fy, fz))
        zz, mm = lanes(builder, gz, fz, x, one)
        width = zz.type.count
        for xa, yb, offset in ((gx, gy, b), (gx, fy, builder.add(b, dj)),
                               (fx, gy, builder.add(b, di)),
                               (fx, fy, builder.add(builder.add(b, di), dj))):
            s = builder.fmul(xa, yb)
            w = builder.fmul(builder.fmul(_lanes(builder, (s,) * width), zz), mm)
            _add_at(builder, data, offset, w)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def splat_pairs(typingctx, buf, b, di, dj, fx, fy, fz, value):
    """The trilinear splat of one sample into an interleaved (weight, weight * value) flat
    buffer (P2G onto one face grid): corner (i, j, k) at offset b, strides (di, dj, 2),
    x_0 = 1 - fx, x_1 = fx (and so on). The weights of the corners (a, b, c) are
    ((x_a * y_b) * z_c) and those times value, each rounded as the scalar expressions
    round; the k-pairs of each (i, j) corner are computed and added as one vector of
    four: (x_a y_b) times (gz, gz, fz, fz), times (1, value, 1, value)."""
    return _corner_splat(buf, b, di, dj, fx, fy, fz, value, lambda builder, gz, fz, v, one: (
        _lanes(builder, (gz, gz, fz, fz)), _lanes(builder, (one, v, one, v))))


@intrinsic
def splat_cells(typingctx, buf, b, di, dj, fx, fy, fz, scale):
    """The trilinear splat of ``scale`` into a flat cell buffer: corner (i, j, k) at
    offset b, strides (di, dj, 1); weight ((x_a * y_b) * z_c) * scale rounded as the
    scalar expression, the k-pairs as one vector of two."""
    return _corner_splat(buf, b, di, dj, fx, fy, fz, scale, lambda builder, gz, fz, m, one: (
        _lanes(builder, (gz, fz)), _lanes(builder, (m, m))))
