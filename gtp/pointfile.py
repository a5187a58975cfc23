"""Point clouds and depth images from their files: PLY (vertices), PCD, NPY, XYZ; PNG and NPY depth.

Every reader returns float64 points (and normals when the file has them) or raises CloudError with a
message that says what to change. Depth images become points through pinhole intrinsics and a
camera-to-world transform (camera frame: x right, y down, z forward, as OpenCV and ROS optical frames).
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass

import numpy as np
from numba import njit

CLOUD_FORMATS = ("ply", "pcd", "npy", "xyz")
DEPTH_FORMATS = ("png", "npy")


class CloudError(ValueError):
    """A point file or depth image that cannot be used; the message says what to change."""


class CloudFormatError(CloudError):
    """A point or depth file in a format that is not read at all."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels: focal lengths fx, fy and principal point cx, cy."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        values = np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)
        if not np.all(np.isfinite(values)) or self.fx <= 0 or self.fy <= 0:
            raise CloudError("intrinsics need finite fx, fy > 0 and finite cx, cy (pixels)")


def cloud_format(name: str | None) -> str:
    """The point format of a file name or explicit format ('ply', 'pcd', 'npy', 'xyz')."""
    fmt = (name or "").rsplit(".", 1)[-1].lower().strip()
    if fmt not in CLOUD_FORMATS:
        raise CloudFormatError(f"point files are read as .ply, .pcd, .npy or .xyz, not {name!r}")
    return fmt


def depth_format(name: str | None) -> str:
    """The depth image format of a file name or explicit format ('png' or 'npy')."""
    fmt = (name or "").rsplit(".", 1)[-1].lower().strip()
    if fmt not in DEPTH_FORMATS:
        raise CloudFormatError(
            f"depth images are read as .png (16-bit millimetres) or .npy (float metres), not {name!r}"
        )
    return fmt


