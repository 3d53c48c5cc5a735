"""Compiled per-pixel loops (Numba), private to rgbnwarp.

Rules for everything in this module:

- plain loops that write into output arrays the caller preallocated;
- no validation, no allocation of outputs, no Python objects: the public
  wrappers in the stage modules (``field``, ``deform``, ``shading``) validate
  their inputs, allocate, and document;
- ``cache=True`` so a new process loads machine code instead of compiling;
- every kernel has a slow NumPy twin in ``tests/naive.py`` that the tests
  compare against.

Sections follow the pipeline stages.
"""

from __future__ import annotations

from pathlib import Path as _Path

from . import _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402, F401  (used by the sections below)
import numpy as np  # noqa: F401
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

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
# How it is computed, and why (measured on the 2-core AVX-512 Xeon these
# numbers come from; benchmarks/field.py):
#
# - Register tiles. One pass takes 8 pixels, holds their six sums in vector
#   registers, and runs through every sample before storing them (pixels
#   outer, samples inner; 16 or 24 pixels per pass measured the same). The earlier
#   layout (samples outer, pixels inner, sums in memory) paid three 64-byte
#   stores per sample and pixel vector, and stores are slow on that machine
#   (about three FMAs each): a version that kept the sums in memory and only
#   swapped in the square-root estimate below was no faster; the register tile
#   with it is 1.5x faster. LLVM does not vectorise an outer loop, so the tile
#   is written out as <8 x double> LLVM IR (_FieldLanes, _value_terms,
#   _hermite_terms), whose arithmetic reads like the formulas above.
# - No square root unit. |d| comes from the AVX-512 reciprocal square root
#   estimate vrsqrt14pd (relative error < 2^-14) refined in float64:
#   r = t (1 + e/2 + 3e^2/8 + 5e^3/16), t = r2 y, e = 1 - t y (truncation
#   error 35e^4/128 < 7e-17): within 1 ulp of the rounded square root (2 ulp
#   for the Hermite terms' r = r2 (1/r); 1/r itself within 1 ulp), so the
#   Hermite terms need no division. Finite for |d| up to ~1e154 normalised
#   units (r2 overflows beyond), as before. CPUs without AVX-512 get the exact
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
# sample and 28 for a Hermite one (plus broadcast loads of the table entries); measured on one core, 0.5-0.7 ns and 0.8-0.9 ns, from
# 0.9-1.0 and 1.2-1.4 ns with the previous kernel in the same runs (the
# machine is shared, so absolute figures wander; README, "The warping field").

_FIELD_BLOCK = 256  # pixels per block (a multiple of _LANES)
_LANES = 8  # doubles per vector register
_TINY = 1e-300
# The wrappers in rgbnwarp.field launch these with numba.parallel_chunksize(4):
# small chunks keep both cores busy when a neighbour process steals one of them
# (numba's default splits the iterations statically).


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


def _make_field_tiles(row, estimate=_RSQRT14):
    """The intrinsic ``tiles(bx, by, nvec, vt, ht, acc)``.

    For pixel vectors v < nvec at normalised x = bx[8v:8v+8]
    and y = by[8v:8v+8] (row=False) or the row's y (row=True; ``by`` unused),
    adds every value sample (table vt) and Hermite sample (table ht) to
    acc[k, 8v:8v+8], k = F0, F1, J00, J01, J10, J11 (J in normalised units).
    Tables and acc are C-contiguous float64; nothing is checked.
    """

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
                for table, terms in ((avt, _value_terms), (aht, _hermite_terms)):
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


@nb.njit(cache=True, fastmath=False)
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


@nb.njit(cache=True, fastmath=False)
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


# -- deform: colour and normal transport (paper section 6) ---------------------
# The normal <-> height-gradient conversion lives here, once, as two scalar
# helpers; deform.normals_to_gradients / gradients_to_normals and the fused
# normal-warping kernel all call them.


@nb.njit(cache=True, fastmath=False, inline="always")
def normal_to_gradient(nx, ny, nz, min_nz):
    """Unit normal (OpenGL frame, y up) -> (dz/dx, dz/drow) = (-nx/nz, +ny/nz).

    n_z below ``min_nz`` (silhouettes, back-facing) is replaced by the normal of
    the same azimuth with n_z = min_nz, so the slope stays finite.
    """
    if nz >= min_nz:
        return -nx / nz, ny / nz
    rxy = np.sqrt(nx * nx + ny * ny)
    if rxy <= 0.0:
        return 0.0, 0.0
    slope = np.sqrt(1.0 - min_nz * min_nz) / min_nz
    return -nx / rxy * slope, ny / rxy * slope


@nb.njit(cache=True, fastmath=False, inline="always")
def gradient_to_normal(gx, gy):
    """(dz/dx, dz/drow) -> unit normal (-gx, +gy, 1) / sqrt(1 + |g|^2)."""
    inv = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    return -gx * inv, gy * inv, inv


