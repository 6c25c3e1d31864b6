"""Taichi kernels of the splatting pipeline (float32, CPU by default). Private to ``render``.

Design notes (measured on a 2-core CPU, see the render issue's notes):
- Rasterisation runs per tile and, inside a tile, record by record (depth order) over only
  the pixels of that record's footprint square, keeping each pixel's transmittance and
  accumulators in a per-worker scratch buffer (tried: arrays local to the worker, about as
  fast and five times slower to compile). Per pixel this is exactly the usual
  front-to-back compositing; the work is proportional to the pixels each Gaussian covers.
- Taichi compiles ``a[i] += x`` on a global array to an atomic add (a compare-and-swap loop
  for floats): every array update here is written ``a[i] = a[i] + x``, which is safe since
  each element has a single writer.
- Threads: a Taichi CPU range-for is cut into contiguous chunks of at least 512 iterations,
  so the tile loops run as ``n_workers * 512`` iterations of which only every 512th works,
  each on its own list of tiles balanced by cost. Each tile is processed by one worker:
  per-pair gradient and Fisher buffers have a single writer and need no atomics.
- Gradients are accumulated per (tile, Gaussian) pair, in a pair buffer laid out Gaussian
  by Gaussian, then reduced per Gaussian and carried back to the 3D parameters.
- Tried and dropped: a 16-lane row per record (a ``ti.static`` lane loop that LLVM turns into
  SIMD code): with footprints ~7 px wide most lanes are idle, it ran no faster than this
  scalar loop and took five times longer to compile; a branch-free pixel loop (slower: the
  branches skip real work and are well predicted).
- A launch costs about 20 us per array argument and 7 us per scalar here: few kernels, few
  arguments.
"""

# No `from __future__ import annotations` here: Taichi reads the kernels' annotations.
import functools

TILE = 16
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4
DILATION = 0.3
CHUNK = 512  # iterations per CPU thread chunk

# a Gaussian's projected record: written per Gaussian by the projection, copied per (tile, Gaussian)
# pair in tile-major depth order for the raster
R_MX, R_MY, R_CA, R_CB, R_CC, R_OP, R_Z, R_RAD, R_R, R_G, R_B, R_PMIN = range(12)
# R_PMIN: log(ALPHA_MIN / opacity), the power below which a pixel is skipped (no exp). Per-row
# spans of the alpha >= 1/255 ellipse were tried: they cost about what they save.
REC = 12
# per-pair 2D gradient: d mean2d (2), d conic (3), d opacity, d rgb (3), d depth
GRAD2D = 10
# per-pixel scratch: T, rgb and depth so far (5); BACKWARD and FISHER: the final rgb and depth (4);
# BACKWARD: dL/dalpha * T_final, dL/d(rgb, depth) (5), FISHER: the mask (1). Copied in once per
# tile: the pixel loop then touches one array (every store to a global array makes the compiler
# reload every array's address and shape).
NPX = 14
FORWARD, BACKWARD, FISHER = 0, 1, 2  # the raster kernel's passes
# Fisher accumulators. With dx = mx - u, dy = my - v, a pixel's d alpha / d(mx, my, ca, cb, cc,
# opacity) is alpha E m, m = (1, dx, dy, dx^2, dx dy, dy^2) and E a 6x6 matrix of the Gaussian's
# conic and opacity (E_TERMS), so the 6x6 block of the Fisher accumulator A is E (sum s m m^T) E^T:
# each pair keeps the moments sum s dx^a dy^b (a + b <= 4), which add up over pixels and tiles,
# then the cross with depth as sum c m, and sum w^2 (22 numbers instead of A's 28 per pixel);
# the reduction expands them into A, once per Gaussian.
MOM4 = [(a, d - a) for d in range(5) for a in range(d, -1, -1)]  # 15 (a, b), the s-moments
MONO = MOM4[:6]  # m's monomials, also the cross moments
N_MOM4 = len(MOM4)
FISH = N_MOM4 + len(MONO) + 1
# E's non-zero entries: (row, monomial, coefficient) with coefficients indexed in
# (-ca, -cb, -cc, -1/2, -1, 1/opacity)
E_TERMS = [(0, 1, 0), (0, 2, 1), (1, 1, 1), (1, 2, 2), (2, 3, 3), (3, 4, 4), (4, 5, 3), (5, 0, 5)]


def _a_index(a: int, b: int) -> int:
    lo, hi = min(a, b), max(a, b)
    if hi < 6:
        return lo * 6 - lo * (lo - 1) // 2 + (hi - lo)
    return 21 + lo if lo < 6 else 27


