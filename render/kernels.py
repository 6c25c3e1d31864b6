"""Taichi kernels of the splatting pipeline (float32, CPU by default). Private to ``render``.

Design notes (measured on a 2-core CPU, see the render issue's notes):
- Rasterisation runs per tile and, inside a tile, record by record (depth order) over the
  rows of that record's footprint square, each row's 16 pixels as one lane vector (Taichi's
  vectors stay LLVM vectors on the CPU, see ``backend``: SIMD code for the host). A tile's
  per-pixel state lives in 16x16 planes local to the worker. Per pixel this is exactly the
  usual front-to-back compositing with early termination (a pixel that stops is masked
  out of its row). This is about twice as fast as the scalar per-pixel loop it replaced, and
  as fast as the same algorithm written with AVX-512 intrinsics in C on this machine.
- The records are read through each tile's list, one record ahead (their loads, scattered
  over the projections, overlap the compositing before them); copying them into tile
  order first cost more than it saved.
- Taichi compiles ``a[i] += x`` on a global array to an atomic add (a compare-and-swap loop
  for floats): every array update here is written ``a[i] = a[i] + x``, which is safe since
  each element has a single writer.
- Threads: a Taichi CPU range-for is cut into contiguous chunks of at least 512 iterations,
  so the tile loops run as ``n_workers * 512`` iterations of which only every 512th works,
  each on its own list of tiles balanced by cost. Each tile is processed by one worker:
  per-pair gradient and Fisher buffers have a single writer and need no atomics.
- Gradients and Fisher moments are accumulated per (tile, Gaussian) pair as per-lane sums
  over the footprint's rows (a pixel's dx is its lane's, so dx^a factors out of the row sums),
  summed over the lanes once per record, laid out Gaussian by Gaussian in index order, then
  reduced per Gaussian (in index order: sequential reads) and carried to the 3D parameters.
- Tried and dropped: the same lane rows with Taichi's default scalarised vectors (no
  faster than scalar code, five times slower to compile); a branch-free scalar pixel loop;
  8-lane half rows (twice the row visits: slower); loads split to match the two 256-bit
  stores LLVM makes of a row (no change); one degree-11 polynomial for exp instead of the
  range reduction (a longer dependency chain: no change); a shuffle-and-add tree for the lane
  sums (no change); skipping rows the conic says cannot reach 1/255 (no measurable change);
  culling the tiles of a footprint box that no pixel can reach with alpha 1/255 (14 % fewer
  pairs, but the test cost the projection more than the raster saved); 64-byte records.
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

# a Gaussian's projected record, written per Gaussian by the projection and read by the raster
# through each tile's list (copying the records into tile order first cost more than it saved)
R_MX, R_MY, R_CA, R_CB, R_CC, R_OP, R_Z, R_RAD, R_R, R_G, R_B = range(11)
REC = 11
# per-pair 2D gradient: d mean2d (2), d conic (3), d opacity, d rgb (3), d depth
GRAD2D = 10
# a tile's per-pixel planes (16x16, local to the worker; unlike global arrays they are not
# reloaded after every store, and a row of one is a single vector load), set up once per tile.
# Every pass: T, the transmittance so far. FORWARD: rgb and depth so far (4). FISHER: what lies
# behind, final minus so far, of rgb and depth (4), and the mask. BACKWARD: dL/d(rgb, depth) (4)
# and Q = dL/dalpha T_final - sum_c dL/dc (final_c - so far_c), from which dL/d(this alpha)
# = (Q + wt dL/dc . c) / (1 - alpha) + T dL/dc . c, with dL/dc . c = sum_c dL/dc_c c_c.
P_T, P_CH, P_AUX = 0, 1, 5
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
        """The three scales; an isotropic set's [N, 1] log-scales give its one scale three times."""
        last = log_scales.shape[1] - 1
        return ti.Vector([clamped_exp(log_scales[i, ti.min(k, last)]) for k in range(3)], f32)

    @ti.func
    def cam_point(Rcw: ti.template(), cam: ti.template(), means: ti.template(), i):
        """Gaussian i's mean in the camera frame, as three scalars (small matrix products are
        written out here: as matrices they become vector shuffles, see backend, and Taichi's
        matrix operators are library functions its front end translates again at every use)."""
        return [Rcw[r, 0] * means[i, 0] + Rcw[r, 1] * means[i, 1] + Rcw[r, 2] * means[i, 2] + cam[4 + r]
                for r in range(3)]

    @ti.func
    def rot_scale(W, Rq, s):
        """N = W Rq diag(s): cov_c = N N^T."""
        return ti.Matrix([[(W[r, 0] * Rq[0, q] + W[r, 1] * Rq[1, q] + W[r, 2] * Rq[2, q]) * s[q] for q in range(3)]
                          for r in range(3)], f32)

    @ti.func
    def gram(N):
        """N N^T."""
        return ti.Matrix([[N[r, 0] * N[q, 0] + N[r, 1] * N[q, 1] + N[r, 2] * N[q, 2] for q in range(3)]
                          for r in range(3)], f32)

    @ti.kernel
    def project(means: F2, quats: F2, log_scales: F2, logits: F1, rgb: F2, cam: F1, Rcw: F2, iso: ti.i32,
                width: ti.i32, height: ti.i32, proj: F2, rect: I2, depth_key: F1):
        """proj [N, REC]: each Gaussian's record; rect [N, 5]: its box of tiles x0, y0, x1, y1 and
        how many tiles that is (0: culled, behind the camera, past far or off-screen);
        depth_key [N]: its depth, or +inf when culled (culled ones then sort last)."""
        # cam = (fx, fy, cx, cy, tx, ty, tz, near, far)
        tiles_x = (width + TILE - 1) // TILE
        tiles_y = (height + TILE - 1) // TILE
        for i in range(means.shape[0]):
            rect[i, 4] = 0
            depth_key[i] = ti.math.inf
            p = cam_point(Rcw, cam, means, i)
            if p[2] > cam[7] and p[2] < cam[8]:
                fx, fy = cam[0], cam[1]
                iz = 1.0 / p[2]
                j00, j02, j11, j12 = fx * iz, -fx * p[0] * iz * iz, fy * iz, -fy * p[1] * iz * iz
                a, b, c = 0.0, 0.0, 0.0
                if iso != 0:  # s^2 I whatever the rotation: J J^T s^2 + 0.3 I
                    s2 = clamped_exp(2.0 * log_scales[i, 0])
                    a = s2 * (j00 * j00 + j02 * j02) + DILATION
                    b = s2 * (j02 * j12)
                    c = s2 * (j11 * j11 + j12 * j12) + DILATION
                else:
                    W = ti.Matrix([[Rcw[r, q] for q in range(3)] for r in range(3)], f32)
                    s = scales_of(log_scales, i)
                    Rq = quat_rot(quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3])
                    a, b, c = cov2_of(gram(rot_scale(W, Rq, s)), j00, j02, j11, j12)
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
                        rect[i, 0] = x0
                        rect[i, 1] = y0
                        rect[i, 2] = x1
                        rect[i, 3] = y1
                        rect[i, 4] = (x1 - x0) * (y1 - y0)
                        depth_key[i] = p[2]

    @ti.kernel
    def bin_tiles(order: I1, rect: I2, pair_start: I1, tiles_x: ti.i32, cursor: I2, tile_start: I1, tile_pair: I2):
        """Each tile's list of (Gaussian, pair id), in depth order: order [M] the visible Gaussians
        in depth order, with their rect [M, 5]; pair_start [N] where each Gaussian's pairs start
        (pairs are laid out Gaussian by Gaussian in index order);
        cursor [workers, n_tiles] and tile_start [n_tiles + 1] come zeroed; tile_pair [pairs, 2].
        Each worker takes a contiguous run of the depth order, so no atomics are needed and
        the lists stay in depth order."""
        n_workers = cursor.shape[0]
        m = order.shape[0]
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
                    i = order[k]
                    j = pair_start[i]
                    for ty in range(rect[k, 1], rect[k, 3]):
                        for tx in range(rect[k, 0], rect[k, 2]):
                            t = ty * tiles_x + tx
                            pos = cursor[w, t]
                            cursor[w, t] = pos + 1
                            tile_pair[pos, 0] = i
                            tile_pair[pos, 1] = j
                            j += 1

    @ti.func
    def footprint(mx, my, r, u0, v0, width, height):
        """Pixel box [ua, ub] x [va, vb] of a footprint square (centre, half-side r) inside the tile at (u0, v0)."""
        ua = ti.max(u0, ti.cast(ti.ceil(mx - r), ti.i32))
        ub = ti.min(ti.min(u0 + TILE - 1, width - 1), ti.cast(ti.floor(mx + r), ti.i32))
        va = ti.max(v0, ti.cast(ti.ceil(my - r), ti.i32))
        vb = ti.min(ti.min(v0 + TILE - 1, height - 1), ti.cast(ti.floor(my + r), ti.i32))
        return ua, ub, va, vb

    @ti.func
    def exp_lanes(x):
        """exp(x) of a lane vector, x in [-8, 0], to about 2e-7 relative: fast_exp's polynomial
        times 2^n built from four selects (vector float-to-int casts do not compile here)."""
        t = x * 1.4426950408889634
        n = ti.floor(t + 0.5)
        f = t - n
        p = f * 1.535336188319500e-4 + 1.339887440266574e-3  # a vector from the first operation on
        p = p * f + 9.618437357674640e-3
        p = p * f + 5.550332471162809e-2
        p = p * f + 2.402264791363012e-1
        p = p * f + 6.931472028550421e-1
        p = p * f + 1.0
        # n in -12 .. 0. Float constants and no unary minus: both compile to integer vector ops here
        for b in ti.static((8.0, 4.0, 2.0, 1.0)):
            p = ti.select(n <= ti.static(-b), p * ti.static(2.0 ** -b), p)
            if ti.static(b > 1.0):
                n = ti.select(n <= ti.static(-b), n + b, n)
        return p

    @ti.func
    def load_record(proj: ti.template(), i):
        return ti.Vector([proj[i, c] for c in ti.static(range(REC))], f32)

    @ti.kernel
    def raster(mode: ti.template(), proj: F2, tile_start: I1, tile_pair: I2, work: I1, work_start: I1,
               tiles_x: ti.i32, width: ti.i32, height: ti.i32, out: F3, d_rgb: F3, d_depth: F2, d_alpha: F2,
               mask: U2, pair_out: F2):
        """One traversal for the three passes (``mode`` FORWARD, BACKWARD or FISHER).

        A tile's pixels are kept in local 16x16 planes (see P_T, P_CH, P_AUX) and a record is
        composited a footprint row at a time, the row's 16 pixels as one lane vector.
        FORWARD writes out [H, W, 5] (rgb, depth, alpha). BACKWARD reads out and dL/d(rgb,
        depth, alpha) and writes per pair, in pair_out [pairs, 10]: d mean2d (2), d conic (3),
        d opacity, d rgb (3), d depth. FISHER reads out and mask and writes per pair, in
        pair_out [pairs, FISH], the moments over masked pixels from which the reduction builds
        A = sum over those pixels and over r, g, b, depth of g g^T, g = d(channel)/d q,
        q = (mx, my, ca, cb, cc, opacity, z) (see MOM4 and A_TERMS).
        """
        n_planes = ti.static(5 if mode == FORWARD else 6)
        for j in range((work_start.shape[0] - 1) * CHUNK):
            if j % CHUNK == 0:
                w = j // CHUNK
                lane = ti.Vector([float(l) for l in range(TILE)], f32)
                lane_bit = ti.Vector([1 << l for l in range(TILE)], ti.i32)
                zero = ti.Vector([0.0] * TILE, f32)
                planes = [ti.Matrix.zero(f32, TILE, TILE) for _ in ti.static(range(n_planes))]
                for wi in range(work_start[w], work_start[w + 1]):
                    t = work[wi]
                    u0 = (t % tiles_x) * TILE
                    v0 = (t // tiles_x) * TILE
                    rowdone = ti.Vector([0] * TILE, ti.i32)  # bit l of row r: that pixel has stopped
                    for r in range(TILE):
                        for l in range(TILE):  # runtime loops: less code to compile, once per tile
                            planes[P_T][r, l] = 1.0
                            if ti.static(mode == FORWARD):
                                for c in ti.static(range(4)):
                                    planes[P_CH + c][r, l] = 0.0
                            else:
                                # pixels past the image edge (never composited) read the edge's values
                                v = ti.min(v0 + r, height - 1)
                                u = ti.min(u0 + l, width - 1)
                                if ti.static(mode == BACKWARD):
                                    d_out = ti.Vector([d_rgb[v, u, 0], d_rgb[v, u, 1], d_rgb[v, u, 2], d_depth[v, u]])
                                    q = d_alpha[v, u] * (1.0 - out[v, u, 4])
                                    for c in ti.static(range(4)):
                                        planes[P_CH + c][r, l] = d_out[c]
                                        q -= d_out[c] * out[v, u, c]
                                    planes[P_AUX][r, l] = q
                                if ti.static(mode == FISHER):
                                    for c in ti.static(range(4)):
                                        planes[P_CH + c][r, l] = out[v, u, c]
                                    planes[P_AUX][r, l] = ti.cast(mask[v, u] != 0, f32)
                    n_px = (ti.min(u0 + TILE, width) - u0) * (ti.min(v0 + TILE, height) - v0)
                    n_done = 0
                    q_end = tile_start[t + 1]
                    # the records are read one ahead: their loads (scattered over the projections)
                    # then overlap the compositing of the one before
                    nxt = load_record(proj, tile_pair[tile_start[t], 0])
                    for q in range(tile_start[t], q_end):
                        rec = nxt
                        nxt = load_record(proj, tile_pair[ti.min(q + 1, q_end - 1), 0])
                        if n_done >= n_px:  # every pixel has stopped: no more contributions
                            if ti.static(mode == FORWARD):
                                break
                            for c in ti.static(range(GRAD2D if mode == BACKWARD else FISH)):
                                pair_out[tile_pair[q, 1], c] = 0.0  # the pair buffer comes uninitialised
                            continue
                        mx, my, ca, cb, cc = rec[R_MX], rec[R_MY], rec[R_CA], rec[R_CB], rec[R_CC]
                        op = rec[R_OP]
                        col = ti.Vector([rec[R_R], rec[R_G], rec[R_B], rec[R_Z]], f32)
                        ua, ub, va, vb = footprint(mx, my, rec[R_RAD], u0, v0, width, height)
                        span = ((1 << (ub - ua + 1)) - 1) << (ua - u0)  # the footprint's columns
                        dx = (mx - ti.cast(u0, f32)) - lane  # per lane, the same on every row
                        hx = -0.5 * ca * dx * dx
                        # per-lane sums over the footprint's rows; the lanes are summed once per
                        # record. BACKWARD: e = g_alpha alpha times dy^0..2, g_alpha G, wt dL/d(channel),
                        # wt. FISHER: s dy^0..4, c dy^0..2, w^2 (the pixel's dx^a is its lane's, see
                        # MOM4). A record that composites no pixel skips the lane sums.
                        sums = [zero for _ in ti.static(range(9))]
                        for v in range(va, vb + 1):
                            r = v - v0
                            bits = rowdone[r]
                            live = span & ~bits
                            if live == 0:
                                continue  # nothing left to composite on this row
                            dy = my - ti.cast(v, f32)
                            power = hx + (-0.5 * cc * dy * dy) - (cb * dy) * dx
                            # exp(-8) < 1/255: the clamp changes no alpha that is kept
                            G = exp_lanes(ti.min(ti.max(power, -8.0), 0.0))
                            alpha = ti.min(ALPHA_MAX, op * G)
                            alpha = ti.select(((live & lane_bit) != 0) & (power <= 0.0) & (alpha >= ALPHA_MIN),
                                              alpha, zero)
                            T = planes[P_T][r, :]
                            T_next = T * (1.0 - alpha)
                            wt = ti.select(T_next >= T_MIN, alpha * T, zero)  # > 0: this pixel composites it
                            planes[P_T][r, :] = ti.select(T_next >= T_MIN, T_next, T)
                            if ti.static(mode == FORWARD):
                                for c in ti.static(range(4)):
                                    planes[P_CH + c][r, :] = planes[P_CH + c][r, :] + wt * col[c]
                            else:
                                inv = 1.0 / (1.0 - alpha)
                                # d alpha / d(2D parameters) vanishes where alpha is clamped
                                g = ti.select((wt > 0.0) & (op * G < ALPHA_MAX), alpha, zero)
                                if ti.static(mode == BACKWARD):
                                    d_dot_c = zero  # dL/dc . c
                                    for c in ti.static(range(4)):
                                        d_out = planes[P_CH + c][r, :]
                                        d_dot_c += d_out * col[c]
                                        sums[4 + c] += wt * d_out
                                    Q = planes[P_AUX][r, :] + wt * d_dot_c
                                    planes[P_AUX][r, :] = Q
                                    g_alpha = Q * inv + T * d_dot_c  # dL/d alpha
                                    e = g_alpha * g
                                    sums[0] += e
                                    sums[1] += e * dy
                                    sums[2] += e * (dy * dy)
                                    sums[3] += ti.select(g > 0.0, g_alpha * G, zero)
                                    sums[8] += wt
                                if ti.static(mode == FISHER):
                                    # a[c] = d(channel c)/d alpha, from what lies behind
                                    a = [zero for _ in ti.static(range(4))]
                                    for c in ti.static(range(4)):
                                        behind = planes[P_CH + c][r, :] - wt * col[c]
                                        planes[P_CH + c][r, :] = behind
                                        a[c] = T * col[c] - behind * inv
                                    m = planes[P_AUX][r, :]
                                    sy = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3]) * g * g * m
                                    cy = a[3] * wt * g * m
                                    dyb = 1.0
                                    for b in ti.static(range(5)):
                                        sums[b] += sy * dyb
                                        if ti.static(b <= 2):
                                            sums[5 + b] += cy * dyb
                                        dyb *= dy
                                    sums[8] += wt * wt * m
                            stops = ti.select((alpha > 0.0) & (T_next < T_MIN), lane_bit,
                                              ti.Vector([0] * TILE, ti.i32)).sum()
                            if stops != 0:  # these pixels stop before this Gaussian
                                rowdone[r] = bits | stops
                                while stops != 0:
                                    stops &= stops - 1
                                    n_done += 1
                        if ti.static(mode == BACKWARD):
                            jp = tile_pair[q, 1]
                            if sums[8].sum() > 0.0:
                                e_dx, e_dy = (sums[0] * dx).sum(), sums[1].sum()
                                pair_out[jp, 0] = -(ca * e_dx + cb * e_dy)
                                pair_out[jp, 1] = -(cb * e_dx + cc * e_dy)
                                pair_out[jp, 2] = -0.5 * (sums[0] * dx * dx).sum()
                                pair_out[jp, 3] = -(sums[1] * dx).sum()
                                pair_out[jp, 4] = -0.5 * sums[2].sum()
                                pair_out[jp, 5] = sums[3].sum()
                                for c in ti.static(range(4)):
                                    pair_out[jp, 6 + c] = sums[4 + c].sum()
                            else:  # no pixel composited it (every sum has a factor wt): all 0
                                for c in ti.static(range(GRAD2D)):
                                    pair_out[jp, c] = 0.0
                        if ti.static(mode == FISHER):
                            jp = tile_pair[q, 1]
                            w2 = sums[8].sum()
                            pair_out[jp, FISH - 1] = w2
                            if w2 > 0.0:
                                dxa = [zero + 1.0, dx, dx * dx, dx * dx * dx, zero]
                                dxa[4] = dxa[3] * dx
                                for i4 in ti.static(range(N_MOM4)):
                                    pair_out[jp, i4] = (sums[MOM4[i4][1]] * dxa[MOM4[i4][0]]).sum()
                                for i2 in ti.static(range(6)):
                                    pair_out[jp, N_MOM4 + i2] = (sums[5 + MONO[i2][1]] * dxa[MONO[i2][0]]).sum()
                            else:  # no masked pixel composited it (every term needs wt > 0 and m != 0): all 0
                                for c in ti.static(range(FISH - 1)):
                                    pair_out[jp, c] = 0.0
                    if ti.static(mode == FORWARD):
                        for r in range(ti.min(TILE, height - v0)):
                            for l in range(ti.min(TILE, width - u0)):
                                for c in ti.static(range(4)):
                                    out[v0 + r, u0 + l, c] = planes[P_CH + c][r, l]
                                out[v0 + r, u0 + l, 4] = 1.0 - planes[P_T][r, l]

    @ti.func
    def vjp_3d(means: ti.template(), quats: ti.template(), log_scales: ti.template(), logits: ti.template(),
               cam: ti.template(), Rcw: ti.template(), i, gqs, n_rows, iso):
        """Gradients [n, 14] w.r.t. (mean 3, quat 4, log-scale 3, logit 1) of the first n_rows of
        n linear functions with gradients gqs [n, 7] w.r.t. q = (mx, my, ca, cb, cc, opacity,
        z), and in the last three columns the conic (ca, cb, cc) itself; the projection is
        computed once for all. iso != 0: the three scales are one (isotropic), whose gradient
        goes in the first scale column."""
        # small products written out (see cam_point)
        W = ti.Matrix([[Rcw[r, q] for q in range(3)] for r in range(3)], f32)
        x, y, z = cam_point(Rcw, cam, means, i)
        qw, qx, qy, qz = quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3]
        qn = ti.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        w_, x_, y_, z_ = qw / qn, qx / qn, qy / qn, qz / qn
        s = scales_of(log_scales, i)
        fx, fy = cam[0], cam[1]
        iz = 1.0 / z
        # J = [[j00, 0, j02], [0, j11, j12]] written out: its zeros cost nothing then
        j00, j02, j11, j12 = fx * iz, -fx * x * iz * iz, fy * iz, -fy * y * iz * iz
        Rq = ti.Matrix.identity(f32, 3)
        N = ti.Matrix.zero(f32, 3, 3)
        cov_c = ti.Matrix.identity(f32, 3) * (s[0] * s[0])  # isotropic: s^2 I whatever the rotation
        if iso == 0:
            Rq = quat_rot(qw, qx, qy, qz)
            N = rot_scale(W, Rq, s)
            cov_c = gram(N)
        a, b, c = cov2_of(cov_c, j00, j02, j11, j12)
        det = a * c - b * b
        con_a, con_b, con_c = c / det, -b / det, a / det
        op = sigmoid(logits[i])
        out = ti.Matrix.zero(f32, gqs.n, 14)
        for n in range(n_rows):  # a loop, not unrolled: the body compiles once
            # conic = inv(cov2 + 0.3 I): dL/dcov2 = -Con Gc Con, Gc the symmetric gradient of the conic
            g_a, g_b, g_c = gqs[n, 2], 0.5 * gqs[n, 3], gqs[n, 4]
            t00, t01 = con_a * g_a + con_b * g_b, con_a * g_b + con_b * g_c  # Con Gc
            t10, t11 = con_b * g_a + con_c * g_b, con_b * g_b + con_c * g_c
            d00, d01 = -(t00 * con_a + t01 * con_b), -(t00 * con_b + t01 * con_c)
            d10, d11 = -(t10 * con_a + t11 * con_b), -(t10 * con_b + t11 * con_c)
            # K = dcov2 J, dcov_c = J^T K, dJ = 2 K cov_c (only J's non-zero entries)
            K0 = [d00 * j00, d01 * j11, d00 * j02 + d01 * j12]
            K1 = [d10 * j00, d11 * j11, d10 * j02 + d11 * j12]
            dJ00 = 2.0 * (K0[0] * cov_c[0, 0] + K0[1] * cov_c[1, 0] + K0[2] * cov_c[2, 0])
            dJ02 = 2.0 * (K0[0] * cov_c[0, 2] + K0[1] * cov_c[1, 2] + K0[2] * cov_c[2, 2])
            dJ11 = 2.0 * (K1[0] * cov_c[0, 1] + K1[1] * cov_c[1, 1] + K1[2] * cov_c[2, 1])
            dJ12 = 2.0 * (K1[0] * cov_c[0, 2] + K1[1] * cov_c[1, 2] + K1[2] * cov_c[2, 2])
            # p_c from mean2d, depth and J
            dp = [gqs[n, 0] * fx * iz + dJ02 * (-fx * iz * iz),
                  gqs[n, 1] * fy * iz + dJ12 * (-fy * iz * iz),
                  (-gqs[n, 0] * fx * x * iz * iz - gqs[n, 1] * fy * y * iz * iz + gqs[n, 6]
                   + dJ00 * (-fx * iz * iz) + dJ02 * (2.0 * fx * x * iz * iz * iz)
                   + dJ11 * (-fy * iz * iz) + dJ12 * (2.0 * fy * y * iz * iz * iz))]
            for q in ti.static(range(3)):  # W^T dp
                out[n, q] = W[0, q] * dp[0] + W[1, q] * dp[1] + W[2, q] * dp[2]
            out[n, 10] = gqs[n, 5] * op * (1.0 - op)
            out[n, 11], out[n, 12], out[n, 13] = con_a, con_b, con_c
            if iso != 0:
                # Sigma = s^2 I: dL/dlog s = 2 s^2 trace(W^T dcov_c W) = 2 s^2 trace(dcov_c); the
                # rotation does not matter (its gradient is 0); all of it in the first scale column
                out[n, 7] = 2.0 * s[0] * s[0] * (j00 * K0[0] + j11 * K1[1] + j02 * K0[2] + j12 * K1[2])
                continue
            dcov_c = ti.Matrix([[j00 * K0[q] for q in range(3)], [j11 * K1[q] for q in range(3)],
                                [j02 * K0[q] + j12 * K1[q] for q in range(3)]], f32)
            # cov_c = N N^T with N = W M: dN = 2 dcov_c N, dM = W^T dN
            dN = ti.Matrix([[2.0 * (dcov_c[r, 0] * N[0, q] + dcov_c[r, 1] * N[1, q] + dcov_c[r, 2] * N[2, q])
                             for q in range(3)] for r in range(3)], f32)
            dM = ti.Matrix([[W[0, r] * dN[0, q] + W[1, r] * dN[1, q] + W[2, r] * dN[2, q] for q in range(3)]
                            for r in range(3)], f32)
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

    @ti.func
    def put(out: ti.template(), i, c: ti.template(), x):
        """out[i, column c of the kernels' layout (three log-scales)], where out [N, 14] has that
        layout or out [N, 12] an isotropic set's public one (one log-scale: columns 8 and 9 dropped)."""
        if ti.static(c < 8):
            out[i, c] = x
        else:
            if ti.static(c >= 10):
                out[i, c - 14 + out.shape[1]] = x
            else:
                if out.shape[1] == 14:
                    out[i, c] = x

    @ti.kernel
    def reduce_pairs(fisher: ti.i32, iso: ti.i32, pair_start: I1, pair_count: I1, pairs: F2,
                     means: F2, quats: F2, log_scales: F2, logits: F1, cam: F1, Rcw: F2, out: F2):
        """Per Gaussian, its pairs summed and carried to the 3D parameters; out [N, 14] as means 3,
        quats 4, three log-scales, logit, rgb 3, or [N, 12] for an isotropic set (one log-scale).

        fisher = 0: pairs [pairs, GRAD2D] are 2D gradients; out is the gradient (one
        vector-Jacobian product). fisher = 1: pairs [pairs, FISH] are Fisher moments, expanded
        into the accumulator A (see A_TERMS); out is diag(M^T A M), M = dq/dtheta,
        q = (mx, my, ca, cb, cc, opacity, z), using M's sparsity: means reach every q but
        opacity, rotation and scales only the conic, the logit only the opacity; the conic's
        rows of M by three vector-Jacobian products sharing one projection; colours: the sum of
        w^2 for each channel. One kernel for both, so the heavy projection code compiles once."""
        # in index order: the parameters, the pairs and out are then read and written in sequence
        for i in range(pair_count.shape[0]):
            if pair_count[i] == 0:
                continue  # culled: out's row stays 0
            S = ti.Vector([0.0] * FISH, f32)  # the pairs summed
            for j in range(pair_start[i], pair_start[i] + pair_count[i]):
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
                    put(out, i, c, D[0, c])
                for c in ti.static(range(3)):
                    put(out, i, 11 + c, S[6 + c])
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
                W = ti.Matrix([[Rcw[r, q] for q in range(3)] for r in range(3)], f32)
                p = cam_point(Rcw, cam, means, i)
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
                    put(out, i, c, acc)
                for c in ti.static(range(3, 10)):  # rotation and scale columns: conic rows only
                    acc = 0.0
                    for a in ti.static(range(3)):
                        for b in ti.static(range(a, 3)):
                            k2 = ti.static(1.0 if a == b else 2.0)
                            acc += k2 * D[a, c] * A[ti.static(A_INDEX[a + 2][b + 2])] * D[b, c]
                    put(out, i, c, acc)
                put(out, i, 10, A[ti.static(A_INDEX[5][5])] * (op * (1.0 - op)) ** 2)
                for c in ti.static(range(3)):
                    put(out, i, 11 + c, A[27])

    class K:
        pass

    ns = K()
    for f in (project, bin_tiles, raster, reduce_pairs):
        setattr(ns, f.__name__, f)
    return ns
