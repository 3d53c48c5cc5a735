"""Compiled kernels of the field (paper section 5.2): Hermite–Birkhoff RBF evaluation on
points and lattices, bicubic upsampling and the grid's error samples.

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.field.hbrbf` validate, allocate and document); ``cache=True``; every kernel
has a NumPy twin in ``tests/naive.py`` that the tests compare against.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402, F401  (used by the sections below)
import numpy as np  # noqa: F401
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from .._shared.compiling import declared  # noqa: E402


# -- field: Hermite–Birkhoff RBF evaluation (paper section 5.2) ----------------
#
# The field is evaluated in normalised coordinates u = (x - c) * inv_s (see
# rgbnwarp.field): ``norm = (cx, cy, inv_s)``.  The fitted coefficients come
# packed, one row per sample (all already multiplied where that saves work):
#
#   vals (M, 6): ux, uy, w0, w1, 3*w0, 3*w1                 value samples y_j
#   herm (K, 10): ux, uy, a0, a1, 3*a0, 3*a1,                Hermite samples x_i
#                 3*b[0,0], 3*b[0,1], 3*b[1,0], 3*b[1,1]     (b[k, n] = beta_i,n for F_k)
#   poly (2, 3): F_k += poly[k,0]*ux + poly[k,1]*uy + poly[k,2]
#
# psi(v) = |v|^3, grad psi = 3|v| v, Hessian 3(|v| I + v v^T/|v|).  With
# d = u - (sample), r = |d|, per pixel and value sample:
#   F_k += w_k r^3,   dF_k/du_x += 3 w_k r d_x,   dF_k/du_y += (3 w_k d_y) r;
# per Hermite sample (F_k += a_k psi(d) - <b_k, grad psi(d)>), with
# bd_k = 3 <b_k, d> and s_k = (3 a_k r^2 - bd_k) / r:
#   F_k += r (a_k r^2 - bd_k),   dF_k/du_j += s_k d_j - r (3 b_kj).
#
# How it is computed, and why (measurements: benchmarks/README.md, "The warping field"):
#
# - Register tiles. One pass takes 8 pixels, holds their six sums in vector
#   registers, and runs through every sample before storing them (pixels
#   outer, samples inner), so no sum is stored per sample: stores cost about
#   three FMAs each on AVX-512 machines. LLVM does not vectorise an outer loop, so the tile
#   is written out as <8 x double> LLVM IR (_FieldLanes, _value_terms,
#   _hermite_terms), whose arithmetic reads like the formulas above.
# - No square root unit. |d| comes from the AVX-512 reciprocal square root
#   estimate vrsqrt14pd (relative error < 2^-14) refined in float64:
#   r = t (1 + e/2 + 3e^2/8 + 5e^3/16), t = r2 y, e = 1 - t y (truncation
#   error 35e^4/128 < 7e-17): within 1 ulp of the rounded square root (2 ulp
#   for the Hermite terms' r = r2 (1/r); 1/r itself within 1 ulp), so the
#   Hermite terms need no division. Finite for |d| up to ~1e154 normalised
#   units (r2 overflows beyond). CPUs without AVX-512 get the exact
#   vsqrtpd and one division instead (_RSQRT14 is decided at import; Numba's
#   cache is keyed by CPU, so a cached kernel never runs on the wrong one).
# - Row tiles. The grid kernels take tiles along one pixel row, where d_y is
#   the same for every pixel: per row and sample, d_y^2 and the products with
#   d_y are table entries (_row_tables), which saves four operations per value
#   pair and four per Hermite pair. The point kernels compute the same
#   products per pixel in the same order, so a grid pixel and the same point
#   evaluated by field_eval_points give identical bits.
# - r2 = d_x^2 + (d_y^2 + 1e-300): the tiny term keeps the estimate finite
#   where a pixel sits exactly on a sample (r = 1e-150 instead of 0: r^3
#   underflows to 0 and the 1/r terms stay below 1e-140 of the others)
#   without a max per pair; for a pixel that is not within 1e-140 of a sample
#   it is far below half an ulp of r2.
# - Exact IEEE arithmetic everywhere (fused multiply-adds spelled out, no
#   fast-math), so results do not depend on the tile size or the thread count.
#
# Per pixel and sample that is 17 arithmetic vector operations for a value
# sample and 28 for a Hermite one (plus broadcast loads of the table entries).

_FIELD_BLOCK = 256  # pixels per block (a multiple of _LANES)
_LANES = 8  # doubles per vector register
_TINY = 1e-300
# The wrappers in rgbnwarp.field launch these through rgbnwarp._shared.parallel.run with
# chunks of _parallel.BLOCKS iterations (see there why).


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c with one rounding (llvm.fma): exact IEEE semantics, not fast-math.

    Numba's fastmath=False forbids LLVM to contract a * b + c by itself; spelling
    the fused operation out keeps the results reproducible while cutting the
    floating-point work of the loops by about a third.
    """
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


