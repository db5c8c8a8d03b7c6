"""Short-vector forms of the particle kernels' splats and samples and of the pressure
MLP's dense layers (numba intrinsics).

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


# ---------------------------------------------------------------- G2P's samples
# The gathers' k-pairs (offsets b and b + 1, side by side in memory) read as one vector
# and interpolated lane by lane: the nested lerps of ``interp.sample_flat``, each lane's
# operations the scalar expression's. Their products and sums carry LLVM's ``contract``
# flag, as those of a kernel compiled with fastmath={"contract"} do, so the backend fuses
# them into multiply-adds as it fuses the scalar ones: the numbers of sample_flat in such
# a kernel, bit for bit (test_fast_kernels). For those kernels only: in one compiled
# without the flag, the scalar expression rounds each product and these would not.

_CONTRACT = ("contract",)


def _load_vec(builder, data, offset, width):
    vt = ir.VectorType(ir.DoubleType(), width)
    return builder.load(builder.bitcast(builder.gep(data, [offset]), vt.as_pointer()), align=8)


def _lerp(builder, a, b, g, f):
    """a * g + b * f (with g = 1 - f: the lerp as sample_flat writes it), contractible."""
    return builder.fadd(builder.fmul(a, g, flags=_CONTRACT), builder.fmul(b, f, flags=_CONTRACT),
                        flags=_CONTRACT)


def _sample_typed(f, b, s0, s1, fx, fy, fz):
    return (_is_flat_f64(f) and all(isinstance(t, types.Integer) for t in (b, s0, s1))
            and all(t == types.float64 for t in (fx, fy, fz)))


def _pair_lerps(builder, load, b, s0, s1, fx, fy, fz, width):
    """The x and y lerps of a trilinear sample whose k-pairs are ``load(offset)`` vectors
    of ``width`` lanes: the vector of (c0, c1) pairs, and 1 - fz for the z lerp."""
    one = ir.Constant(ir.DoubleType(), 1.0)
    gx, gy, gz = (builder.fsub(one, t) for t in (fx, fy, fz))
    b10 = builder.add(b, s0)
    v00, v10 = load(b), load(b10)
    v01, v11 = load(builder.add(b, s1)), load(builder.add(b10, s1))
    GX, FX, GY, FY = (_lanes(builder, (t,) * width) for t in (gx, fx, gy, fy))
    c0 = _lerp(builder, v00, v10, GX, FX)  # (c00, c01): the k and k + 1 lerps along x
    c1 = _lerp(builder, v01, v11, GX, FX)  # (c10, c11)
    return _lerp(builder, c0, c1, GY, FY), gz  # (c0, c1) per field


@intrinsic
def sample_pairs(typingctx, f, b, s0, s1, fx, fy, fz):
    """``interp.sample_flat(f, b, s0, s1, fx, fy, fz)`` with each corner's k-pair loaded
    and lerped as one vector of two (for kernels compiled with fastmath={"contract"})."""
    if not _sample_typed(f, b, s0, s1, fx, fy, fz):
        return None
    sig = types.float64(f, b, s0, s1, fx, fy, fz)

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        c, gz = _pair_lerps(builder, lambda off: _load_vec(builder, data, off, 2), *args[1:], 2)
        i32 = ir.IntType(32)
        c0 = builder.extract_element(c, ir.Constant(i32, 0))
        c1 = builder.extract_element(c, ir.Constant(i32, 1))
        return _lerp(builder, c0, c1, gz, args[6])

    return sig, codegen


@intrinsic
def sample_two(typingctx, f, g, b, s0, s1, fx, fy, fz):
    """(``sample_flat(f, ...)``, ``sample_flat(g, ...)``) of two fields of one shape at one
    point (G2P's u and u_old): each corner's k-pairs of both as one vector of four,
    (f_k, f_k+1, g_k, g_k+1), lerped along x and y, then the z lerps of both as one of
    two (for kernels compiled with fastmath={"contract"})."""
    if not (_sample_typed(f, b, s0, s1, fx, fy, fz) and g == f):
        return None
    sig = types.UniTuple(types.float64, 2)(f, g, b, s0, s1, fx, fy, fz)

    def codegen(context, builder, signature, args):
        fd, gd = (context.make_array(t)(context, builder, a).data
                  for t, a in zip(signature.args[:2], args[:2]))
        i32 = ir.IntType(32)
        cat = ir.Constant(ir.VectorType(i32, 4), [0, 1, 2, 3])

        def load(off):
            return builder.shuffle_vector(_load_vec(builder, fd, off, 2),
                                          _load_vec(builder, gd, off, 2), cat)

        c, gz = _pair_lerps(builder, load, *args[2:], 4)  # (c0, c1 of f, c0, c1 of g)
        c0 = builder.shuffle_vector(c, c, ir.Constant(ir.VectorType(i32, 2), [0, 2]))
        c1 = builder.shuffle_vector(c, c, ir.Constant(ir.VectorType(i32, 2), [1, 3]))
        r = _lerp(builder, c0, c1, _lanes(builder, (gz, gz)), _lanes(builder, (args[7],) * 2))
        return context.make_tuple(builder, signature.return_type,
                                  [builder.extract_element(r, ir.Constant(i32, q)) for q in (0, 1)])

    return sig, codegen


# ---------------------------------------------------------------- the MLP's dense layers


def float32_lanes():
    """float32 lanes of the widest vectors this CPU has that LLVM will compile for it: 16
    with AVX-512F, else 8 (AVX2; elsewhere LLVM splits the vectors: the same numbers)."""
    try:
        from llvmlite import binding

        return 16 if binding.get_host_cpu_features().get("avx512f", False) else 8
    except Exception:  # (a build of llvmlite that cannot read the host's features)
        return 8


def _is_f32_c(arr, ndim):
    return (isinstance(arr, types.Array) and arr.ndim == ndim and arr.layout == "C"
            and arr.dtype == types.float32)


def dense_relu_rows(rows, block, lanes=8, relu=True):
    """An intrinsic ``f(W, bias, A, H, o, ni)``: ``rows`` outputs o .. o + rows - 1 of a dense
    layer with ReLU (``relu`` False: linear, the output layer) for ``block`` cells held
    feature-major (A: flat (ni, block), H: flat (nh, block), W: (nh, ni), all float32), each
    output's ``block // lanes`` vectors of ``lanes`` cells accumulated over the ni inputs as
    bias + W[o, 0] A[0] + W[o, 1] A[1] + ..., one fused multiply-add each (the plain loop's
    order, as LLVM compiles it with fastmath: the same numbers). The rows x vectors
    accumulators are independent chains (12 for rows 3 and a block of four vectors: enough
    to hide the multiply-add's latency), which LLVM's vectoriser does not make from the loop
    over one output. Each lane's sums are the same for any ``lanes``."""
    if block % lanes:
        raise ValueError(f"block {block} is not a multiple of {lanes} lanes")
    nv = block // lanes

    @intrinsic
    def dense(typingctx, W, bias, A, H, o, ni):
        if not (_is_f32_c(W, 2) and _is_f32_c(bias, 1) and _is_f32_c(A, 1)
                and _is_f32_c(H, 1) and isinstance(o, types.Integer)
                and isinstance(ni, types.Integer)):
            return None
        sig = types.void(W, bias, A, H, o, ni)

        def codegen(context, builder, signature, args):
            f32, i64, i32 = ir.FloatType(), ir.IntType(64), ir.IntType(32)
            vt = ir.VectorType(f32, lanes)
            Wd, bd, Ad, Hd = (context.make_array(t)(context, builder, a).data
                              for t, a in zip(signature.args[:4], args[:4]))
            o, ni = (context.cast(builder, a, t, types.int64)
                     for a, t in zip(args[4:], signature.args[4:]))
            name = f"llvm.fma.v{lanes}f32"
            fma = builder.module.globals.get(name) or ir.Function(
                builder.module, ir.FunctionType(vt, [vt, vt, vt]), name)
            spread = ir.Constant(ir.VectorType(i32, lanes), [0] * lanes)

            def splat(x):
                v = builder.insert_element(ir.Constant(vt, ir.Undefined), x, ir.Constant(i32, 0))
                return builder.shuffle_vector(v, ir.Constant(vt, ir.Undefined), spread)

            def c(x):
                return ir.Constant(i64, x)

            rows_o = [builder.add(o, c(r)) for r in range(rows)]
            init = [splat(builder.load(builder.gep(bd, [ro]))) for ro in rows_o]
            pre = builder.block
            loop = builder.append_basic_block("dense.loop")
            done = builder.append_basic_block("dense.done")
            builder.cbranch(builder.icmp_signed(">", ni, c(0)), loop, done)
            builder.position_at_end(loop)
            i = builder.phi(i64)
            i.add_incoming(c(0), pre)
            acc = [[builder.phi(vt) for _ in range(nv)] for _ in range(rows)]
            for r in range(rows):
                for v in range(nv):
                    acc[r][v].add_incoming(init[r], pre)
            base = builder.mul(i, c(block))
            a = [builder.load(builder.bitcast(builder.gep(Ad, [builder.add(base, c(v * lanes))]),
                                              vt.as_pointer()), align=4) for v in range(nv)]
            new = []
            for r in range(rows):
                w = splat(builder.load(builder.gep(Wd, [builder.add(builder.mul(rows_o[r], ni),
                                                                     i)])))
                new.append([builder.call(fma, [w, a[v], acc[r][v]]) for v in range(nv)])
            step = builder.add(i, c(1))
            end = builder.block
            i.add_incoming(step, end)
            for r in range(rows):
                for v in range(nv):
                    acc[r][v].add_incoming(new[r][v], end)
            builder.cbranch(builder.icmp_signed("<", step, ni), loop, done)
            builder.position_at_end(done)
            out = []
            for r in range(rows):  # (the phis first: LLVM wants them at the block's top)
                for v in range(nv):
                    s = builder.phi(vt)
                    s.add_incoming(init[r], pre)
                    s.add_incoming(new[r][v], end)
                    out.append(s)
            zero = ir.Constant(vt, [0.0] * lanes)
            for r in range(rows):
                for v in range(nv):
                    s = out[r * nv + v]
                    if relu:  # s if s > 0 else 0 (NaN gives 0, as the scalar comparison)
                        s = builder.select(builder.fcmp_ordered(">", s, zero), s, zero)
                    at = builder.add(builder.mul(rows_o[r], c(block)), c(v * lanes))
                    builder.store(s, builder.bitcast(builder.gep(Hd, [at]), vt.as_pointer()),
                                  align=4)
            return context.get_dummy_value()

        return sig, codegen

    return dense