@nb.njit(cache=True, fastmath=False, inline="always")
def warp_normal(nx, ny, nz, j00, j01, j10, j11):
    """The gradient rule g* = g . DW for g = normal_to_gradient(n) (no clamp), turned back
    by gradient_to_normal, in homogeneous form: multiplying (-g*_x, g*_y, 1) by n_z
    gives (nx j00 - ny j10, -nx j01 + ny j11, nz), which needs no division, so
    silhouettes (n_z = 0) stay exact. Returns zeros when the result is undefined."""
    ax = nx * j00 - ny * j10
    ay = -nx * j01 + ny * j11
    norm = np.sqrt(ax * ax + ay * ay + nz * nz)
    if norm <= 1e-12:
        return 0.0, 0.0, 0.0
    return ax / norm, ay / norm, nz / norm


@nb.njit(cache=True, fastmath=False, parallel=True)
def normals_to_gradients_kernel(normals, min_nz, out):
    h, w = normals.shape[0], normals.shape[1]
    for r in nb.prange(h):
        for c in range(w):
            nx, ny, nz = normals[r, c, 0], normals[r, c, 1], normals[r, c, 2]
            if nx == 0.0 and ny == 0.0 and nz == 0.0:
                out[r, c, 0] = 0.0
                out[r, c, 1] = 0.0
            else:
                gx, gy = normal_to_gradient(nx, ny, nz, min_nz)
                out[r, c, 0] = gx
                out[r, c, 1] = gy


@nb.njit(cache=True, fastmath=False, parallel=True)
def gradients_to_normals_kernel(g, out):
    h, w = g.shape[0], g.shape[1]
    for r in nb.prange(h):
        for c in range(w):
            nx, ny, nz = gradient_to_normal(g[r, c, 0], g[r, c, 1])
            out[r, c, 0] = nx
            out[r, c, 1] = ny
            out[r, c, 2] = nz


@nb.njit(cache=True, fastmath=False, inline="always")
def _bilinear_corners(x, y, h, w):
    """Clamped corner indices and weights of (x, y); flag reads beyond the half-pixel border."""
    outside = not (x >= -0.5 and x <= w - 0.5 and y >= -0.5 and y <= h - 0.5)
    if not (np.isfinite(x) and np.isfinite(y)):
        return 0, 0, 0, 0, 0.0, 0.0, True
    xc = min(max(x, 0.0), w - 1.0)
    yc = min(max(y, 0.0), h - 1.0)
    x0 = min(int(np.floor(xc)), max(w - 2, 0))
    y0 = min(int(np.floor(yc)), max(h - 2, 0))
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    return x0, x1, y0, y1, xc - x0, yc - y0, outside


@nb.njit(cache=True, fastmath=False, parallel=True)
def bilinear_kernel(src, maps, where, out, outside):
    """out[r, c] = src bilinearly sampled at maps[r, c] = (x, y); edge-clamped.
    Pixels with where[r, c] == 0 are skipped (zero, not outside)."""
    h, w, nch = src.shape[0], src.shape[1], src.shape[2]
    ho, wo = maps.shape[0], maps.shape[1]
    for r in nb.prange(ho):
        for c in range(wo):
            if where[r, c] == 0:
                outside[r, c] = False
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            x0, x1, y0, y1, fx, fy, out_ = _bilinear_corners(maps[r, c, 0], maps[r, c, 1], h, w)
            outside[r, c] = out_
            w00 = (1.0 - fx) * (1.0 - fy)
            w01 = fx * (1.0 - fy)
            w10 = (1.0 - fx) * fy
            w11 = fx * fy
            for k in range(nch):
                out[r, c, k] = (w00 * src[y0, x0, k] + w01 * src[y0, x1, k]
                                + w10 * src[y1, x0, k] + w11 * src[y1, x1, k])


@nb.njit(cache=True, fastmath=False, parallel=True)
def bilinear_known_kernel(src, known, maps, where, out, wsum):
    """Bilinear sampling that uses only ``known`` corners, renormalising their weights.

    wsum[r, c] receives the summed weight of the known corners (0: none known).
    Pixels with where[r, c] == 0 are skipped (zero weight).
    """
    h, w, nch = src.shape[0], src.shape[1], src.shape[2]
    ho, wo = maps.shape[0], maps.shape[1]
    for r in nb.prange(ho):
        for c in range(wo):
            if where[r, c] == 0:
                wsum[r, c] = 0.0
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            x0, x1, y0, y1, fx, fy, out_ = _bilinear_corners(maps[r, c, 0], maps[r, c, 1], h, w)
            w00 = (1.0 - fx) * (1.0 - fy) * known[y0, x0]
            w01 = fx * (1.0 - fy) * known[y0, x1]
            w10 = (1.0 - fx) * fy * known[y1, x0]
            w11 = fx * fy * known[y1, x1]
            s = w00 + w01 + w10 + w11
            if out_:
                s = 0.0
            wsum[r, c] = s
            if s <= 0.0:
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            inv = 1.0 / s
            for k in range(nch):
                out[r, c, k] = (w00 * src[y0, x0, k] + w01 * src[y0, x1, k]
                                + w10 * src[y1, x0, k] + w11 * src[y1, x1, k]) * inv


