"""Gaussian sets as PLY files in the standard 3DGS layout, so common splat viewers open them.

Vertex properties: x y z, nx ny nz (zeros), f_dc_0..2, opacity, scale_0..2, rot_0..3, all
float32, binary little-endian. 3DGS stores colour as the degree-0 spherical-harmonic
coefficient: rgb = 0.5 + C0 * f_dc with C0 = 0.28209479177387814; ``opacity`` is the logit
and ``scale_*`` are log-scales, as in ours. An isotropic set is written with its one scale
repeated; reading gives three scales unless ``isotropic=True`` is asked for (and they agree).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .types import Gaussians

SH_C0 = 0.28209479177387814
FIELDS = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
          "rot_0", "rot_1", "rot_2", "rot_3"]


def save_ply(path: str | Path, g: Gaussians) -> None:
    """Write ``g`` to ``path`` (binary little-endian PLY, 3DGS property names)."""
    n = len(g)
    scales = np.repeat(g.log_scales, 3, axis=1) if g.isotropic else g.log_scales
    data = np.concatenate([g.means, np.zeros((n, 3), np.float32), (g.rgb - 0.5) / SH_C0, g.opacity_logits[:, None],
                           scales, g.quats], axis=1).astype("<f4")
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property float {f}" for f in FIELDS] + ["end_header"]
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(data.tobytes())


def load_ply(path: str | Path, isotropic: bool = False) -> Gaussians:
    """Read a 3DGS PLY (binary little-endian, float properties; extra properties such as
    higher-order f_rest_* are ignored). ValueError naming the file if it is not one."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"Gaussian PLY not found: {path}")
    with open(path, "rb") as fh:
        blob = fh.read()
    end = blob.find(b"end_header\n")
    if not blob.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    lines = blob[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError(f"{path}: only binary little-endian PLY is supported")
    n, props = None, []
    for line in lines:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            n = int(parts[2])
        elif parts[:1] == ["element"] and n is not None and parts[1] != "vertex":
            raise ValueError(f"{path}: unexpected element {parts[1]!r} after the vertices")
        elif parts[:1] == ["property"]:
            if parts[1] != "float":
                raise ValueError(f"{path}: property {parts[-1]} is {parts[1]}, expected float")
            props.append(parts[2])
    missing = [f for f in FIELDS if f not in props and not f.startswith("n")]
    if n is None or missing:
        raise ValueError(f"{path}: not a 3DGS Gaussian PLY (missing {missing or 'vertex element'})")
    body = np.frombuffer(blob, dtype="<f4", count=n * len(props), offset=end + len(b"end_header\n"))
    if body.size != n * len(props):
        raise ValueError(f"{path}: truncated ({body.size} of {n * len(props)} values)")
    table = body.reshape(n, len(props))
    col = {p: table[:, i] for i, p in enumerate(props)}
    stack = lambda names: np.stack([col[f] for f in names], 1)  # noqa: E731
    scales = stack(["scale_0", "scale_1", "scale_2"])
    if isotropic:
        if not np.allclose(scales, scales[:, :1]):
            raise ValueError(f"{path}: scales differ per axis; cannot read as isotropic")
        scales = scales[:, :1]
    return Gaussians(means=stack(["x", "y", "z"]), quats=stack(["rot_0", "rot_1", "rot_2", "rot_3"]),
                     log_scales=scales, opacity_logits=col["opacity"].copy(),
                     rgb=0.5 + SH_C0 * stack(["f_dc_0", "f_dc_1", "f_dc_2"]))
