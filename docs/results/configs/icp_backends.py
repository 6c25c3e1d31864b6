"""The ICP back-ends a tracked frame could use, on the same calls: records every ICP call of
three tracked sequences (apartment, 512 px; robot / BB, armchair / FB, jug / SG, the default
registration) and replays each with Open3D's point-to-plane ICP (the registration's), a NumPy
one on a cached SciPy KD-tree, Open3D's tensor ICP, and projective data association on P's
z-buffer in NumPy and in a Taichi kernel (cell 0.5 stage distances, 4 mm at the finest; 3 x 3
cells searched). Prints each one's median ms per call and its pose against Open3D's. An
exploratory study for docs/results/2026-12-25-reacquisition-bounds.md, not one of the project's
commands; one thread everywhere.

    OMP_NUM_THREADS=1 python docs/results/configs/icp_backends.py --steps 25
"""

import argparse
import time

import numpy as np
import open3d as o3d
import taichi as ti
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

reg = o3d.pipelines.registration


def capture(steps: int) -> list[dict]:
    import pz.registration.refine as refine
    import pz.registration.registrar as registrar
    from bench.capture import run_sequence
    from pz.registration import RegistrationConfig

    calls, original = [], refine.icp

    def levels(p):
        return [(np.asarray(v.points).copy(), np.asarray(v.normals).copy() if v.has_normals() else None)
                for v in p.levels]

    def recording(src, target, init, dists, cfg, times, colored, overlap=None, whole_first=False):
        a = original(src, target, init, dists, cfg, times, colored, overlap, whole_first)
        if not colored:
            calls.append(dict(src=levels(src), tgt=levels(target), init=np.array(init), dists=list(dists)))
        return a

    registrar.refine.icp = recording
    for obj, motion in (("robot", "bb"), ("armchair", "fb"), ("jug", "sg")):
        run_sequence("apartment", obj, motion, {"default": RegistrationConfig()}, steps=steps, seed=0)
    registrar.refine.icp = original
    return calls


def cloud(p, n=None):
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    if n is not None:
        c.normals = o3d.utility.Vector3dVector(n)
    return c


def open3d_legacy(c):
    T, crit = c["init"], reg.ICPConvergenceCriteria(1e-6, 1e-6, 30)
    for i, d in enumerate(c["dists"]):
        r = reg.registration_icp(cloud(*c["src"][i]), cloud(*c["tgt"][i]), d, T,
                                 reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=d)), crit)
        T = np.asarray(r.transformation).copy()
    return T


def open3d_tensor(c):
    t = o3d.t.pipelines.registration
    T = c["init"]
    for i, d in enumerate(c["dists"]):
        s = o3d.t.geometry.PointCloud(o3d.core.Tensor(c["src"][i][0]))
        g = o3d.t.geometry.PointCloud(o3d.core.Tensor(c["tgt"][i][0]))
        g.point.normals = o3d.core.Tensor(c["tgt"][i][1])
        kernel = t.robust_kernel.RobustKernel(t.robust_kernel.RobustKernelMethod.TukeyLoss, d)
        r = t.icp(s, g, d, o3d.core.Tensor(T), t.TransformationEstimationPointToPlane(kernel),
                  t.ICPConvergenceCriteria(1e-6, 1e-6, 30))
        T = r.transformation.numpy()
    return T


def _step(x, q, n, d, T):
    """One Tukey-weighted point-to-plane Gauss-Newton step on matched points."""
    r = np.einsum("ij,ij->i", x - q, n)
    w = (1 - (r / d) ** 2) ** 2 * (np.abs(r) < d)
    J = np.hstack([np.cross(x, n), n])
    xi = np.linalg.lstsq((J * w[:, None]).T @ J, -(J * w[:, None]).T @ r, rcond=None)[0]
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    M[:3, 3] = xi[3:]
    return M @ T, np.linalg.norm(xi)