@nb.njit(cache=True, fastmath=False, parallel=True)
def warp_normals_kernel(normals, known, maps, jac, where, min_weight, out):
    """Fused normal transport (paper section 6): interpolate the unit normals of the
    known corners at W(x), renormalise, apply g* = g . DW(x) (row vector times
    jac[r, c]) through warp_normal. Unknown or where[r, c] == 0 -> 0."""
    h, w = normals.shape[0], normals.shape[1]
    ho, wo = maps.shape[0], maps.shape[1]
    for r in nb.prange(ho):
        for c in range(wo):
            out[r, c, 0] = 0.0
            out[r, c, 1] = 0.0
            out[r, c, 2] = 0.0
            if where[r, c] == 0:
                continue
            x0, x1, y0, y1, fx, fy, out_ = _bilinear_corners(maps[r, c, 0], maps[r, c, 1], h, w)
            if out_:
                continue
            w00 = (1.0 - fx) * (1.0 - fy) * known[y0, x0]
            w01 = fx * (1.0 - fy) * known[y0, x1]
            w10 = (1.0 - fx) * fy * known[y1, x0]
            w11 = fx * fy * known[y1, x1]
            s = w00 + w01 + w10 + w11
            if s < min_weight or s <= 0.0:
                continue
            n0 = w00 * normals[y0, x0, 0] + w01 * normals[y0, x1, 0] + w10 * normals[y1, x0, 0] + w11 * normals[y1, x1, 0]
            n1 = w00 * normals[y0, x0, 1] + w01 * normals[y0, x1, 1] + w10 * normals[y1, x0, 1] + w11 * normals[y1, x1, 1]
            n2 = w00 * normals[y0, x0, 2] + w01 * normals[y0, x1, 2] + w10 * normals[y1, x0, 2] + w11 * normals[y1, x1, 2]
            norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if norm <= 1e-12:
                continue
            nx, ny, nz = warp_normal(n0 / norm, n1 / norm, n2 / norm, jac[r, c, 0, 0],
                                     jac[r, c, 0, 1], jac[r, c, 1, 0], jac[r, c, 1, 1])
            out[r, c, 0] = nx
            out[r, c, 1] = ny
            out[r, c, 2] = nz


# One warp step, fused (the pipeline's path): W(x) = x + F(x) and DW = I + DF are
# formed per pixel from the field's window arrays, det(DW) is reduced per row for
# the fold-over count, and the results are written straight into the full-size
# destination picture at the pixels of Λ only; the source is a different array
# (the previous state), so reads never see this step's writes. The arithmetic is
# that of identity_map + F, bilinear_kernel and fold_count, operation for
# operation, so the outputs are the same bits.


@nb.njit(cache=True, fastmath=False, inline="always")
def _step_map(F, J, r, c, x0, y0):
    """W = (x0 + c, y0 + r) + F[r, c] and DW = I + J[r, c] at window pixel (r, c)."""
    mx = np.float64(x0 + c) + F[r, c, 0]
    my = np.float64(y0 + r) + F[r, c, 1]
    return mx, my, J[r, c, 0, 0] + 1.0, J[r, c, 0, 1], J[r, c, 1, 0], J[r, c, 1, 1] + 1.0


@nb.njit(cache=True, fastmath=False, inline="always")
def _det_update(mn, nf, j00, j01, j10, j11):
    """Running (min det(DW), count det <= 0) of a row; NaN propagates like np.min."""
    d = j00 * j11 - j01 * j10
    if d < mn or d != d:
        mn = d
    if d <= 0.0:
        nf += 1
    return mn, nf


@nb.njit(cache=True, fastmath=False, inline="always")
def _step_pixel(F, J, r, c, x0, y0, h, w, mn, nf):
    """At window pixel (r, c) of a step: W and DW, the row's det(DW) update, W's bilinear
    corners and weights in an (h, w) source. Returns (mn, nf, DW entries, corners, weights,
    outside)."""
    mx, my, j00, j01, j10, j11 = _step_map(F, J, r, c, x0, y0)
    mn, nf = _det_update(mn, nf, j00, j01, j10, j11)
    xa, xb, ya, yb, fx, fy, out_ = _bilinear_corners(mx, my, h, w)
    return (mn, nf, j00, j01, j10, j11, xa, xb, ya, yb, (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy),
            (1.0 - fx) * fy, fx * fy, out_)


@nb.njit(cache=True, fastmath=False, parallel=True)
def warp_step_color_kernel(src, F, J, x0, y0, region, dst, outside, det_min, n_folded):
    """Colour-only step: dst[y0 + r, x0 + c] = src bilinearly at W for window pixels
    with region[r, c] != 0; outside[r, c] flags reads beyond the half-pixel border
    (False off the region); det_min[r], n_folded[r]: per-row min det(DW) and
    count of det(DW) <= 0 over the region (inf, 0 for an empty row)."""
    h, w, nch = src.shape[0], src.shape[1], src.shape[2]
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        mn = np.inf
        nf = 0
        for c in range(wo):
            outside[r, c] = False
            if region[r, c] == 0:
                continue
            (mn, nf, j00, j01, j10, j11, xa, xb, ya, yb, w00, w01, w10, w11,
             out_) = _step_pixel(F, J, r, c, x0, y0, h, w, mn, nf)
            outside[r, c] = out_
            for k in range(nch):
                dst[y0 + r, x0 + c, k] = (w00 * src[ya, xa, k] + w01 * src[ya, xb, k]
                                          + w10 * src[yb, xa, k] + w11 * src[yb, xb, k])
        det_min[r] = mn
        n_folded[r] = nf