def _has_avx512():
    """Whether numba compiles for a CPU with AVX-512 (decides _RSQRT14 at import).

    NUMBA_CPU_NAME / NUMBA_CPU_FEATURES (portable caches) are honoured: a named
    target counts as AVX-512 only when its feature list says ``+avx512f``.
    """
    features = nb.config.CPU_FEATURES
    if features is None and nb.config.CPU_NAME is not None:
        features = ""  # a named CPU with its default features: take the portable path
    if features is None:
        try:
            from llvmlite import binding

            features = binding.get_host_cpu_features().flatten()
        except Exception:  # no feature query on this platform: keep the portable path
            return False
    return "+avx512f" in features.split(",")


_RSQRT14 = _has_avx512()

_DOUBLE = ir.DoubleType()
_VEC = ir.VectorType(_DOUBLE, _LANES)
_I32 = ir.IntType(32)


class _FieldLanes:
    """<8 x double> arithmetic for the field tiles, emitted with an llvmlite builder.

    Every operation is exact IEEE (no fast-math flags). ``estimate`` selects
    how |d| is found: the AVX-512 estimate plus float64 refinement, or the
    square root instruction and a division.
    """

    def __init__(self, builder, estimate):
        self.b = builder
        self.estimate = estimate
        module = builder.module
        self._fma = cgutils.get_or_insert_function(module, ir.FunctionType(_VEC, [_VEC] * 3), "llvm.fma.v8f64")
        if estimate:
            self._rsqrt = cgutils.get_or_insert_function(
                module, ir.FunctionType(_VEC, [_VEC, _VEC, ir.IntType(8)]), "llvm.x86.avx512.rsqrt14.pd.512"
            )
        else:
            self._sqrt = cgutils.get_or_insert_function(module, ir.FunctionType(_VEC, [_VEC]), "llvm.sqrt.v8f64")

    def const(self, c):
        return ir.Constant(_VEC, [float(c)] * _LANES)

    def scalar(self, ptr, i):
        """ptr[i] in every lane (LLVM folds it into the instruction as a broadcast load)."""
        s = self.b.load(self.b.gep(ptr, [i]))
        v = self.b.insert_element(ir.Constant(_VEC, ir.Undefined), s, ir.Constant(_I32, 0))
        mask = ir.Constant(ir.VectorType(_I32, _LANES), [0] * _LANES)
        return self.b.shuffle_vector(v, ir.Constant(_VEC, ir.Undefined), mask)

    def load(self, ptr, i):
        return self.b.load(self.b.bitcast(self.b.gep(ptr, [i]), _VEC.as_pointer()), align=8)

    def store(self, v, ptr, i):
        self.b.store(v, self.b.bitcast(self.b.gep(ptr, [i]), _VEC.as_pointer()), align=8)

    def fma(self, a, b, c):
        return self.b.call(self._fma, [a, b, c])

    def mul(self, a, b):
        return self.b.fmul(a, b)

    def sub(self, a, b):
        return self.b.fsub(a, b)

    def add(self, a, b):
        return self.b.fadd(a, b)

    def neg(self, a):
        return self.b.fneg(a)

    def root(self, r2):
        """|d| from r2 = |d|^2 > 0 (see the section comment)."""
        if not self.estimate:
            return self.b.call(self._sqrt, [r2])
        t, e, p, _ = self._estimate(r2)
        return self.fma(self.mul(t, e), p, t)

    def root_inv(self, r2):
        """(|d|, 1/|d|) from r2 = |d|^2 > 0."""
        if not self.estimate:
            r = self.b.call(self._sqrt, [r2])
            return r, self.b.fdiv(self.const(1.0), r)
        _, e, p, y = self._estimate(r2)
        iv = self.fma(self.mul(y, e), p, y)
        return self.mul(r2, iv), iv

    def _estimate(self, r2):
        y = self.b.call(self._rsqrt, [r2, self.const(0.0), ir.Constant(ir.IntType(8), -1)])
        t = self.mul(r2, y)
        e = self.fma(self.neg(t), y, self.const(1.0))
        p = self.fma(e, self.fma(e, self.const(0.3125), self.const(0.375)), self.const(0.5))
        return t, e, p, y