A_INDEX = [[_a_index(a, b) for b in range(7)] for a in range(7)]  # where A[a, b] sits among the 28


def _a_terms() -> list:
    """For each of A's 28 entries (21: q6's upper triangle, 6: q6 x depth, 1: depth x depth),
    the (coefficient indices, accumulator slot) products whose sum it is."""
    slot = {ab: i for i, ab in enumerate(MOM4)}
    out = []
    for p in range(6):
        for r in range(p, 6):
            out.append([((c1, c2), slot[(MONO[m1][0] + MONO[m2][0], MONO[m1][1] + MONO[m2][1])])
                        for (p1, m1, c1) in E_TERMS if p1 == p for (r1, m2, c2) in E_TERMS if r1 == r])
    for p in range(6):
        out.append([((c1,), len(MOM4) + m1) for (p1, m1, c1) in E_TERMS if p1 == p])
    out.append([((), FISH - 1)])
    return out


A_TERMS = _a_terms()


@functools.cache
def build():
    """Define every kernel once (after ``render.backend.ensure_init``); returns a namespace."""
    import taichi as ti

    from .backend import ensure_init

    ensure_init()
    f32 = ti.f32
    # typed array arguments: the compiler then knows element types and ranks (faster indexing)
    F1, F2, F3 = (ti.types.ndarray(dtype=f32, ndim=d) for d in (1, 2, 3))
    I1, I2 = (ti.types.ndarray(dtype=ti.i32, ndim=d) for d in (1, 2))
    U2 = ti.types.ndarray(dtype=ti.u8, ndim=2)
    VPX = ti.types.ndarray(dtype=ti.types.vector(NPX, f32), ndim=2)  # per-pixel state: one load, one store

    @ti.func
    def fast_exp(x):
        """exp(x) for x in [-87, 87] to about 2e-7 relative: 2^n times Cephes' exp2f polynomial on
        [-0.5, 0.5]. Taichi's exp compiles to a libm call that costs more than the rest of a
        pixel's compositing together."""
        t = x * 1.4426950408889634
        n = ti.floor(t + 0.5)
        f = t - n
        p = 1.535336188319500e-4
        p = p * f + 1.339887440266574e-3
        p = p * f + 9.618437357674640e-3
        p = p * f + 5.550332471162809e-2
        p = p * f + 2.402264791363012e-1
        p = p * f + 6.931472028550421e-1
        p = p * f + 1.0
        return p * ti.bit_cast((ti.cast(n, ti.i32) + 127) << 23, f32)

    @ti.func
    def clamped_exp(x):
        return fast_exp(ti.min(ti.max(x, -80.0), 80.0))

    @ti.func
    def sigmoid(x):
        return 1.0 / (1.0 + clamped_exp(-x))

    @ti.func
    def quat_rot(w, x, y, z):
        n = ti.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / n, x / n, y / n, z / n
        return ti.Matrix([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ], f32)

    @ti.func
    def cov2_of(cov_c, j00, j02, j11, j12):
        """(a, b, c) of J cov_c J^T + 0.3 I, J = [[j00, 0, j02], [0, j11, j12]] the projection's Jacobian."""
        t0 = ti.Vector([j00 * cov_c[0, q] + j02 * cov_c[2, q] for q in range(3)], f32)
        t1 = ti.Vector([j11 * cov_c[1, q] + j12 * cov_c[2, q] for q in range(3)], f32)
        return t0[0] * j00 + t0[2] * j02 + DILATION, t0[1] * j11 + t0[2] * j12, t1[1] * j11 + t1[2] * j12 + DILATION

    @ti.func
    def scales_of(log_scales: ti.template(), i):
        # always three log-scales here: ``splat`` expands an isotropic set's one scale
        return ti.Vector([clamped_exp(log_scales[i, 0]), clamped_exp(log_scales[i, 1]), clamped_exp(log_scales[i, 2])],
                         f32)

    @ti.kernel
    def project(means: F2, quats: F2, log_scales: F2, logits: F1, rgb: F2, cam: F1, Rcw: F2, iso: ti.i32,
                width: ti.i32, height: ti.i32, proj: F2, rect: I2):
        """proj [N, REC]: each Gaussian's record; rect [N, 5]: its box of tiles x0, y0, x1, y1 and
        how many tiles that is (0: culled, behind the camera, past far or off-screen)."""
        # cam = (fx, fy, cx, cy, tx, ty, tz, near, far)
        tiles_x = (width + TILE - 1) // TILE
        tiles_y = (height + TILE - 1) // TILE
        for i in range(means.shape[0]):
            rect[i, 4] = 0
            W = ti.Matrix([[Rcw[0, 0], Rcw[0, 1], Rcw[0, 2]], [Rcw[1, 0], Rcw[1, 1], Rcw[1, 2]],
                           [Rcw[2, 0], Rcw[2, 1], Rcw[2, 2]]], f32)
            p = W @ ti.Vector([means[i, 0], means[i, 1], means[i, 2]], f32) + ti.Vector([cam[4], cam[5], cam[6]], f32)
            if p[2] > cam[7] and p[2] < cam[8]:
                s = scales_of(log_scales, i)
                cov_c = ti.Matrix.identity(f32, 3) * (s[0] * s[0])  # isotropic: s^2 I whatever the rotation
                if iso == 0:
                    Rq = quat_rot(quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3])
                    N = W @ ti.Matrix([[Rq[r, c] * s[c] for c in range(3)] for r in range(3)], f32)  # W Rq diag(s)
                    cov_c = N @ N.transpose()
                fx, fy = cam[0], cam[1]
                iz = 1.0 / p[2]
                a, b, c = cov2_of(cov_c, fx * iz, -fx * p[0] * iz * iz, fy * iz, -fy * p[1] * iz * iz)
                det = a * c - b * b
                if det > 0:
                    mid = 0.5 * (a + c)
                    lam = mid + ti.sqrt(ti.max(0.1, mid * mid - det))
                    r = ti.ceil(3.0 * ti.sqrt(lam))
                    mx = fx * p[0] * iz + cam[2]
                    my = fy * p[1] * iz + cam[3]
                    x0 = ti.min(ti.max(ti.cast(ti.floor((mx - r) / TILE), ti.i32), 0), tiles_x)
                    y0 = ti.min(ti.max(ti.cast(ti.floor((my - r) / TILE), ti.i32), 0), tiles_y)
                    x1 = ti.min(ti.max(ti.cast(ti.floor((mx + r) / TILE), ti.i32) + 1, 0), tiles_x)
                    y1 = ti.min(ti.max(ti.cast(ti.floor((my + r) / TILE), ti.i32) + 1, 0), tiles_y)
                    if x1 > x0 and y1 > y0:
                        proj[i, R_MX] = mx
                        proj[i, R_MY] = my
                        proj[i, R_CA] = c / det
                        proj[i, R_CB] = -b / det
                        proj[i, R_CC] = a / det
                        op = sigmoid(logits[i])
                        proj[i, R_OP] = op
                        proj[i, R_Z] = p[2]
                        proj[i, R_RAD] = r
                        for k in ti.static(range(3)):
                            proj[i, R_R + k] = rgb[i, k]
                        pmin = ti.log(ALPHA_MIN / op) - 1e-4
                        proj[i, R_PMIN] = pmin
                        rect[i, 0] = x0
                        rect[i, 1] = y0
                        rect[i, 2] = x1
                        rect[i, 3] = y1
                        rect[i, 4] = (x1 - x0) * (y1 - y0)

    @ti.kernel
    def bin_tiles(rect: I2, pair_start: I1, tiles_x: ti.i32, cursor: I2, tile_start: I1, tile_pair: I2):
        """Each tile's list of (Gaussian in depth order, pair id), in depth order: rect [M, 5] and
        pair_start [M] in depth order; cursor [workers, n_tiles] and tile_start [n_tiles + 1]
        come zeroed; tile_pair [pairs, 2].
        Each worker takes a contiguous run of the depth order, so no atomics are needed and
        the lists stay in depth order."""
        n_workers = cursor.shape[0]
        m = rect.shape[0]
        for jj in range(n_workers * CHUNK):  # pairs per tile and worker
            if jj % CHUNK == 0:
                w = jj // CHUNK
                for k in range(w * m // n_workers, (w + 1) * m // n_workers):
                    for ty in range(rect[k, 1], rect[k, 3]):
                        for tx in range(rect[k, 0], rect[k, 2]):
                            cursor[w, ty * tiles_x + tx] = cursor[w, ty * tiles_x + tx] + 1
        ti.loop_config(serialize=True)
        for t in range(tile_start.shape[0] - 1):  # where each tile and each worker's share start
            total = tile_start[t]
            for w in range(n_workers):
                c = cursor[w, t]
                cursor[w, t] = total
                total += c
            tile_start[t + 1] = total
        for jj in range(n_workers * CHUNK):  # fill, front to back within each worker's run
            if jj % CHUNK == 0:
                w = jj // CHUNK
                for k in range(w * m // n_workers, (w + 1) * m // n_workers):
                    j = pair_start[k]
                    for ty in range(rect[k, 1], rect[k, 3]):
                        for tx in range(rect[k, 0], rect[k, 2]):
                            t = ty * tiles_x + tx
                            pos = cursor[w, t]
                            cursor[w, t] = pos + 1
                            tile_pair[pos, 0] = k
                            tile_pair[pos, 1] = j
                            j += 1

    @ti.kernel
    def pack(order: I1, proj: F2, tile_pair: I2, rec: F2):
        # rec [pairs, REC]: each pair's record, tile by tile, so the raster reads them in sequence
        for q in range(tile_pair.shape[0]):
            i = order[tile_pair[q, 0]]
            for c in ti.static(range(REC)):
                rec[q, c] = proj[i, c]

    @ti.func
    def footprint(rec: ti.template(), q, u0, v0, width, height):
        """Pixel box [ua, ub] x [va, vb] of record q inside the tile at (u0, v0)."""
        r = rec[q, R_RAD]
        ua = ti.max(u0, ti.cast(ti.ceil(rec[q, R_MX] - r), ti.i32))
        ub = ti.min(ti.min(u0 + TILE - 1, width - 1), ti.cast(ti.floor(rec[q, R_MX] + r), ti.i32))
        va = ti.max(v0, ti.cast(ti.ceil(rec[q, R_MY] - r), ti.i32))
        vb = ti.min(ti.min(v0 + TILE - 1, height - 1), ti.cast(ti.floor(rec[q, R_MY] + r), ti.i32))
        return ua, ub, va, vb

    @ti.func
    def alpha_at(mx, my, ca, cb, cc, op, pmin, u, v):
        """(alpha, gaussian value G, dx, dy) of a record at pixel (u, v); alpha 0 if skipped."""
        dx = mx - ti.cast(u, f32)
        dy = my - ti.cast(v, f32)
        power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
        G = 0.0
        alpha = 0.0
        if power <= 0.0 and power >= pmin:  # below pmin alpha < 1/255 for sure: no exp
            G = fast_exp(power)
            alpha = ti.min(ALPHA_MAX, op * G)
            if alpha < ALPHA_MIN:
                alpha = 0.0
        return alpha, G, dx, dy

    @ti.kernel
    def raster(mode: ti.template(), rec: F2, tile_start: I1, tile_pair: I2, work: I1, work_start: I1,
               tiles_x: ti.i32, width: ti.i32, height: ti.i32, out: F3, d_rgb: F3, d_depth: F2, d_alpha: F2,
               mask: U2, scratch: VPX, rowdone: I2, pair_out: F2):
        """One traversal for the three passes (``mode`` FORWARD, BACKWARD or FISHER).

        scratch [workers, 256, NPX]: per pixel T, then rgb and depth accumulated so far, then what
        the pass reads of that pixel (see NPX); rowdone [workers, 16]: bit u of row v set once
        that pixel has stopped.
        FORWARD writes out [H, W, 5] (rgb, depth, alpha). BACKWARD reads out and dL/d(rgb,
        depth, alpha) and writes per pair, in pair_out [pairs, 10]: d mean2d (2), d conic (3),
        d opacity, d rgb (3), d depth. FISHER reads out and mask and writes per pair, in
        pair_out [pairs, FISH], the moments over masked pixels from which the reduction builds
        A = sum over those pixels and over r, g, b, depth of g g^T, g = d(channel)/d q,
        q = (mx, my, ca, cb, cc, opacity, z) (see MOM4 and A_TERMS).
        """
        for j in range((work_start.shape[0] - 1) * CHUNK):
            if j % CHUNK == 0:
                w = j // CHUNK
                for wi in range(work_start[w], work_start[w + 1]):
                    t = work[wi]
                    u0 = (t % tiles_x) * TILE
                    v0 = (t // tiles_x) * TILE
                    for k in range(TILE * TILE):
                        v, u = v0 + k // TILE, u0 + k % TILE
                        st = ti.Vector([0.0] * NPX, f32)
                        st[0] = 1.0
                        if ti.static(mode != FORWARD):
                            if v < height and u < width:
                                for c in ti.static(range(4)):
                                    st[5 + c] = out[v, u, c]
                                if ti.static(mode == BACKWARD):
                                    st[9] = d_alpha[v, u] * (1.0 - out[v, u, 4])
                                    for c in ti.static(range(3)):
                                        st[10 + c] = d_rgb[v, u, c]
                                    st[13] = d_depth[v, u]
                                if ti.static(mode == FISHER):
                                    st[9] = ti.cast(mask[v, u] != 0, f32)
                        scratch[w, k] = st
                    for r in range(TILE):
                        rowdone[w, r] = 0
                    n_px = (ti.min(u0 + TILE, width) - u0) * (ti.min(v0 + TILE, height) - v0)
                    n_done = 0
                    for q in range(tile_start[t], tile_start[t + 1]):
                        if n_done >= n_px:  # every pixel has stopped: no more contributions
                            if ti.static(mode == FORWARD):
                                break
                            for c in ti.static(range(GRAD2D if mode == BACKWARD else FISH)):
                                pair_out[tile_pair[q, 1], c] = 0.0  # the pair buffer comes uninitialised
                            continue
                        ua, ub, va, vb = footprint(rec, q, u0, v0, width, height)
                        # the record in registers: the pixel loop then reads only the scratch
                        mx, my, ca, cb, cc = rec[q, R_MX], rec[q, R_MY], rec[q, R_CA], rec[q, R_CB], rec[q, R_CC]
                        op, pmin = rec[q, R_OP], rec[q, R_PMIN]
                        col = ti.Vector([rec[q, R_R], rec[q, R_G], rec[q, R_B], rec[q, R_Z]], f32)
                        acc_pair = ti.Vector([0.0] * FISH, f32)  # BACKWARD uses the first 10
                        span = ((1 << (ub - ua + 1)) - 1) << (ua - u0)  # the footprint's columns
                        for v in range(va, vb + 1):
                            bits = rowdone[w, v - v0]
                            if (bits & span) == span:
                                continue  # nothing left to composite on this row
                            for u in range(ua, ub + 1):
                                k = (v - v0) * TILE + (u - u0)
                                if (bits >> (u - u0)) & 1 == 0:
                                    alpha, G, dx, dy = alpha_at(mx, my, ca, cb, cc, op, pmin, u, v)
                                    if alpha > 0.0:
                                        st = scratch[w, k]
                                        T = st[0]
                                        T_next = T * (1.0 - alpha)
                                        if T_next < T_MIN:  # the pixel stops before this Gaussian
                                            bits |= 1 << (u - u0)
                                            rowdone[w, v - v0] = bits
                                            n_done += 1
                                        else:
                                            wt = alpha * T
                                            st[0] = T_next
                                            if ti.static(mode == FORWARD):
                                                for c in ti.static(range(4)):
                                                    st[c + 1] = st[c + 1] + wt * col[c]
                                                scratch[w, k] = st
                                            else:
                                                # a[c] = d(channel c)/d alpha, from what lies behind
                                                a = ti.Vector([0.0] * 4, f32)
                                                inv = 1.0 / (1.0 - alpha)  # one division, not five
                                                for c in ti.static(range(4)):
                                                    acc = st[c + 1] + wt * col[c]
                                                    st[c + 1] = acc
                                                    a[c] = T * col[c] - (st[5 + c] - acc) * inv
                                                scratch[w, k] = st
                                                if ti.static(mode == BACKWARD):
                                                    # d alpha / d(mx, my, ca, cb, cc, opacity); 0 when clamped
                                                    du = ti.Vector([0.0] * 6, f32)
                                                    if op * G < ALPHA_MAX:
                                                        du = ti.Vector([-alpha * (ca * dx + cb * dy),
                                                                        -alpha * (cb * dx + cc * dy),
                                                                        -0.5 * alpha * dx * dx, -alpha * dx * dy,
                                                                        -0.5 * alpha * dy * dy, G], f32)
                                                    g_alpha = st[9] * inv
                                                    for c in ti.static(range(4)):
                                                        g_alpha += st[10 + c] * a[c]
                                                        acc_pair[6 + c] += wt * st[10 + c]
                                                    for c in ti.static(range(6)):
                                                        acc_pair[c] += g_alpha * du[c]
                                                if ti.static(mode == FISHER):
                                                    if st[9] != 0.0:
                                                        # moments of s = sum_c a_c^2 g^2 and of
                                                        # c = a_depth w g (g = alpha; 0 when clamped)
                                                        g = alpha if op * G < ALPHA_MAX else 0.0
                                                        sy = a.dot(a) * g * g
                                                        cy = a[3] * wt * g
                                                        dxp = ti.Vector([1.0, dx, dx * dx, dx * dx * dx, 0.0], f32)
                                                        dxp[4] = dxp[3] * dx
                                                        for b in ti.static(range(5)):
                                                            for i4 in ti.static(range(N_MOM4)):
                                                                if ti.static(MOM4[i4][1] == b):
                                                                    acc_pair[i4] += sy * dxp[MOM4[i4][0]]
                                                            if ti.static(b <= 2):
                                                                for i2 in ti.static(range(6)):
                                                                    if ti.static(MONO[i2][1] == b):
                                                                        acc_pair[N_MOM4 + i2] += cy * dxp[MONO[i2][0]]
                                                            sy *= dy
                                                            cy *= dy
                                                        acc_pair[FISH - 1] += wt * wt
                        if ti.static(mode == BACKWARD):
                            for c in ti.static(range(GRAD2D)):
                                pair_out[tile_pair[q, 1], c] = acc_pair[c]
                        if ti.static(mode == FISHER):
                            for c in ti.static(range(FISH)):
                                pair_out[tile_pair[q, 1], c] = acc_pair[c]
                    if ti.static(mode == FORWARD):
                        for v in range(v0, ti.min(v0 + TILE, height)):
                            for u in range(u0, ti.min(u0 + TILE, width)):
                                k = (v - v0) * TILE + (u - u0)
                                st = scratch[w, k]
                                for c in ti.static(range(4)):
                                    out[v, u, c] = st[c + 1]
                                out[v, u, 4] = 1.0 - st[0]

    @ti.func
    def vjp_3d(means: ti.template(), quats: ti.template(), log_scales: ti.template(), logits: ti.template(),
               cam: ti.template(), Rcw: ti.template(), i, gqs, n_rows, iso):
        """Gradients [n, 14] w.r.t. (mean 3, quat 4, log-scale 3, logit 1) of the first n_rows of
        n linear functions with gradients gqs [n, 7] w.r.t. q = (mx, my, ca, cb, cc, opacity,
        z), and in the last three columns the conic (ca, cb, cc) itself; the projection is
        computed once for all. iso != 0: the three scales are one (isotropic), whose gradient
        goes in the first scale column."""
        W = ti.Matrix([[Rcw[0, 0], Rcw[0, 1], Rcw[0, 2]], [Rcw[1, 0], Rcw[1, 1], Rcw[1, 2]],
                       [Rcw[2, 0], Rcw[2, 1], Rcw[2, 2]]], f32)
        p = W @ ti.Vector([means[i, 0], means[i, 1], means[i, 2]], f32) + ti.Vector([cam[4], cam[5], cam[6]], f32)
        qw, qx, qy, qz = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        qn = ti.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        w_, x_, y_, z_ = qw / qn, qx / qn, qy / qn, qz / qn
        s = scales_of(log_scales, i)
        Rq = ti.Matrix.identity(f32, 3)
        N = ti.Matrix.zero(f32, 3, 3)
        cov_c = ti.Matrix.identity(f32, 3) * (s[0] * s[0])  # isotropic: s^2 I whatever the rotation
        if iso == 0:
            Rq = quat_rot(qw, qx, qy, qz)
            M = ti.Matrix([[Rq[r, c] * s[c] for c in range(3)] for r in range(3)], f32)  # Rq diag(s)
            N = W @ M
            cov_c = N @ N.transpose()
        fx, fy = cam[0], cam[1]
        x, y, z = p[0], p[1], p[2]
        iz = 1.0 / z
        # J = [[j00, 0, j02], [0, j11, j12]] written out: its zeros cost nothing then
        j00, j02, j11, j12 = fx * iz, -fx * x * iz * iz, fy * iz, -fy * y * iz * iz
        a, b, c = cov2_of(cov_c, j00, j02, j11, j12)
        det = a * c - b * b
        Con = ti.Matrix([[c / det, -b / det], [-b / det, a / det]], f32)
        op = sigmoid(logits[i])
        out = ti.Matrix.zero(f32, gqs.n, 14)
        for n in range(n_rows):  # a loop, not unrolled: the body compiles once
            # conic = inv(cov2 + 0.3 I): dL/dcov2 = -Con Gc Con, Gc the symmetric gradient of the conic
            Gc = ti.Matrix([[gqs[n, 2], 0.5 * gqs[n, 3]], [0.5 * gqs[n, 3], gqs[n, 4]]], f32)
            dcov2 = -(Con @ Gc @ Con)
            # K = dcov2 J, dcov_c = J^T K, dJ = 2 K cov_c (only J's non-zero entries)
            K = ti.Matrix([[dcov2[r, 0] * j00, dcov2[r, 1] * j11, dcov2[r, 0] * j02 + dcov2[r, 1] * j12]
                           for r in range(2)], f32)
            dcov_c = ti.Matrix([[j00 * K[0, q] for q in range(3)], [j11 * K[1, q] for q in range(3)],
                                [j02 * K[0, q] + j12 * K[1, q] for q in range(3)]], f32)
            dJ00 = 2.0 * (K[0, 0] * cov_c[0, 0] + K[0, 1] * cov_c[1, 0] + K[0, 2] * cov_c[2, 0])
            dJ02 = 2.0 * (K[0, 0] * cov_c[0, 2] + K[0, 1] * cov_c[1, 2] + K[0, 2] * cov_c[2, 2])
            dJ11 = 2.0 * (K[1, 0] * cov_c[0, 1] + K[1, 1] * cov_c[1, 1] + K[1, 2] * cov_c[2, 1])
            dJ12 = 2.0 * (K[1, 0] * cov_c[0, 2] + K[1, 1] * cov_c[1, 2] + K[1, 2] * cov_c[2, 2])
            # p_c from mean2d, depth and J
            dp = ti.Vector([gqs[n, 0] * fx * iz, gqs[n, 1] * fy * iz,
                            -gqs[n, 0] * fx * x * iz * iz - gqs[n, 1] * fy * y * iz * iz + gqs[n, 6]], f32)
            dp[0] += dJ02 * (-fx * iz * iz)
            dp[1] += dJ12 * (-fy * iz * iz)
            dp[2] += (dJ00 * (-fx * iz * iz) + dJ02 * (2.0 * fx * x * iz * iz * iz)
                      + dJ11 * (-fy * iz * iz) + dJ12 * (2.0 * fy * y * iz * iz * iz))
            dmean = W.transpose() @ dp
            out[n, 0], out[n, 1], out[n, 2] = dmean[0], dmean[1], dmean[2]
            out[n, 10] = gqs[n, 5] * op * (1.0 - op)
            out[n, 11], out[n, 12], out[n, 13] = Con[0, 0], Con[0, 1], Con[1, 1]
            if iso != 0:
                # Sigma = s^2 I: dL/dlog s = 2 s^2 trace(W^T dcov_c W) = 2 s^2 trace(dcov_c); the
                # rotation does not matter (its gradient is 0); all of it in the first scale column
                out[n, 7] = 2.0 * s[0] * s[0] * (dcov_c[0, 0] + dcov_c[1, 1] + dcov_c[2, 2])
                continue
            # cov_c = N N^T with N = W M: dN = 2 dcov_c N, dM = W^T dN
            dM = W.transpose() @ (2.0 * (dcov_c @ N))
            dR = ti.Matrix([[dM[r, c] * s[c] for c in range(3)] for r in range(3)], f32)  # dM diag(s)
            dS = ti.Vector([Rq[0, c] * dM[0, c] + Rq[1, c] * dM[1, c] + Rq[2, c] * dM[2, c] for c in range(3)], f32)
            # rotation matrix entries w.r.t. the unit quaternion (w, x, y, z)
            dw = 2.0 * (-z_ * (dR[0, 1] - dR[1, 0]) + y_ * (dR[0, 2] - dR[2, 0]) + x_ * (dR[2, 1] - dR[1, 2]))
            dx = 2.0 * (y_ * (dR[0, 1] + dR[1, 0]) + z_ * (dR[0, 2] + dR[2, 0]) + w_ * (dR[2, 1] - dR[1, 2])
                        - 2.0 * x_ * (dR[1, 1] + dR[2, 2]))
            dy = 2.0 * (x_ * (dR[0, 1] + dR[1, 0]) + w_ * (dR[0, 2] - dR[2, 0]) + z_ * (dR[1, 2] + dR[2, 1])
                        - 2.0 * y_ * (dR[0, 0] + dR[2, 2]))
            dz = 2.0 * (w_ * (dR[1, 0] - dR[0, 1]) + x_ * (dR[0, 2] + dR[2, 0]) + y_ * (dR[1, 2] + dR[2, 1])
                        - 2.0 * z_ * (dR[0, 0] + dR[1, 1]))
            # through the normalisation q / |q|
            dot = dw * w_ + dx * x_ + dy * y_ + dz * z_
            out[n, 3] = (dw - dot * w_) / qn
            out[n, 4] = (dx - dot * x_) / qn
            out[n, 5] = (dy - dot * y_) / qn
            out[n, 6] = (dz - dot * z_) / qn
            out[n, 7], out[n, 8], out[n, 9] = dS[0] * s[0], dS[1] * s[1], dS[2] * s[2]
        return out

    @ti.kernel
    def reduce_pairs(fisher: ti.i32, iso: ti.i32, order: I1, pair_start: I1, count_sorted: I1, pairs: F2,
                     means: F2, quats: F2, log_scales: F2, logits: F1, cam: F1, Rcw: F2, out: F2):
        """Per Gaussian, its pairs summed and carried to the 3D parameters; out [N, 14] as means 3,
        quats 4, three log-scales (an isotropic set's one scale in the first), logit, rgb 3.

        fisher = 0: pairs [pairs, GRAD2D] are 2D gradients; out is the gradient (one
        vector-Jacobian product). fisher = 1: pairs [pairs, FISH] are Fisher moments, expanded
        into the accumulator A (see A_TERMS); out is diag(M^T A M), M = dq/dtheta,
        q = (mx, my, ca, cb, cc, opacity, z), using M's sparsity: means reach every q but
        opacity, rotation and scales only the conic, the logit only the opacity; the conic's
        rows of M by three vector-Jacobian products sharing one projection; colours: the sum of
        w^2 for each channel. One kernel for both, so the heavy projection code compiles once."""
        for k in range(order.shape[0]):
            i = order[k]
            S = ti.Vector([0.0] * FISH, f32)  # the pairs summed
            for j in range(pair_start[k], pair_start[k] + count_sorted[k]):
                for c in ti.static(range(FISH)):
                    if c < pairs.shape[1]:
                        S[c] += pairs[j, c]
            G = ti.Matrix([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]], f32)  # the conic's rows
            n_rows = 3
            if fisher == 0:
                for c in ti.static(range(6)):
                    G[0, c] = S[c]
                G[0, 6] = S[9]
                n_rows = 1
            D = vjp_3d(means, quats, log_scales, logits, cam, Rcw, i, G, n_rows, iso)
            if fisher == 0:
                for c in ti.static(range(11)):  # means, quats, three log-scales, logit
                    out[i, c] = D[0, c]
                for c in ti.static(range(3)):
                    out[i, 11 + c] = S[6 + c]
            else:
                op = sigmoid(logits[i])
                coef = ti.Vector([-D[0, 11], -D[0, 12], -D[0, 13], -0.5, -1.0, 1.0 / op], f32)
                A = ti.Vector([0.0] * 28, f32)
                for e in ti.static(range(28)):
                    for term in ti.static(A_TERMS[e]):
                        f = S[term[1]]
                        for ci in ti.static(term[0]):
                            f *= coef[ci]
                        A[e] += f
                W = ti.Matrix([[Rcw[0, 0], Rcw[0, 1], Rcw[0, 2]], [Rcw[1, 0], Rcw[1, 1], Rcw[1, 2]],
                               [Rcw[2, 0], Rcw[2, 1], Rcw[2, 2]]], f32)
                p = W @ ti.Vector([means[i, 0], means[i, 1], means[i, 2]], f32) + ti.Vector(
                    [cam[4], cam[5], cam[6]], f32)
                iz = 1.0 / p[2]
                for c in ti.static(range(3)):  # mean columns
                    m = ti.Vector([
                        cam[0] * iz * W[0, c] - cam[0] * p[0] * iz * iz * W[2, c],
                        cam[1] * iz * W[1, c] - cam[1] * p[1] * iz * iz * W[2, c],
                        D[0, c], D[1, c], D[2, c], 0.0, W[2, c]], f32)
                    acc = 0.0
                    for a in ti.static([0, 1, 2, 3, 4, 6]):  # m^T A m, A symmetric
                        for b in ti.static([0, 1, 2, 3, 4, 6]):
                            if ti.static(a <= b):
                                acc += ti.static(1.0 if a == b else 2.0) * m[a] * A[ti.static(A_INDEX[a][b])] * m[b]
                    out[i, c] = acc
                for c in ti.static(range(3, 10)):  # rotation and scale columns: conic rows only
                    acc = 0.0
                    for a in ti.static(range(3)):
                        for b in ti.static(range(a, 3)):
                            k2 = ti.static(1.0 if a == b else 2.0)
                            acc += k2 * D[a, c] * A[ti.static(A_INDEX[a + 2][b + 2])] * D[b, c]
                    out[i, c] = acc
                out[i, 10] = A[ti.static(A_INDEX[5][5])] * (op * (1.0 - op)) ** 2
                for c in ti.static(range(3)):
                    out[i, 11 + c] = A[27]

    class K:
        pass

    ns = K()
    for f in (project, bin_tiles, pack, raster, reduce_pairs):
        setattr(ns, f.__name__, f)
    return ns