# The buffers of a relit step (paper sections 6-7), in one pass over Λ: the
# colour and the previous result are sampled bilinearly at W(x); albedo and
# residue with the weights of the known corners only (renormalised; known where
# they carry >= min_weight of the weight and W(x) is inside the picture); the
# known corners' unit normals are blended, renormalised and carried by
# g* = g(W) . DW (warp_normal). Same operations, order and precision as
# warp_colors, warp_masked and warp_normals on identity_map + F, then paste.


@nb.njit(cache=True, fastmath=False, parallel=True)
def warp_step_buffers_kernel(color, prev, use_prev, albedo, residue, normals, known, F, J, x0, y0,
                             region, min_weight, d_color, d_result, d_albedo, d_residue,
                             d_normals, d_known, outside, det_min, n_folded):
    """Transport of every buffer of a relit step over window pixels with
    region[r, c] != 0 (see above); d_result gets the warped previous result
    (``prev``, sampled only when use_prev, else the colour sample), which
    relight_region_kernel then replaces where d_known. outside, det_min,
    n_folded as in warp_step_color_kernel."""
    h, w = color.shape[0], color.shape[1]
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        mn = np.inf
        nf = 0
        cw = np.empty(3, np.float32)
        pw = np.empty(3, np.float32)
        for c in range(wo):
            outside[r, c] = False
            if region[r, c] == 0:
                continue
            Y = y0 + r
            X = x0 + c
            (mn, nf, j00, j01, j10, j11, xa, xb, ya, yb, w00, w01, w10, w11,
             out_) = _step_pixel(F, J, r, c, x0, y0, h, w, mn, nf)
            outside[r, c] = out_
            for k in range(3):
                cw[k] = (w00 * color[ya, xa, k] + w01 * color[ya, xb, k]
                         + w10 * color[yb, xa, k] + w11 * color[yb, xb, k])
                d_color[Y, X, k] = cw[k]
            if use_prev:
                for k in range(3):
                    pw[k] = (w00 * prev[ya, xa, k] + w01 * prev[ya, xb, k]
                             + w10 * prev[yb, xa, k] + w11 * prev[yb, xb, k])
            else:
                for k in range(3):
                    pw[k] = cw[k]
            k00 = w00 if known[ya, xa] else 0.0
            k01 = w01 if known[ya, xb] else 0.0
            k10 = w10 if known[yb, xa] else 0.0
            k11 = w11 if known[yb, xb] else 0.0
            s = k00 + k01 + k10 + k11
            ok = not out_ and s >= min_weight and s > 0.0
            nx = np.float32(0.0)
            ny = np.float32(0.0)
            nz = np.float32(0.0)
            if ok:
                inv = 1.0 / s
                for k in range(3):
                    d_albedo[Y, X, k] = (k00 * albedo[ya, xa, k] + k01 * albedo[ya, xb, k]
                                         + k10 * albedo[yb, xa, k] + k11 * albedo[yb, xb, k]) * inv
                    d_residue[Y, X, k] = (k00 * residue[ya, xa, k] + k01 * residue[ya, xb, k]
                                          + k10 * residue[yb, xa, k] + k11 * residue[yb, xb, k]) * inv
                n0 = (k00 * normals[ya, xa, 0] + k01 * normals[ya, xb, 0]
                      + k10 * normals[yb, xa, 0] + k11 * normals[yb, xb, 0])
                n1 = (k00 * normals[ya, xa, 1] + k01 * normals[ya, xb, 1]
                      + k10 * normals[yb, xa, 1] + k11 * normals[yb, xb, 1])
                n2 = (k00 * normals[ya, xa, 2] + k01 * normals[ya, xb, 2]
                      + k10 * normals[yb, xa, 2] + k11 * normals[yb, xb, 2])
                norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                if norm > 1e-12:
                    ax, ay, az = warp_normal(n0 / norm, n1 / norm, n2 / norm, j00, j01, j10, j11)
                    nx = np.float32(ax)
                    ny = np.float32(ay)
                    nz = np.float32(az)
            else:
                for k in range(3):
                    d_albedo[Y, X, k] = 0.0
                    d_residue[Y, X, k] = 0.0
            d_normals[Y, X, 0] = nx
            d_normals[Y, X, 1] = ny
            d_normals[Y, X, 2] = nz
            d_known[Y, X] = ok and (nx != 0.0 or ny != 0.0 or nz != 0.0)
            for k in range(3):
                d_result[Y, X, k] = pw[k]
        det_min[r] = mn
        n_folded[r] = nf

# -- shading: Blinn–Phong model (paper section 4) ------------------------------
# params (float64, length 14): ambient a (3), light l = i*d (3), half vector h (3),
# shininess alpha, specular colour K_c = k_s * i * specular_color_c (3), and the h.n below which
# the lobe is taken as 0 (h.n^alpha under float32's smallest normal; inf without a specular term).
# A zero normal gives the ambient term only (unknown pixels, DESIGN.md).