def _value_terms(L, entry, x, y, sums, row):
    """Add one value sample's terms to the six sums of a pixel vector.

    entry(k): table entry k of the sample, in every lane. Row tables
    (_row_tables) hold cx, dy^2 + tiny, w0, w1, 3w0, 3w1, 3w0 dy, 3w1 dy;
    point tables are ``vals`` (ux, uy, w0, w1, 3w0, 3w1) and y is the pixels' uy.
    """
    dx = L.sub(x, entry(0))
    if row:
        r2 = L.fma(dx, dx, entry(1))
        q0, q1 = entry(6), entry(7)
    else:
        dy = L.sub(y, entry(1))
        r2 = L.fma(dx, dx, L.fma(dy, dy, L.const(_TINY)))
        q0, q1 = L.mul(entry(4), dy), L.mul(entry(5), dy)
    r = L.root(r2)
    r3 = L.mul(r2, r)
    g = L.mul(r, dx)
    f0, f1, j00, j01, j10, j11 = sums
    return (
        L.fma(entry(2), r3, f0),
        L.fma(entry(3), r3, f1),
        L.fma(entry(4), g, j00),
        L.fma(q0, r, j01),
        L.fma(entry(5), g, j10),
        L.fma(q1, r, j11),
    )


def _hermite_terms(L, entry, x, y, sums, row):
    """Add one Hermite sample's terms to the six sums of a pixel vector.

    Row tables hold cx, dy^2 + tiny, dy, a0, a1, 3a0, 3a1, B00, B10, B01 dy,
    B11 dy, -B00, -B01, -B10, -B11 (B = 3 beta, see the section comment);
    point tables are ``herm``.
    """
    dx = L.sub(x, entry(0))
    if row:
        r2 = L.fma(dx, dx, entry(1))
        dy = entry(2)
        a0, a1, ta0, ta1, b00, b10 = (entry(k) for k in range(3, 9))
        e0, e1 = entry(9), entry(10)
        n00, n01, n10, n11 = (entry(k) for k in range(11, 15))
    else:
        dy = L.sub(y, entry(1))
        r2 = L.fma(dx, dx, L.fma(dy, dy, L.const(_TINY)))
        a0, a1, ta0, ta1, b00, b10 = (entry(k) for k in (2, 3, 4, 5, 6, 8))
        e0, e1 = L.mul(entry(7), dy), L.mul(entry(9), dy)
        n00, n01, n10, n11 = (L.neg(entry(k)) for k in (6, 7, 8, 9))
    r, iv = L.root_inv(r2)
    bd0 = L.fma(b00, dx, e0)
    bd1 = L.fma(b10, dx, e1)
    s0 = L.mul(L.fma(ta0, r2, L.neg(bd0)), iv)
    s1 = L.mul(L.fma(ta1, r2, L.neg(bd1)), iv)
    f0, f1, j00, j01, j10, j11 = sums
    return (
        L.fma(r, L.fma(a0, r2, L.neg(bd0)), f0),
        L.fma(r, L.fma(a1, r2, L.neg(bd1)), f1),
        L.fma(s0, dx, L.fma(n00, r, j00)),
        L.fma(s0, dy, L.fma(n01, r, j01)),
        L.fma(s1, dx, L.fma(n10, r, j10)),
        L.fma(s1, dy, L.fma(n11, r, j11)),
    )


