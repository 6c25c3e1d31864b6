"""Small mesh files written by the tests themselves (OBJ + MTL + PNG, PLY, GLB)."""

import json
import struct
from pathlib import Path

import cv2
import numpy as np

TOP_RED_BOTTOM_BLUE = np.zeros((64, 64, 3), np.uint8)
TOP_RED_BOTTOM_BLUE[:32] = (255, 0, 0)  # RGB, image rows top first
TOP_RED_BOTTOM_BLUE[32:] = (0, 0, 255)


def box_arrays(size=(0.5, 0.4, 0.3)):
    """A closed box standing on z = 0: vertices [24, 3], triangles [12, 3], per-corner uv [12, 3, 2]."""
    sx, sy, sz = size
    faces = []
    for axis in range(3):
        for sign in (-1, 1):
            a, b = (axis + 1) % 3, (axis + 2) % 3
            if sign < 0:
                a, b = b, a
            quad = []
            for ua, ub in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.zeros(3)
                p[axis] = 1.0 if sign > 0 else 0.0
                p[a], p[b] = ua, ub
                quad.append(p)
            faces.append(np.array(quad))
    v = np.vstack(faces) * [sx, sy, sz] - [sx / 2, sy / 2, 0.0]
    t = np.vstack([[[4 * f, 4 * f + 1, 4 * f + 2], [4 * f, 4 * f + 2, 4 * f + 3]] for f in range(6)])
    uv4 = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    uv = np.vstack([uv4] * 6)
    return v, t, uv


def write_obj(folder: Path, name="box", size=(0.5, 0.4, 0.3)) -> Path:
    v, t, uv = box_arrays(size)
    cv2.imwrite(str(folder / f"{name}.png"), TOP_RED_BOTTOM_BLUE[..., ::-1])
    (folder / f"{name}.mtl").write_text(f"newmtl m0\nKd 1 1 1\nmap_Kd {name}.png\n")
    lines = [f"mtllib {name}.mtl"] + [f"v {a} {b} {c}" for a, b, c in v] + [f"vt {a} {b}" for a, b in uv]
    lines += ["usemtl m0"] + [f"f {i+1}/{i+1} {j+1}/{j+1} {k+1}/{k+1}" for i, j, k in t]
    path = folder / f"{name}.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ply(folder: Path, name="box", size=(0.5, 0.4, 0.3), rgb=(0, 200, 0)) -> Path:
    v, t, _ = box_arrays(size)
    head = ["ply", "format ascii 1.0", f"element vertex {len(v)}", "property float x", "property float y",
            "property float z", "property uchar red", "property uchar green", "property uchar blue",
            f"element face {len(t)}", "property list uchar int vertex_indices", "end_header"]
    body = [f"{a} {b} {c} {rgb[0]} {rgb[1]} {rgb[2]}" for a, b, c in v] + [f"3 {i} {j} {k}" for i, j, k in t]
    path = folder / f"{name}.ply"
    path.write_text("\n".join(head + body) + "\n")
    return path


def write_glb(folder: Path, name="box", size=(0.5, 0.4, 0.3)) -> Path:
    """A binary glTF 2.0 file: y up and UVs with v pointing down the image, as the format says."""
    v, t, uv = box_arrays(size)
    v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1)  # our z-up (x, y, z) is glTF's (x, z, -y)
    uv_gltf = uv.copy()
    uv_gltf[:, 1] = 1.0 - uv_gltf[:, 1]  # same texel as the OBJ's uv
    ok, png = cv2.imencode(".png", TOP_RED_BOTTOM_BLUE[..., ::-1])
    blobs = [v.astype(np.float32).tobytes(), uv_gltf.astype(np.float32).tobytes(), t.astype(np.uint32).tobytes(),
             png.tobytes()]
    views, offset, buf = [], 0, b""
    for b in blobs:
        pad = (-len(buf)) % 4
        buf += b"\0" * pad
        offset = len(buf)
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b)})
        buf += b
    buf += b"\0" * ((-len(buf)) % 4)
    gltf = {
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
        "textures": [{"source": 0}], "images": [{"bufferView": 3, "mimeType": "image/png"}],
        "buffers": [{"byteLength": len(buf)}],
        "bufferViews": views,
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
             "min": v.min(0).tolist(), "max": v.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(v), "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": t.size, "type": "SCALAR"},
        ],
    }
    js = json.dumps(gltf).encode()
    js += b" " * ((-len(js)) % 4)
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(buf))
    out += struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(buf), 0x004E4942) + buf
    path = folder / f"{name}.glb"
    path.write_bytes(out)
    return path