@nb.njit(cache=True, fastmath=False, inline="always")
def _shade_terms(nx, ny, nz, p):
    """(max(l.n, 0), max(h.n, 0)^alpha) at one pixel; (0, 0) for a zero normal."""
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        return 0.0, 0.0
    dn = p[3] * nx + p[4] * ny + p[5] * nz
    hn = p[6] * nx + p[7] * ny + p[8] * nz
    lobe = hn ** p[9] if hn > p[13] else 0.0
    return (dn if dn > 0.0 else 0.0), lobe


@nb.njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(albedo, normals, params, out):
    """out[r, c, :] = Blinn–Phong(albedo, normals) as float32 (see ``shading.shade``)."""
    height, width = albedo.shape[0], albedo.shape[1]
    for r in nb.prange(height):
        for col in range(width):
            dn, lobe = _shade_terms(np.float64(normals[r, col, 0]), np.float64(normals[r, col, 1]),
                                    np.float64(normals[r, col, 2]), params)
            for ch in range(3):
                rho = np.float64(albedo[r, col, ch])
                out[r, col, ch] = rho * params[ch] + rho * dn + params[10 + ch] * lobe


@nb.njit(cache=True, fastmath=False, inline="always")
def _residue_px(shaded, albedo, normals, params, r, col, out):
    """out[r, col] = shaded - float32(Blinn–Phong) at one pixel, in float32."""
    dn, lobe = _shade_terms(np.float64(normals[r, col, 0]), np.float64(normals[r, col, 1]),
                            np.float64(normals[r, col, 2]), params)
    for ch in range(3):
        rho = np.float64(albedo[r, col, ch])
        model = np.float32(rho * params[ch] + rho * dn + params[10 + ch] * lobe)
        out[r, col, ch] = shaded[r, col, ch] - model


@nb.njit(cache=True, fastmath=False, parallel=True)
def residue_kernel(shaded, albedo, normals, params, out):
    """out = shaded - float32(Blinn–Phong), in float32, so that shade + residue == shaded."""
    height, width = albedo.shape[0], albedo.shape[1]
    for r in nb.prange(height):
        for col in range(width):
            _residue_px(shaded, albedo, normals, params, r, col, out)


@nb.njit(cache=True, fastmath=False, parallel=True)
def relit_init_kernel(shaded, albedo, normals, mask, params, residue0, color, result, albedo1,
                      normals1, known1, residue1):
    """The first state of a relit warp in one pass over the picture: residue0 and residue1
    = R = residue_kernel's value where mask != 0, exactly 0 elsewhere; color, result = shaded; albedo1, normals1, known1 =
    copies of albedo, normals, mask (all outputs preallocated, so the pages are first
    touched by both threads, not by one memcpy after another)."""
    height, width = albedo.shape[0], albedo.shape[1]
    for r in nb.prange(height):
        for col in range(width):
            m = mask[r, col]
            known1[r, col] = m
            for ch in range(3):
                color[r, col, ch] = shaded[r, col, ch]
                result[r, col, ch] = shaded[r, col, ch]
                albedo1[r, col, ch] = albedo[r, col, ch]
                normals1[r, col, ch] = normals[r, col, ch]
            if m == 0:
                for ch in range(3):
                    residue0[r, col, ch] = 0.0
            else:
                _residue_px(shaded, albedo, normals, params, r, col, residue0)
            for ch in range(3):
                residue1[r, col, ch] = residue0[r, col, ch]


@nb.njit(cache=True, fastmath=False, parallel=True)
def relight_region_kernel(albedo, normals, residue, known, region, x0, y0, params, out):
    """Relighting of a warp step (paper section 7): for window pixels with
    region[r, c] != 0 and known[y0 + r, x0 + c], out[y0 + r, x0 + c] =
    float32(Blinn-Phong(albedo, normals)) + residue, in float32 (shade_kernel's
    value plus the residue, as compose_relit adds them); other pixels untouched."""
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        Y = y0 + r
        for c in range(wo):
            X = x0 + c
            if region[r, c] == 0 or not known[Y, X]:
                continue
            dn, lobe = _shade_terms(np.float64(normals[Y, X, 0]), np.float64(normals[Y, X, 1]),
                                    np.float64(normals[Y, X, 2]), params)
            for k in range(3):
                rho = np.float64(albedo[Y, X, k])
                model = np.float32(rho * params[k] + rho * dn + params[10 + k] * lobe)
                out[Y, X, k] = model + residue[Y, X, k]


# -- light estimation: the joint fit (paper section 4, rgbnwarp.shading) --------
# A bounded Levenberg–Marquardt solve of the full Blinn–Phong model over a few
# hundred stroke pixels, in one compiled call: SciPy's least_squares spent
# ~0.5 s per estimate in Python overhead (SVD, call-backs) for what is an
# 8-11 parameter problem. Parameters x: ambient a (3), intensity i, the
# direction's offsets (p, q) in the tangent plane of d0 (d = normalize(d0 + p e1
# + q e2)), then when specular: K (1 shared or 3 per channel) and t = log alpha.
# Residual of pixel j, channel c: w_j (model - I), one-sided where censored
# (a clipped pixel: only a model below the clipped value is an error). Robust
# (soft-L1, scale s > 0): cost 0.5 s^2 sum 2(sqrt(1 + r^2/s^2) - 1), solved by
# Gauss-Newton steps on the loss: gradient weights rho'(z), curvature weights
# rho'(z) + 2 z rho''(z) (SciPy's scaling), z = r^2/s^2, damped and accepted
# only when the cost decreases.
# Bounds: variables at a bound whose gradient points outward are held; steps
# are clipped into the box; hi - lo < 1e-9 holds a variable fixed.