def _make_field_tiles(row, estimate=_RSQRT14, terms=(None, None)):
    """The intrinsic ``tiles(bx, by, nvec, vt, ht, acc)``.

    ``terms``: the (value, Hermite) term functions (default: the field's and its Jacobian's,
    :func:`_value_terms`, :func:`_hermite_terms`; the Hessian's are
    :func:`_hessian_value_terms`, :func:`_hessian_hermite_terms`).

    For pixel vectors v < nvec at normalised x = bx[8v:8v+8]
    and y = by[8v:8v+8] (row=False) or the row's y (row=True; ``by`` unused),
    adds every value sample (table vt) and Hermite sample (table ht) to
    acc[k, 8v:8v+8], k = F0, F1, J00, J01, J10, J11 (J in normalised units).
    Tables and acc are C-contiguous float64; nothing is checked.
    """

    value_terms = terms[0] or _value_terms
    hermite_terms = terms[1] or _hermite_terms

    @intrinsic
    def tiles(typingctx, bx, by, nvec, vt, ht, acc):
        # the IR indexes every array as contiguous memory: refuse anything else
        if not all(isinstance(a, types.Array) and a.layout == "C" for a in (bx, vt, ht, acc)):
            return None
        if not row and not (isinstance(by, types.Array) and by.layout == "C"):
            return None
        sig = types.none(bx, by, nvec, vt, ht, acc)

        def codegen(context, builder, signature, args):
            L = _FieldLanes(builder, estimate)
            arrays = [context.make_array(t)(context, builder, a) if isinstance(t, types.Array) else None
                      for t, a in zip(signature.args, args)]
            abx, aby, _, avt, aht, aacc = arrays
            intp = context.get_value_type(types.intp)

            def n(k):
                return ir.Constant(intp, k)

            def dim(a, k):
                return builder.extract_value(a.shape, k)

            stride = dim(aacc, 1)
            slots = [cgutils.alloca_once(builder, _VEC) for _ in range(6)]
            with cgutils.for_range(builder, args[2]) as vec:
                off = builder.mul(vec.index, n(_LANES))
                rows = [builder.add(builder.mul(n(k), stride), off) for k in range(6)]
                x = L.load(abx.data, off)
                y = None if row else L.load(aby.data, off)
                for k in range(6):
                    builder.store(L.load(aacc.data, rows[k]), slots[k])
                for table, terms in ((avt, value_terms), (aht, hermite_terms)):
                    width = dim(table, 1)
                    with cgutils.for_range(builder, dim(table, 0)) as sample:
                        base = builder.mul(sample.index, width)

                        def entry(k, base=base, table=table):
                            return L.scalar(table.data, builder.add(base, n(k)))

                        sums = terms(L, entry, x, y, [builder.load(s) for s in slots], row)
                        for s, v in zip(slots, sums):
                            builder.store(v, s)
                for k in range(6):
                    L.store(builder.load(slots[k]), aacc.data, rows[k])
            # 512-bit registers: LLVM's tuning for AVX-512 CPUs otherwise splits
            # <8 x double> into two 256-bit halves. llvmlite validates attribute
            # names against a fixed list that lacks these string attributes,
            # hence the plain set.add; should a future llvmlite store attributes
            # differently, keep its default width rather than fail.
            try:
                set.add(builder.function.attributes, '"prefer-vector-width"="512"')
                set.add(builder.function.attributes, '"min-legal-vector-width"="512"')
            except TypeError:
                pass
            return context.get_dummy_value()

        return sig, codegen

    return tiles


_field_tiles_row = _make_field_tiles(row=True)
_field_tiles_points = _make_field_tiles(row=False)


@nb.njit(cache=True, fastmath=False)
def _row_tables(yv, vals, herm):
    """Per-row sample tables for _field_tiles_row (layouts in _value_terms and
    _hermite_terms) at normalised row coordinate yv."""
    nv = vals.shape[0]
    vt = np.empty((nv, 8))
    for k in range(nv):
        dy = yv - vals[k, 1]
        vt[k, 0] = vals[k, 0]
        vt[k, 1] = _fma(dy, dy, _TINY)
        for c in range(2, 6):
            vt[k, c] = vals[k, c]
        vt[k, 6] = vals[k, 4] * dy
        vt[k, 7] = vals[k, 5] * dy
    nh = herm.shape[0]
    ht = np.empty((nh, 15))
    for k in range(nh):
        dy = yv - herm[k, 1]
        ht[k, 0] = herm[k, 0]
        ht[k, 1] = _fma(dy, dy, _TINY)
        ht[k, 2] = dy
        for c in range(4):
            ht[k, 3 + c] = herm[k, 2 + c]
        ht[k, 7] = herm[k, 6]
        ht[k, 8] = herm[k, 8]
        ht[k, 9] = herm[k, 7] * dy
        ht[k, 10] = herm[k, 9] * dy
        for c in range(4):
            ht[k, 11 + c] = -herm[k, 6 + c]
    return vt, ht


@nb.njit(cache=True, fastmath=False)
def _field_store(acc, m, inv_s, F, J, start):
    for p in range(m):
        n = start + p
        F[n, 0] = acc[0, p]
        F[n, 1] = acc[1, p]
        # chain rule for u = (x - c) * inv_s
        J[n, 0, 0] = acc[2, p] * inv_s
        J[n, 0, 1] = acc[3, p] * inv_s
        J[n, 1, 0] = acc[4, p] * inv_s
        J[n, 1, 1] = acc[5, p] * inv_s