def read_cloud(data: bytes, fmt: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(n, 3) float points and (n, 3) normals or None, from the bytes of a point file."""
    readers = {"ply": _read_ply, "pcd": _read_pcd, "npy": _read_npy_cloud, "xyz": _read_xyz}
    if fmt not in readers:
        raise CloudFormatError(f"point files are read as .ply, .pcd, .npy or .xyz, not {fmt!r}")
    try:
        points, normals = readers[fmt](data)
    except CloudError:
        raise
    except (ValueError, IndexError, KeyError, struct.error, UnicodeDecodeError, EOFError) as error:
        raise CloudError(f"the {fmt.upper()} file could not be read: {error}") from error
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    return points, normals


# ---- PLY --------------------------------------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _read_ply(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise CloudError("not a PLY file: it must start with 'ply' and have an 'end_header' line")
    header = data[:end].decode("ascii").splitlines()
    body_start = data.index(b"\n", end) + 1
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in header[1:]:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append((words[-1], "list"))
            else:
                elements[-1][2].append((words[2], words[1]))
    if not elements or elements[0][0] != "vertex":
        raise CloudError("the PLY file must start with its vertex element")
    _, count, props = elements[0]
    names = [name for name, _ in props]
    if not {"x", "y", "z"} <= set(names):
        raise CloudError("the PLY vertices need x, y and z properties")
    if any(kind == "list" for _, kind in props):
        raise CloudError("the PLY vertex element has a list property; send x y z (and nx ny nz) only")
    if fmt == "ascii":
        text = data[body_start:].decode("ascii").split("\n")
        rows = [r for r in text if r.strip()][:count]
        table = np.loadtxt(io.StringIO("\n".join(rows)), ndmin=2) if rows else np.zeros((0, len(names)))
        if table.shape != (count, len(names)):
            raise CloudError(f"the PLY file declares {count} vertices but holds {len(table)}")
        column = {name: table[:, i] for i, name in enumerate(names)}
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, order + _PLY_TYPES[kind]) for name, kind in props])
        if len(data) - body_start < count * dtype.itemsize:
            raise CloudError(f"the PLY file declares {count} vertices but is too short for them")
        table_rec = np.frombuffer(data, dtype=dtype, count=count, offset=body_start)
        column = {name: table_rec[name].astype(np.float64) for name in names}
    else:
        raise CloudError(f"unknown PLY format {fmt!r}: use ascii or binary_little_endian")
    points = np.column_stack((column["x"], column["y"], column["z"]))
    normals = None
    if {"nx", "ny", "nz"} <= set(names):
        normals = np.column_stack((column["nx"], column["ny"], column["nz"]))
    return points, normals


# ---- PCD --------------------------------------------------------------------------------------------
def _read_pcd(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    fields: dict[str, list[str]] = {}
    offset = 0
    while True:
        newline = data.find(b"\n", offset)
        if newline < 0:
            raise CloudError("not a PCD file: its header has no DATA line")
        line = data[offset:newline].decode("ascii").strip()
        offset = newline + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        fields[key.upper()] = values
        if key.upper() == "DATA":
            break
    names = fields.get("FIELDS", [])
    sizes = [int(s) for s in fields.get("SIZE", [])]
    types = fields.get("TYPE", [])
    counts = [int(c) for c in fields.get("COUNT", ["1"] * len(names))]
    if not {"x", "y", "z"} <= set(names) or not (len(names) == len(sizes) == len(types) == len(counts)):
        raise CloudError("the PCD header needs FIELDS with x y z and matching SIZE, TYPE and COUNT")
    n = int(fields.get("POINTS", [0])[0]) if "POINTS" in fields else 0
    if "POINTS" not in fields:
        width = fields.get("WIDTH", ["0"])
        height = fields.get("HEIGHT", ["1"])
        n = int(width[0]) * int(height[0])
    mode = fields["DATA"][0].lower()
    kinds = {"F": "f", "I": "i", "U": "u"}
    if mode == "ascii":
        text = data[offset:].decode("ascii")
        table = np.loadtxt(io.StringIO(text), ndmin=2) if text.strip() else np.zeros((0, sum(counts)))
        table = table[:n]
        starts = np.cumsum([0, *counts])
        column = {name: table[:, starts[i]] for i, name in enumerate(names)}
    elif mode == "binary":
        dtype = np.dtype(
            [
                (name, f"<{kinds[t]}{s}", (c,)) if c > 1 else (name, f"<{kinds[t]}{s}")
                for name, s, t, c in zip(names, sizes, types, counts, strict=True)
            ]
        )
        if len(data) - offset < n * dtype.itemsize:
            raise CloudError(f"the PCD file declares {n} points but is too short for them")
        rec = np.frombuffer(data, dtype=dtype, count=n, offset=offset)
        column = {name: np.asarray(rec[name], dtype=np.float64).reshape(n, -1)[:, 0] for name in names}
    else:
        raise CloudError(f"PCD DATA {mode} is not read: save the cloud as ascii or binary")
    points = np.column_stack((column["x"], column["y"], column["z"]))
    normals = None
    if {"normal_x", "normal_y", "normal_z"} <= set(names):
        normals = np.column_stack((column["normal_x"], column["normal_y"], column["normal_z"]))
    return points, normals


# ---- NPY and XYZ ------------------------------------------------------------------------------------
def _load_npy(data: bytes) -> np.ndarray:
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError) as error:
        raise CloudError(f"not a .npy array: {error}") from error
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        raise CloudError("the .npy file must hold a numeric array")
    return array


def _read_npy_cloud(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    array = _load_npy(data)
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise CloudError(f"a .npy cloud must have shape (N, 3) or (N, 6) with normals, not {array.shape}")
    array = array.astype(np.float64)
    return array[:, :3], (array[:, 3:6] if array.shape[1] == 6 else None)


def _read_xyz(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    text = data.decode("ascii").replace(",", " ")
    rows = [r for r in text.splitlines() if r.strip() and not r.lstrip().startswith("#")]
    if not rows:
        return np.zeros((0, 3)), None
    table = np.loadtxt(io.StringIO("\n".join(rows)), ndmin=2)
    if table.shape[1] not in (3, 6):
        raise CloudError(
            f"an .xyz file must have 3 columns (x y z) or 6 (with normals), not {table.shape[1]}"
        )
    return table[:, :3], (table[:, 3:6] if table.shape[1] == 6 else None)


# ---- depth images -----------------------------------------------------------------------------------
def read_depth(data: bytes, fmt: str) -> np.ndarray:
    """(h, w) float depth in metres (0 where the camera has no reading) from a .png or .npy image."""
    try:
        return _read_depth(data, fmt)
    except CloudError:
        raise
    except (ValueError, IndexError, KeyError, struct.error, EOFError, OverflowError) as error:
        raise CloudError(f"the {fmt.upper()} depth image could not be read: {error}") from error


# The most pixels a depth image may have (a 4K sensor has 8.3 million).
MAX_PIXELS = 20_000_000


def _read_depth(data: bytes, fmt: str) -> np.ndarray:
    if fmt == "png":
        raw = read_png16(data)
        return raw.astype(np.float64) / 1000.0
    if fmt == "npy":
        array = _load_npy(data)
        if array.ndim == 3 and array.shape[2] == 1:
            array = array[:, :, 0]
        if array.ndim != 2:
            raise CloudError(f"a .npy depth image must have shape (H, W), not {array.shape}")
        if array.size > MAX_PIXELS:
            raise CloudError(f"the depth image has {array.size} pixels, over the limit of {MAX_PIXELS}")
        depth = array.astype(np.float64)
        if np.isinf(depth).any():
            raise CloudError("the depth image holds Inf values: use 0 or NaN where there is no reading")
        return np.nan_to_num(depth, nan=0.0)
    raise CloudFormatError(f"depth images are read as .png or .npy, not {fmt!r}")


def depth_to_points(
    depth: np.ndarray, intrinsics: Intrinsics, extrinsics: np.ndarray | None = None
) -> np.ndarray:
    """(n, 3) float world points of the pixels of an (h, w) depth image (metres) that hold a reading.

    extrinsics : (4, 4) camera-to-world transform (default identity: points in the camera frame)
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise CloudError(f"a depth image must be two-dimensional, not {depth.shape}")
    if (depth < 0).any():
        raise CloudError("the depth image holds negative depths")
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    camera = np.column_stack((x, y, z))
    pose = check_transform(extrinsics)
    return camera @ pose[:3, :3].T + pose[:3, 3]


def check_transform(extrinsics: np.ndarray | None) -> np.ndarray:
    """The (4, 4) rigid camera-to-world transform (identity for None), or CloudError."""
    if extrinsics is None:
        return np.eye(4)
    pose = np.asarray(extrinsics, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise CloudError("extrinsics must be a finite 4x4 camera-to-world matrix")
    rotation = pose[:3, :3]
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-4 or np.linalg.det(rotation) <= 0:
        raise CloudError("the extrinsics' 3x3 block must be a rotation (orthonormal, det +1)")
    if np.abs(pose[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise CloudError("the extrinsics' last row must be 0 0 0 1")
    return pose


# ---- 16-bit greyscale PNG ---------------------------------------------------------------------------
@njit(cache=True)
def _unfilter(raw, height, stride, bpp):  # pragma: no cover - compiled
    out = np.zeros((height, stride), dtype=np.uint8)
    pos = 0
    for r in range(height):
        kind = raw[pos]
        pos += 1
        for i in range(stride):
            x = np.int32(raw[pos + i])
            a = np.int32(out[r, i - bpp]) if i >= bpp else 0
            b = np.int32(out[r - 1, i]) if r > 0 else 0
            c = np.int32(out[r - 1, i - bpp]) if (r > 0 and i >= bpp) else 0
            if kind == 1:
                x += a
            elif kind == 2:
                x += b
            elif kind == 3:
                x += (a + b) // 2
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                x += a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
            out[r, i] = x & 0xFF
        pos += stride
    return out


def read_png16(data: bytes) -> np.ndarray:
    """(h, w) uint16 pixels of a 16-bit greyscale, non-interlaced PNG (a depth camera's millimetres)."""
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise CloudError("not a PNG file")
    pos, idat, header = 8, [], None
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        chunk = data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", chunk)
        elif kind == b"IDAT":
            idat.append(chunk)
        elif kind == b"IEND":
            break
    if header is None:
        raise CloudError("the PNG file has no IHDR chunk")
    width, height, bit_depth, colour, _, _, interlace = header
    if bit_depth != 16 or colour != 0 or interlace != 0:
        raise CloudError(
            "a depth PNG must be 16-bit greyscale, non-interlaced, in millimetres "
            f"(this one has bit depth {bit_depth}, colour type {colour})"
        )
    if width * height > MAX_PIXELS or width == 0 or height == 0:
        raise CloudError(f"the PNG is {width} x {height} pixels: a depth image has 1 to {MAX_PIXELS} pixels")
    stride = 2 * width
    try:
        # at most the image's own size is inflated (a small file cannot unpack into a huge one)
        raw = np.frombuffer(zlib.decompressobj().decompress(b"".join(idat), height * (stride + 1)), np.uint8)
    except zlib.error as error:
        raise CloudError(f"the PNG image data could not be decompressed: {error}") from error
    if len(raw) < height * (stride + 1):
        raise CloudError("the PNG image data is shorter than its size says")
    rows = _unfilter(raw, height, stride, 2)
    return rows.view(">u2").reshape(height, width).astype(np.uint16)


def write_png16(image: np.ndarray) -> bytes:
    """The bytes of a 16-bit greyscale PNG of an (h, w) uint16 image (rows unfiltered)."""
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError("a depth PNG is one channel: (h, w)")
    height, width = image.shape
    rows = image.astype(">u2").view(np.uint8).reshape(height, 2 * width)
    raw = np.concatenate((np.zeros((height, 1), dtype=np.uint8), rows), axis=1).tobytes()

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def warm_up() -> None:
    """Compile (or load from the cache) the PNG row filters."""
    read_png16(write_png16(np.zeros((2, 2), dtype=np.uint16)))


def write_ply_points(points: np.ndarray, normals: np.ndarray | None = None) -> bytes:
    """The bytes of a binary little-endian PLY with vertices only (x y z, and nx ny nz when given)."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    names = ["x", "y", "z"]
    columns = [points]
    if normals is not None:
        names += ["nx", "ny", "nz"]
        columns.append(np.asarray(normals, dtype=np.float32).reshape(-1, 3))
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {len(points)}\n"
    header += "".join(f"property float {name}\n" for name in names) + "end_header\n"
    return (
        header.encode("ascii") + np.ascontiguousarray(np.concatenate(columns, axis=1), dtype="<f4").tobytes()
    )