def numpy_kdtree(c):
    T = c["init"].copy()
    for i, d in enumerate(c["dists"]):
        (p, _), (q, n) = c["src"][i], c["tgt"][i]
        tree = cKDTree(q)
        for _ in range(30):
            x = p @ T[:3, :3].T + T[:3, 3]
            dd, j = tree.query(x, distance_upper_bound=d)
            ok = np.isfinite(dd)
            T, moved = _step(x[ok], q[j[ok]], n[j[ok]], d, T)
            if moved < 1e-7:
                break
    return T


def _zbuffer(q, T, p, d, finest):
    """P's nearest point per cell seen from the frame's camera at pose ``T``."""
    Ti = np.linalg.inv(T)
    qc = q @ Ti[:3, :3].T + Ti[:3, 3]
    cell = (0.004 if finest else 0.5 * d) / np.median(p[:, 2])
    front = np.flatnonzero(qc[:, 2] > 1e-3)
    cq = np.floor(qc[front, :2] / qc[front, 2:3] / cell).astype(np.int64)
    lo, hi = cq.min(0) - 1, cq.max(0) + 1
    H, W = int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
    key = (cq[:, 0] - lo[0]) * W + (cq[:, 1] - lo[1])
    order = np.lexsort((qc[front, 2], key))
    k = key[order]
    first = np.r_[True, k[1:] != k[:-1]]
    grid = np.full(H * W, -1, np.int32)
    grid[k[first]] = front[order[first]]
    return Ti, cell, lo, H, W, grid


def numpy_projective(c):
    T = c["init"].copy()
    for i, d in enumerate(c["dists"]):
        (p, _), (q, n) = c["src"][i], c["tgt"][i]
        Ti, cell, lo, H, W, grid = _zbuffer(q, T, p, d, i == len(c["dists"]) - 1)
        for _ in range(30):
            R = Ti @ T
            xc, x = p @ R[:3, :3].T + R[:3, 3], p @ T[:3, :3].T + T[:3, 3]
            cp = np.floor(xc[:, :2] / xc[:, 2:3] / cell).astype(np.int64) - lo
            best, bd = np.full(len(p), -1), np.full(len(p), np.inf)
            for du in (-1, 0, 1):
                for dv in (-1, 0, 1):
                    a, b = cp[:, 0] + du, cp[:, 1] + dv
                    ok = (a >= 0) & (a < H) & (b >= 0) & (b < W)
                    j = np.full(len(p), -1)
                    j[ok] = grid[a[ok] * W + b[ok]]
                    dd = np.full(len(p), np.inf)
                    dd[j >= 0] = np.linalg.norm(x[j >= 0] - q[j[j >= 0]], axis=1)
                    better = dd < bd
                    bd[better], best[better] = dd[better], j[better]
            ok = bd < d
            T, moved = _step(x[ok], q[best[ok]], n[best[ok]], d, T)
            if moved < 1e-7:
                break
    return T