@nb.njit(cache=True, fastmath=False)
def _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, r, J, want_jac):
    """Residuals r (3N) and, when want_jac, the Jacobian J (3N, P) at x."""
    N = rho.shape[0]
    P = x.shape[0]
    u0 = d0[0] + x[4] * e1[0] + x[5] * e2[0]
    u1 = d0[1] + x[4] * e1[1] + x[5] * e2[1]
    u2 = d0[2] + x[4] * e1[2] + x[5] * e2[2]
    un = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    d = np.array([u0 / un, u1 / un, u2 / un])
    w = np.array([d[0], d[1], d[2] + 1.0])
    wn = max(np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), 1e-12)
    h = w / wn
    # dd/dp, dd/dq = (I - d d^T) e / |u|; dh = (I - h h^T) dd / |w|
    dd = np.empty((2, 3))
    dh = np.empty((2, 3))
    for k in range(2):
        e = e1 if k == 0 else e2
        de = d[0] * e[0] + d[1] * e[1] + d[2] * e[2]
        for m in range(3):
            dd[k, m] = (e[m] - d[m] * de) / un
        hd = h[0] * dd[k, 0] + h[1] * dd[k, 1] + h[2] * dd[k, 2]
        for m in range(3):
            dh[k, m] = (dd[k, m] - h[m] * hd) / wn
    a0, a1, a2, inten = x[0], x[1], x[2], x[3]
    alpha = np.exp(x[6 + nK]) if specular else 1.0
    for j in range(N):
        nx, ny, nz = n[j, 0], n[j, 1], n[j, 2]
        dn = nx * d[0] + ny * d[1] + nz * d[2]
        lit = dn > 0.0
        dnp = dn if lit else 0.0
        lobe = 0.0
        lobe_d = 0.0  # d lobe / d hn = alpha hn^(alpha - 1)
        lobe_t = 0.0  # d lobe / d log(alpha) = lobe alpha log(hn)
        on = False
        if specular:
            hn = nx * h[0] + ny * h[1] + nz * h[2]
            on = hn > 0.0
            if on:
                hp = max(hn, 1e-300)
                lh = np.log(hp)
                lobe = np.exp(alpha * lh)
                lobe_d = alpha * lobe / hp
                lobe_t = lobe * alpha * lh
        wt = wts[j]
        for c in range(3):
            row = 3 * j + c
            ac = a0 if c == 0 else (a1 if c == 1 else a2)
            Kc = 0.0
            if specular:
                Kc = x[6 + c] if nK == 3 else x[6]
            model = rho[j, c] * (ac + inten * dnp) + Kc * lobe
            res = wt * (model - I[j, c])
            clamp = cens[j] != 0 and res > 0.0
            r[row] = 0.0 if clamp else res
            if not want_jac:
                continue
            for k in range(P):
                J[row, k] = 0.0
            if clamp:
                continue
            J[row, c] = wt * rho[j, c]
            J[row, 3] = wt * rho[j, c] * dnp
            for k in range(2):
                g = 0.0
                if lit:
                    g = rho[j, c] * inten * (nx * dd[k, 0] + ny * dd[k, 1] + nz * dd[k, 2])
                if on:
                    g += Kc * lobe_d * (nx * dh[k, 0] + ny * dh[k, 1] + nz * dh[k, 2])
                J[row, 4 + k] = wt * g
            if specular:
                J[row, 6 + (c if nK == 3 else 0)] = wt * lobe
                if on:
                    J[row, 6 + nK] = wt * Kc * lobe_t


@nb.njit(cache=True, fastmath=False)
def _robust_cost(r, fscale):
    cost = 0.0
    if fscale > 0.0:
        s2 = fscale * fscale
        for k in range(r.shape[0]):
            cost += s2 * (np.sqrt(1.0 + r[k] * r[k] / s2) - 1.0)
    else:
        for k in range(r.shape[0]):
            cost += 0.5 * r[k] * r[k]
    return cost