@nb.njit(cache=True, fastmath=False, inline="always")
def _start_sums(acc, bx, poly):
    """Start the six sums (6, n) with the linear polynomial: acc[k] holds
    poly[k, 1] * y + poly[k, 2] on entry and gets poly[k, 0] * x added (one
    rounding, the same for grid and point tiles); the J rows get its gradient."""
    for p in range(acc.shape[1]):
        acc[0, p] = _fma(poly[0, 0], bx[p], acc[0, p])
        acc[1, p] = _fma(poly[1, 0], bx[p], acc[1, p])
        acc[2, p] = poly[0, 0]
        acc[3, p] = poly[0, 1]
        acc[4, p] = poly[1, 0]
        acc[5, p] = poly[1, 1]


# _field_points_block and _field_grid_row have one signature each: the parallel callers pass
# their prange index as uint64, the serial ones an int64 (a compile of the whole tile each).
@declared("void(f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1], i8)",
          cache=True, fastmath=False)
def _field_points_block(q, norm, vals, herm, poly, F, J, blk):
    """Points blk*_FIELD_BLOCK ... of q (N, 2) into F (N, 2), J (N, 2, 2)."""
    inv_s = norm[2]
    start = blk * _FIELD_BLOCK
    m = min(_FIELD_BLOCK, q.shape[0] - start)
    bx = np.zeros(_FIELD_BLOCK)  # padding lanes evaluate harmlessly at u = 0
    by = np.zeros(_FIELD_BLOCK)
    for p in range(m):
        bx[p] = (q[start + p, 0] - norm[0]) * inv_s
        by[p] = (q[start + p, 1] - norm[1]) * inv_s
    acc = np.empty((6, _FIELD_BLOCK))
    for p in range(_FIELD_BLOCK):
        acc[0, p] = _fma(poly[0, 1], by[p], poly[0, 2])
        acc[1, p] = _fma(poly[1, 1], by[p], poly[1, 2])
    _start_sums(acc, bx, poly)
    tiles = -(-m // _LANES)
    _field_tiles_points(bx, by, tiles, vals, herm, acc)
    _field_store(acc, m, inv_s, F, J, start)


@declared("void(f8, f8, f8, i8, f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, :, ::1], "
          "i8)", cache=True, fastmath=False)
def _field_grid_row(x0, y0, step, width, norm, vals, herm, poly, F, J, row):
    """Row ``row`` of the lattice x = x0 + step * col, y = y0 + step * row
    (flat pixel n = row * width + col), in blocks of _FIELD_BLOCK pixels that
    share the row's sample tables."""
    inv_s = norm[2]
    yv = (y0 + step * row - norm[1]) * inv_s
    vt, ht = _row_tables(yv, vals, herm)
    f0 = _fma(poly[0, 1], yv, poly[0, 2])
    f1 = _fma(poly[1, 1], yv, poly[1, 2])
    bx = np.zeros(_FIELD_BLOCK)  # padding lanes (stale or zero) evaluate harmlessly
    acc = np.empty((6, _FIELD_BLOCK))
    for c0 in range(0, width, _FIELD_BLOCK):
        m = min(_FIELD_BLOCK, width - c0)
        for p in range(m):
            bx[p] = (x0 + step * (c0 + p) - norm[0]) * inv_s
        acc[0] = f0
        acc[1] = f1
        _start_sums(acc, bx, poly)
        tiles = -(-m // _LANES)
        _field_tiles_row(bx, yv, tiles, vt, ht, acc)
        _field_store(acc, m, inv_s, F, J, row * width + c0)


@nb.njit(cache=True, fastmath=False, parallel=True)
def field_eval_points(q, norm, vals, herm, poly, F, J):
    """F (N, 2), J (N, 2, 2) (pixel units) of the field at the points q (N, 2) (x, y)."""
    for blk in nb.prange(-(-q.shape[0] // _FIELD_BLOCK)):
        _field_points_block(q, norm, vals, herm, poly, F, J, blk)


@nb.njit(cache=True, fastmath=False)
def field_eval_points_serial(q, norm, vals, herm, poly, F, J):
    """field_eval_points on one thread: for small batches, where starting the
    thread team costs more than it saves (and much more when a core is busy)."""
    for blk in range(-(-q.shape[0] // _FIELD_BLOCK)):
        _field_points_block(q, norm, vals, herm, poly, F, J, blk)


@nb.njit(cache=True, fastmath=False, parallel=True)
def field_eval_grid(x0, y0, step, width, norm, vals, herm, poly, F, J):
    """F (H*W, 2), J (H*W, 2, 2) at the lattice x = x0 + step*col, y = y0 + step*row.

    Pixel n of the flat outputs is (row, col) = divmod(n, width).
    """
    for row in nb.prange(F.shape[0] // width):
        _field_grid_row(x0, y0, step, width, norm, vals, herm, poly, F, J, row)


@nb.njit(cache=True, fastmath=False)
def field_eval_grid_serial(x0, y0, step, width, norm, vals, herm, poly, F, J):
    """field_eval_grid on one thread (small lattices)."""
    for row in range(F.shape[0] // width):
        _field_grid_row(x0, y0, step, width, norm, vals, herm, poly, F, J, row)


_UPSAMPLE_BAND = 4  # lattice intervals (output rows / step) per parallel task


@nb.njit(cache=True, fastmath=False, parallel=True)
def cubic_upsample(G, wy, wx, out):
    """Separable 4-tap upsampling of a lattice of C-channel values to every pixel.

    G (Hl, Wl, C): values at lattice node (l, m), which sits at output pixel
    (row, col) = ((l - 1) * step, (m - 1) * step) (one ring of nodes outside
    the window). wy, wx (step, 4): tap weights for each phase ``row % step`` /
    ``col % step`` (values or derivatives). Output pixel (r, c) reads nodes
    r // step + 0..3 and c // step + 0..3. out (H, W, C), C-contiguous.

    One parallel task per band of _UPSAMPLE_BAND lattice intervals: the
    horizontal pass runs on the band's lattice rows (band + 3 of them: 3 of
    every 7 are done twice, ~20 % on top of the vertical pass at step 8) into
    a local buffer; the vertical pass, which writes
    every output value, is then four fused multiply-adds over contiguous
    memory. One parallel region in all: each region waits for its slowest
    thread, which costs a whole time slice when another process has taken a core.
    """
    C = G.shape[2]
    H = out.shape[0]
    W = out.shape[1]
    step = wy.shape[0]
    wcol = np.empty((W, 4))
    base = np.empty(W, np.int64)
    for c in range(W):
        lx = c // step
        base[c] = lx * C
        for b in range(4):
            wcol[c, b] = wx[c - lx * step, b]
    intervals = (H + step - 1) // step
    bands = (intervals + _UPSAMPLE_BAND - 1) // _UPSAMPLE_BAND
    for band in nb.prange(bands):
        l0 = band * _UPSAMPLE_BAND
        l1 = min(l0 + _UPSAMPLE_BAND, intervals)
        tmp = np.empty((l1 - l0 + 3, W * C))
        for k in range(l1 - l0 + 3):
            g = G[l0 + k].ravel()
            t = tmp[k]
            # the channel count spelled out for F (2) and J (4): one vector op per tap
            if C == 4:
                for c in range(W):
                    for ch in range(4):
                        t[4 * c + ch] = _taps4(wcol[c], g, base[c] + ch, 4)
            elif C == 2:
                for c in range(W):
                    for ch in range(2):
                        t[2 * c + ch] = _taps4(wcol[c], g, base[c] + ch, 2)
            else:
                for c in range(W):
                    for ch in range(C):
                        t[C * c + ch] = _taps4(wcol[c], g, base[c] + ch, C)
        for r in range(l0 * step, min(l1 * step, H)):
            ly = r // step - l0
            fy = r - (ly + l0) * step
            w0 = wy[fy, 0]
            w1 = wy[fy, 1]
            w2 = wy[fy, 2]
            w3 = wy[fy, 3]
            t0 = tmp[ly]
            t1 = tmp[ly + 1]
            t2 = tmp[ly + 2]
            t3 = tmp[ly + 3]
            o = out[r].ravel()
            for i in range(W * C):
                o[i] = _fma(w0, t0[i], _fma(w1, t1[i], _fma(w2, t2[i], w3 * t3[i])))


@nb.njit(cache=True, fastmath=False, inline="always")
def _taps4(w, t, k, stride):
    """w[0] t[k] + w[1] t[k + stride] + w[2] t[k + 2 stride] + w[3] t[k + 3 stride]."""
    return _fma(w[0], t[k], _fma(w[1], t[k + stride], _fma(w[2], t[k + 2 * stride], w[3] * t[k + 3 * stride])))


@nb.njit(cache=True, fastmath=False)
def grid_errors(F, J, rows, cols, Fe, Je, ef, ej):
    """Errors of an upsampled field at window pixels (rows[i], cols[i]) against
    the exact Fe (n, 2), Je (n, 2, 2): ef[i] = |F - Fe| (px), ej[i] = the largest
    |J - Je| entry. F (H, W, 2), J (H, W, 2, 2)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        c = cols[i]
        d0 = F[r, c, 0] - Fe[i, 0]
        d1 = F[r, c, 1] - Fe[i, 1]
        ef[i] = np.sqrt(d0 * d0 + d1 * d1)
        m = 0.0
        for a in range(2):
            for b in range(2):
                d = abs(J[r, c, a, b] - Je[i, a, b])
                if d > m or d != d:  # a NaN wins and stays, as in NumPy's max
                    m = d
        ej[i] = m


# -- field: second derivatives (the scale depth model, rgbnwarp.transport.depth) ------------
#
# The scale depth model needs the gradient of det(DW), hence the field's second derivatives.
# In normalised units, with d = u - (sample), r = |d| and the unit direction e = d / r:
#   d2 psi / du_i du_j = 3 (r delta_ij + d_i e_j)
#   d/du_m of it       = 3 (delta_ij e_m + delta_im e_j + delta_jm e_i - e_i e_j e_m)
# so, with W_k = 3 w_k, A_k = 3 a_k and B_k = 3 b_k (b[k, n] = beta_i,n for F_k):
#   value sample    H_k,ij += W_k (r delta_ij + d_i e_j)
#   Hermite sample  H_k,ij += A_k (r delta_ij + d_i e_j)
#                             - (delta_ij <B_k, e> + B_ki e_j + B_kj e_i) + e_i e_j <B_k, e>
# Written with e (bounded by 1) rather than 1/r^3, so a pixel on a sample (r = 1e-150 from
# the tiny term, as in the field's tiles) gets finite terms: e = 0 there. The linear
# polynomial has no second derivative. The tables (HBRBFField._hessian_tables): hvals (M, 4)
# ux, uy, 3w0, 3w1; hherm (K, 12) ux, uy, 3a0, 3a1, B00, B01, B10, B11, 2B00, 2B01, 2B10, 2B11.
# The same register tiles as the field (_make_field_tiles with these terms; about 18 vector
# operations per pair), point tiles only: a grid row fills its y vector with the row's y, so a
# grid pixel and the same point evaluated alone give the same bits.


def _hessian_prelude(L, entry, x, y):
    """(r, e_x, e_y, d_x e_x + r, d_x e_y, d_y e_y + r) of a pixel vector and one sample."""
    dx = L.sub(x, entry(0))
    dy = L.sub(y, entry(1))
    r2 = L.fma(dx, dx, L.fma(dy, dy, L.const(_TINY)))
    r, iv = L.root_inv(r2)
    ex = L.mul(dx, iv)
    ey = L.mul(dy, iv)
    return ex, ey, L.fma(dx, ex, r), L.mul(dx, ey), L.fma(dy, ey, r)


def _hessian_value_terms(L, entry, x, y, sums, row):
    """Add one value sample's second derivatives to the six sums (F0xx, F0xy, F0yy, F1xx,
    F1xy, F1yy) of a pixel vector; table ``hvals``: ux, uy, 3w0, 3w1."""
    _, _, exx, exy, eyy = _hessian_prelude(L, entry, x, y)
    t0, t1 = entry(2), entry(3)
    s = sums
    return (L.fma(t0, exx, s[0]), L.fma(t0, exy, s[1]), L.fma(t0, eyy, s[2]),
            L.fma(t1, exx, s[3]), L.fma(t1, exy, s[4]), L.fma(t1, eyy, s[5]))


def _hessian_hermite_terms(L, entry, x, y, sums, row):
    """Add one Hermite sample's second derivatives to the six sums; table ``hherm``: ux, uy,
    3a0, 3a1, B00, B01, B10, B11, 2B00, 2B01, 2B10, 2B11 (B = 3 beta, B[k, n])."""
    ex, ey, exx, exy, eyy = _hessian_prelude(L, entry, x, y)
    out = []
    for k in range(2):
        a, bx_, by_, bx2, by2 = entry(2 + k), entry(4 + 2 * k), entry(5 + 2 * k), entry(8 + 2 * k), entry(9 + 2 * k)
        be = L.fma(bx_, ex, L.mul(by_, ey))  # <B_k, e>
        nbe = L.neg(be)
        exbe = L.mul(ex, be)
        eybe = L.mul(ey, be)
        s0, s1, s2 = sums[3 * k:3 * k + 3]
        # xx: A exx + e_x (e_x <B,e> - 2 B_x) - <B,e>; xy: A exy + e_y (e_x <B,e> - B_x) - B_y e_x;
        # yy: A eyy + e_y (e_y <B,e> - 2 B_y) - <B,e>
        out += [L.fma(a, exx, L.fma(ex, L.sub(exbe, bx2), L.add(nbe, s0))),
                L.fma(a, exy, L.fma(ey, L.sub(exbe, bx_), L.fma(L.neg(by_), ex, s1))),
                L.fma(a, eyy, L.fma(ey, L.sub(eybe, by2), L.add(nbe, s2)))]
    return tuple(out)


_hessian_tiles = _make_field_tiles(row=False, terms=(_hessian_value_terms, _hessian_hermite_terms))


@nb.njit(cache=True, fastmath=False)
def _hessian_block(bx, by, m, hvals, hherm, acc):
    """The six second-derivative sums (6, _FIELD_BLOCK) of the m pixels (bx, by)
    (normalised; padding lanes evaluate harmlessly), from zero."""
    for k in range(6):
        for p in range(acc.shape[1]):
            acc[k, p] = 0.0
    _hessian_tiles(bx, by, -(-m // _LANES), hvals, hherm, acc)


@nb.njit(cache=True, fastmath=False)
def _hessian_store(acc, m, inv_s2, out, start):
    """out[start + p, k, c] = acc[3k + c, p] * inv_s^2 (chain rule for u = (x - c) inv_s)."""
    for p in range(m):
        n = start + p
        for k in range(2):
            for c in range(3):
                out[n, k, c] = acc[3 * k + c, p] * inv_s2


@nb.njit(cache=True, fastmath=False)
def _hessian_points_block(q, norm, vals, herm, out, blk):
    inv_s = norm[2]
    start = blk * _FIELD_BLOCK
    m = min(_FIELD_BLOCK, q.shape[0] - start)
    bx = np.zeros(_FIELD_BLOCK)
    by = np.zeros(_FIELD_BLOCK)
    for p in range(m):
        bx[p] = (q[start + p, 0] - norm[0]) * inv_s
        by[p] = (q[start + p, 1] - norm[1]) * inv_s
    acc = np.empty((6, _FIELD_BLOCK))
    _hessian_block(bx, by, m, vals, herm, acc)
    _hessian_store(acc, m, inv_s * inv_s, out, start)


@nb.njit(cache=True, fastmath=False)
def _hessian_grid_row(x0, y0, step, width, norm, vals, herm, out, row):
    inv_s = norm[2]
    yv = (y0 + step * row - norm[1]) * inv_s
    bx = np.zeros(_FIELD_BLOCK)  # padding lanes (stale or zero) evaluate harmlessly
    by = np.full(_FIELD_BLOCK, yv)
    acc = np.empty((6, _FIELD_BLOCK))
    for c0 in range(0, width, _FIELD_BLOCK):
        m = min(_FIELD_BLOCK, width - c0)
        for p in range(m):
            bx[p] = (x0 + step * (c0 + p) - norm[0]) * inv_s
        _hessian_block(bx, by, m, vals, herm, acc)
        _hessian_store(acc, m, inv_s * inv_s, out, row * width + c0)


@nb.njit(cache=True, fastmath=False, parallel=True)
def field_hessian_points(q, norm, vals, herm, out):
    """out (N, 2, 3): (F_k,xx, F_k,xy, F_k,yy) in pixel units at the points q (N, 2) (x, y);
    ``vals``, ``herm``: the Hessian tables hvals, hherm (see the section comment)."""
    for blk in nb.prange(-(-q.shape[0] // _FIELD_BLOCK)):
        _hessian_points_block(q, norm, vals, herm, out, blk)


@nb.njit(cache=True, fastmath=False)
def field_hessian_points_serial(q, norm, vals, herm, out):
    """field_hessian_points on one thread (small batches)."""
    for blk in range(-(-q.shape[0] // _FIELD_BLOCK)):
        _hessian_points_block(q, norm, vals, herm, out, blk)


@nb.njit(cache=True, fastmath=False, parallel=True)
def field_hessian_grid(x0, y0, step, width, norm, vals, herm, out):
    """out (H*W, 2, 3) at the lattice x = x0 + step*col, y = y0 + step*row (flat pixel n =
    row * width + col), as field_hessian_points gives each point."""
    for row in nb.prange(out.shape[0] // width):
        _hessian_grid_row(x0, y0, step, width, norm, vals, herm, out, row)


@nb.njit(cache=True, fastmath=False)
def field_hessian_grid_serial(x0, y0, step, width, norm, vals, herm, out):
    """field_hessian_grid on one thread (small lattices)."""
    for row in range(out.shape[0] // width):
        _hessian_grid_row(x0, y0, step, width, norm, vals, herm, out, row)