@ti.kernel
def _normal_equations(p: ti.types.ndarray(dtype=ti.math.vec3), q: ti.types.ndarray(dtype=ti.math.vec3),
                      n: ti.types.ndarray(dtype=ti.math.vec3), grid: ti.types.ndarray(dtype=ti.i32),
                      T: ti.types.ndarray(dtype=ti.math.mat4), R: ti.types.ndarray(dtype=ti.math.mat4),
                      cell: ti.f64, lo0: ti.i32, lo1: ti.i32, H: ti.i32, W: ti.i32, d: ti.f64,
                      out: ti.types.ndarray(dtype=ti.f64)):
    for k in range(p.shape[0]):
        s = ti.Vector([p[k][0], p[k][1], p[k][2], 1.0])
        xc, x = (R[0] @ s).xyz, (T[0] @ s).xyz
        if xc[2] > 1e-3:
            a = ti.cast(ti.floor(xc[0] / xc[2] / cell), ti.i32) - lo0
            b = ti.cast(ti.floor(xc[1] / xc[2] / cell), ti.i32) - lo1
            best, bd = -1, d
            for du, dv in ti.static(ti.ndrange((-1, 2), (-1, 2))):
                if 0 <= a + du < H and 0 <= b + dv < W:
                    j = grid[(a + du) * W + b + dv]
                    if j >= 0 and (x - q[j]).norm() < bd:
                        bd, best = (x - q[j]).norm(), j
            if best >= 0:
                r = (x - q[best]).dot(n[best])
                if ti.abs(r) < d:
                    w = (1 - (r / d) ** 2) ** 2
                    c = x.cross(n[best])
                    J = ti.Vector([c[0], c[1], c[2], n[best][0], n[best][1], n[best][2]])
                    for u in ti.static(range(6)):
                        for v in ti.static(range(u, 6)):  # the upper triangle; the caller mirrors it
                            out[u * 6 + v] += w * J[u] * J[v]
                        out[36 + u] -= w * J[u] * r


def taichi_projective(c):
    T = c["init"].copy()
    out = np.zeros(42)
    for i, d in enumerate(c["dists"]):
        (p, _), (q, n) = c["src"][i], c["tgt"][i]
        Ti, cell, lo, H, W, grid = _zbuffer(q, T, p, d, i == len(c["dists"]) - 1)
        for _ in range(30):
            out[:] = 0
            _normal_equations(p, q, n, grid, T[None], (Ti @ T)[None], cell, int(lo[0]), int(lo[1]), H, W, d, out)
            A = np.triu(out[:36].reshape(6, 6))
            xi = np.linalg.lstsq(A + np.triu(A, 1).T, out[36:], rcond=None)[0]
            M = np.eye(4)
            M[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
            M[:3, 3] = xi[3:]
            T = M @ T
            if np.linalg.norm(xi) < 1e-7:
                break
    return T


def apart(A, B):
    D = np.linalg.inv(A) @ B
    return np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1))), 1e3 * np.linalg.norm(D[:3, 3])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=25)
    args = ap.parse_args()
    calls = capture(args.steps)
    ti.init(arch=ti.cpu, cpu_max_num_threads=1, log_level=ti.WARN)  # after the capture: the renderer inits its own
    backends = {"Open3D point-to-plane (the registration's)": open3d_legacy, "NumPy, SciPy KD-tree": numpy_kdtree,
                "Open3D tensor ICP": open3d_tensor, "projective, NumPy": numpy_projective,
                "projective, Taichi kernel": taichi_projective}
    taichi_projective(calls[0])  # compile outside the timing
    frame, target = (np.median([len(c[k][-1][0]) for c in calls]) for k in ("src", "tgt"))
    print(f"{len(calls)} ICP calls; the frame's finest level a median {frame:.0f} points, P's {target:.0f}")
    print("| back-end | median ms per call | vs Open3D | pose vs Open3D's: median deg / mm | 90th pct mm | worst mm |")
    print("|---|---|---|---|---|---|")
    times = {k: [] for k in backends}
    poses = {k: [] for k in backends}
    for c in calls:  # interleaved, so that the machine's load falls on every back-end alike
        for k, f in backends.items():
            t0 = time.perf_counter()
            poses[k].append(f(c))
            times[k].append(time.perf_counter() - t0)
    base = np.median(times[next(iter(backends))])
    ref = poses[next(iter(backends))]
    for k in backends:
        e = np.array([apart(a, b) for a, b in zip(ref, poses[k])])
        print(f"| {k} | {1e3 * np.median(times[k]):.1f} | {np.median(times[k]) / base:.2f}x | "
              f"{np.median(e[:, 0]):.4f} / {np.median(e[:, 1]):.3f} | {np.percentile(e[:, 1], 90):.2f} | "
              f"{e[:, 1].max():.1f} |")


if __name__ == "__main__":
    main()