@nb.njit(cache=True, fastmath=False)
def joint_lm_kernel(rho, n, I, cens, wts, d0, e1, e2, nK, specular, x, lo, hi, fscale, max_iter,
                    tol, r, J, info):
    """Bounded (robust) Levenberg–Marquardt of the joint light fit, x updated in place.

    rho, n, I (N, 3) float64; cens (N,) uint8; wts (N,) float64; d0, e1, e2 (3,);
    x, lo, hi (P,); fscale > 0: soft-L1 with that scale, 0: plain least squares;
    r (3N,), J (3N, P) scratch. info (4,) receives cost, evaluations, iterations
    and 1.0 when converged (relative cost decrease or step below tol)."""
    P = x.shape[0]
    M = r.shape[0]
    _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, r, J, True)
    nfev = 1
    cost = _robust_cost(r, fscale)
    lam = 1e-3
    H = np.empty((P, P))
    g = np.empty(P)
    gr = np.empty(M)
    Js = np.empty((M, P))
    A = np.empty((P, P))
    b = np.empty(P)
    step = np.empty(P)
    xn = np.empty(P)
    free = np.empty(P, np.bool_)
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        # gradient and Gauss-Newton matrix of the loss
        for row in range(M):
            og = 1.0
            oh = 1.0
            if fscale > 0.0:
                # gradient weight rho'(z) = (1 + z)^-1/2; curvature rho' + 2 z rho'' = (1 + z)^-3/2
                # (SciPy's scaling of the soft-L1 loss), z = r^2 / s^2
                og = 1.0 / np.sqrt(1.0 + r[row] * r[row] / (fscale * fscale))
                oh = og * og * og
            gr[row] = og * r[row]
            sh = np.sqrt(oh)
            for k in range(P):
                Js[row, k] = sh * J[row, k]
        H[:, :] = Js.T @ Js
        g[:] = J.T @ gr
        gmax = 0.0
        for k in range(P):
            fixed = hi[k] - lo[k] < 1e-9
            at_lo = x[k] <= lo[k] and g[k] > 0.0
            at_hi = x[k] >= hi[k] and g[k] < 0.0
            free[k] = not (fixed or at_lo or at_hi)
            if free[k]:
                gmax = max(gmax, abs(g[k]))
        if gmax <= 1e-15 * max(cost, 1e-300) or gmax == 0.0:
            converged = True
            break
        accepted = False
        while lam < 1e12:
            # (H + lam diag(H)) step = -g on the free variables (Cholesky)
            for k in range(P):
                for m in range(P):
                    A[k, m] = H[k, m] if (free[k] and free[m]) else 0.0
                if free[k]:
                    A[k, k] = H[k, k] * (1.0 + lam) + 1e-300
                    b[k] = -g[k]
                else:
                    A[k, k] = 1.0
                    b[k] = 0.0
            ok = True
            for k in range(P):
                s = A[k, k]
                for m in range(k):
                    s -= A[k, m] * A[k, m]
                if not s > 0.0:
                    ok = False
                    break
                A[k, k] = np.sqrt(s)
                for m in range(k + 1, P):
                    t = A[m, k]
                    for q in range(k):
                        t -= A[m, q] * A[k, q]
                    A[m, k] = t / A[k, k]
            if not ok:
                lam = max(lam * 10.0, 1e-6)
                continue
            for k in range(P):
                t = b[k]
                for m in range(k):
                    t -= A[k, m] * step[m]
                step[k] = t / A[k, k]
            for k in range(P - 1, -1, -1):
                t = step[k]
                for m in range(k + 1, P):
                    t -= A[m, k] * step[m]
                step[k] = t / A[k, k]
            small = True
            for k in range(P):
                xn[k] = min(max(x[k] + step[k], lo[k]), hi[k]) if free[k] else x[k]
                if abs(xn[k] - x[k]) > tol * (abs(x[k]) + tol):
                    small = False
            _joint_eval(xn, rho, n, I, cens, wts, d0, e1, e2, nK, specular, r, J, False)
            nfev += 1
            cost_new = _robust_cost(r, fscale)
            if cost_new <= cost:
                decrease = cost - cost_new
                for k in range(P):
                    x[k] = xn[k]
                cost = cost_new
                lam = max(lam / 10.0, 1e-12)
                accepted = True
                if decrease <= tol * cost or small:
                    converged = True
                break
            if small:
                converged = True
                break
            lam *= 4.0
        if not accepted:
            if lam >= 1e12:
                converged = True
            break
        _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, r, J, True)
        if converged:
            break
    _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, r, J, False)
    info[0] = _robust_cost(r, fscale)
    info[1] = nfev
    info[2] = it
    info[3] = 1.0 if converged else 0.0


# -- the residue split (paper section 7, rgbnwarp.shading.split_residue) -------
# The model's three terms at a pixel: ambient A_c = rho_c a_c, direct D_c = rho_c max(l.n, 0),
# specular S_c = K_c max(h.n, 0)^alpha. split (H, W, 12) float32 holds, per channel, the
# ratios (r_a, r_d, r_s) of the three terms and the additive part e:
#   I = r_a A + r_d D + r_s S + e.
# A deficit (I below the model) is taken from the specular term first (an over-predicted lobe),
# then from the direct light (shadowing, visibility), then from the ambient: ratios in [0, 1].
# An excess over a predicted lobe goes to the lobe in proportion to its share of the model
# (r_s > 1, at most 2: a lobe brighter than fitted moves with the lobe); the rest is additive
# (an excess at a lit matte pixel is interreflection or a light-specific effect more often than
# an albedo error: carried as a ratio of the new light it made relighting worse on DiLiGenT).
# Where a term is below _TINY_TERM its ratio is 1.

_TINY_TERM = 1e-9
_MAX_SPEC_RATIO = 2.0


@nb.njit(cache=True, fastmath=False, inline="always")
def _terms(albedo, normals, params, Y, X, ch, dn, lobe):
    rho = np.float64(albedo[Y, X, ch])
    return rho * params[ch], rho * dn, params[10 + ch] * lobe


@nb.njit(cache=True, fastmath=False, inline="always")
def _split_value(split, Y, X, ch, amb, dire, spec):
    """r_a A + r_d D + r_s S in float64 with the stored float32 ratios (both kernels use it)."""
    return (np.float64(split[Y, X, ch]) * amb + np.float64(split[Y, X, 3 + ch]) * dire
            + np.float64(split[Y, X, 6 + ch]) * spec)


@nb.njit(cache=True, fastmath=False)
def _f32_step(x, up):
    """The float32 next to x upward (up) or downward, through its bits (rare: no speed needed)."""
    box = np.empty(1, np.float32)
    box[0] = x
    bits = box.view(np.int32)
    if x == 0.0:
        bits[0] = 1 if up else -2147483647  # the smallest subnormals, + or -
    elif (x > 0.0) == up:
        bits[0] += 1
    else:
        bits[0] -= 1
    return box[0]


@nb.njit(cache=True, fastmath=False, parallel=True)
def split_residue_kernel(shaded, albedo, normals, mask, params, split):
    """split[r, c] as above where mask != 0; ratios 1 and e = shaded elsewhere (no model)."""
    height, width = albedo.shape[0], albedo.shape[1]
    for r in nb.prange(height):
        for c in range(width):
            if mask[r, c] == 0:
                for ch in range(3):
                    split[r, c, ch] = 1.0
                    split[r, c, 3 + ch] = 1.0
                    split[r, c, 6 + ch] = 1.0
                    split[r, c, 9 + ch] = 0.0
                continue
            dn, lobe = _shade_terms(np.float64(normals[r, c, 0]), np.float64(normals[r, c, 1]),
                                    np.float64(normals[r, c, 2]), params)
            for ch in range(3):
                amb, dire, spec = _terms(albedo, normals, params, r, c, ch, dn, lobe)
                I = np.float64(shaded[r, c, ch])
                model = amb + dire + spec
                ra = 1.0
                rd = 1.0
                rs = 1.0
                if I < model:
                    rest = I - model  # < 0
                    if spec > _TINY_TERM:
                        take = max(rest, -spec)
                        rs = (spec + take) / spec
                        rest -= take
                    if dire > _TINY_TERM:
                        take = max(rest, -dire)
                        rd = (dire + take) / dire
                        rest -= take
                    if amb > _TINY_TERM:
                        take = max(rest, -amb)
                        ra = (amb + take) / amb
                elif spec > _TINY_TERM and model > 0.0:
                    # the lobe's share of the excess moves with the lobe (at most doubling it:
                    # beyond, the excess is not the lobe's error); the rest is additive
                    rs = min(1.0 + (I - model) / model, _MAX_SPEC_RATIO)
                if I <= 0.0:
                    # black (8-bit zeros, deep shadow): the ratio of every term present is 0,
                    # exactly (a term that is 0 keeps ratio 1: a new light may still light it)
                    if amb != 0.0:
                        ra = 0.0
                    if dire != 0.0:
                        rd = 0.0
                    if spec != 0.0:
                        rs = 0.0
                split[r, c, ch] = np.float32(ra)
                split[r, c, 3 + ch] = np.float32(rd)
                split[r, c, 6 + ch] = np.float32(rs)
                v = _split_value(split, r, c, ch, amb, dire, spec)
                target = shaded[r, c, ch]
                split[r, c, 9 + ch] = np.float32(np.float64(target) - v)
                # float32(v + e), rounded once from float64 as relight_split_kernel does, must
                # give the input back: the float32 difference can miss by an ulp, which a
                # neighbour of it fixes (one always does: e's spacing is at most the input's)
                for _ in range(8):
                    back = np.float32(v + np.float64(split[r, c, 9 + ch]))
                    if back == target:
                        break
                    split[r, c, 9 + ch] = _f32_step(split[r, c, 9 + ch], back < target)


@nb.njit(cache=True, fastmath=False, parallel=True)
def relight_split_kernel(albedo, normals, split, known, region, x0, y0, params, carry_d, carry_e,
                         out):
    """out[y0 + r, x0 + c] = max(0, float32(r_a' A + r_d' D + r_s' S + e')) for window pixels
    with region != 0 and known, where r' = 1 + carry_d (r - 1) for each ratio and
    e' = carry_e e (a new light carries a share of what the old one's photo showed:
    shadowing, a lobe's error, rim lights; 1 and 1 for the same light). Other pixels untouched."""
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        Y = y0 + r
        for c in range(wo):
            X = x0 + c
            if region[r, c] == 0 or not known[Y, X]:
                continue
            dn, lobe = _shade_terms(np.float64(normals[Y, X, 0]), np.float64(normals[Y, X, 1]),
                                    np.float64(normals[Y, X, 2]), params)
            for k in range(3):
                amb, dire, spec = _terms(albedo, normals, params, Y, X, k, dn, lobe)
                if carry_d == 1.0:
                    v = _split_value(split, Y, X, k, amb, dire, spec)
                else:
                    ra = 1.0 + carry_d * (np.float64(split[Y, X, k]) - 1.0)
                    rd = 1.0 + carry_d * (np.float64(split[Y, X, 3 + k]) - 1.0)
                    rs = 1.0 + carry_d * (np.float64(split[Y, X, 6 + k]) - 1.0)
                    v = ra * amb + rd * dire + rs * spec
                total = np.float32(v + carry_e * np.float64(split[Y, X, 9 + k]))
                out[Y, X, k] = total if total > 0.0 else np.float32(0.0)
