"""How an object's kept mesh (cleaned vertices, faces and the part label of each face) is packed into
the one `objects.mesh` value, losslessly.

The value is a 14-byte header then one xz (LZMA2) stream of the three arrays, each stored in the way
that compresses best without losing a bit:

- vertices: float32 when every coordinate is exactly a float32 (a mesh read from a PLY or STL file
  always is), float64 otherwise; by coordinate (all x, then all y, then all z), split into byte planes.
- faces: the change of each of the three vertex columns from one face to the next (neighbouring faces
  share vertices), zigzag coded in the smallest unsigned integer that holds them, in byte planes.
- labels: int8 when every label fits (fewer than 128 parts), int16 otherwise, in byte planes.

Decoding gives back float64 vertices, int64 faces and int64 labels equal (np.array_equal, bit for bit for
the vertices) to what was packed. Any of the three may be absent (a header code of 0): objects stored
before their mesh was kept have no value at all, and a value keeps exactly what the columns it replaced
(migration 0006) held.
"""

from __future__ import annotations

import lzma
import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"gm"
VERSION = 1
# magic, version, vertex itemsize (0 absent, 4, 8), face delta itemsize (0 absent, 1, 2, 4, 8),
# label itemsize (0 absent, 1, 2), number of vertices, number of faces (also of labels).
_HEADER = struct.Struct("<2sBBBBII")
_UINTS: dict[int, type[np.unsignedinteger]] = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}
# lc = lp = pb = 0: byte planes of numbers have no text-like context. An xz stream names its filters, so
# values packed with other settings (lc = 3, lp = 0, pb = 2 before) decode the same.
_FILTERS = [{"id": lzma.FILTER_LZMA2, "preset": 6 | lzma.PRESET_EXTREME, "lc": 0, "lp": 0, "pb": 0}]


@dataclass(frozen=True)
class StoredMesh:
    """vertices : (v, 3) float64 or None; faces : (f, 3) int64 or None; labels : (f,) int64 or None."""

    vertices: np.ndarray | None
    faces: np.ndarray | None
    labels: np.ndarray | None


def pack_mesh(vertices: np.ndarray | None, faces: np.ndarray | None, labels: np.ndarray | None) -> bytes:
    """The objects.mesh value of (v, 3) float vertices, (f, 3) int faces and (f,) int part labels."""
    vertex_planes, vertex_code = _pack_vertices(vertices)
    face_planes, face_code = _pack_faces(faces)
    label_planes, label_code = _pack_labels(labels)
    n_vertices = 0 if vertices is None else len(vertices)
    n_faces = len(faces) if faces is not None else (0 if labels is None else len(labels))
    if faces is not None and labels is not None and len(labels) != len(faces):
        raise ValueError(f"{len(labels)} labels for {len(faces)} faces; give one label per face")
    header = _HEADER.pack(MAGIC, VERSION, vertex_code, face_code, label_code, n_vertices, n_faces)
    body = vertex_planes + face_planes + label_planes
    return header + lzma.compress(body, format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC32, filters=_FILTERS)


def unpack_mesh(value: bytes) -> StoredMesh:
    """The arrays of an objects.mesh value (pack_mesh), equal to those packed."""
    if len(value) < _HEADER.size or value[:2] != MAGIC:
        raise ValueError(f"not a packed mesh (it starts {value[:2]!r}, not {MAGIC!r})")
    magic, version, vertex_code, face_code, label_code, n_vertices, n_faces = _HEADER.unpack_from(value)
    if version != VERSION:
        raise ValueError(f"a packed mesh of format version {version}; this gtp reads version {VERSION}")
    body = lzma.decompress(value[_HEADER.size :], format=lzma.FORMAT_XZ)
    sizes = (vertex_code * 3 * n_vertices, face_code * 3 * n_faces, label_code * n_faces)
    if len(body) != sum(sizes):
        raise ValueError(f"a packed mesh of {len(body)} bytes where its header says {sum(sizes)}")
    v_end, f_end = sizes[0], sizes[0] + sizes[1]
    return StoredMesh(
        vertices=_unpack_vertices(body[:v_end], vertex_code, n_vertices),
        faces=_unpack_faces(body[v_end:f_end], face_code, n_faces),
        labels=_unpack_labels(body[f_end:], label_code),
    )


def _planes(array: np.ndarray) -> bytes:
    """The array's bytes, first byte of every element, then every second byte, and so on."""
    flat = np.ascontiguousarray(array).reshape(-1)
    return flat.view(np.uint8).reshape(len(flat), flat.dtype.itemsize).T.tobytes()


def _from_planes(data: bytes, dtype: type | np.dtype) -> np.ndarray:
    itemsize = np.dtype(dtype).itemsize
    planes = np.frombuffer(data, dtype=np.uint8).reshape(itemsize, -1)
    return np.ascontiguousarray(planes.T).view(np.dtype(dtype).newbyteorder("<")).reshape(-1)


def _pack_vertices(vertices: np.ndarray | None) -> tuple[bytes, int]:
    if vertices is None:
        return b"", 0
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    as_float32 = v.astype("<f4")
    exact = as_float32.astype(np.float64)
    # Bit for bit (array_equal would take -0.0 for 0.0 and never take NaN): float32 only when lossless.
    lossless = np.array_equal(exact.view(np.int64), v.view(np.int64))
    kept = as_float32 if lossless else v.astype("<f8")
    return _planes(kept.T), kept.dtype.itemsize


def _unpack_vertices(data: bytes, code: int, n: int) -> np.ndarray | None:
    if code == 0:
        return None
    dtype = np.float32 if code == 4 else np.float64
    return np.ascontiguousarray(_from_planes(data, dtype).reshape(3, n).T, dtype=np.float64)


def _pack_faces(faces: np.ndarray | None) -> tuple[bytes, int]:
    if faces is None:
        return b"", 0
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    deltas = np.diff(f, axis=0, prepend=np.zeros((1, 3), dtype=np.int64)).T.reshape(-1)
    zigzag = ((deltas << 1) ^ (deltas >> 63)).view(np.uint64)
    top = int(zigzag.max()) if len(zigzag) else 0
    itemsize = next(size for size in _UINTS if top < 1 << (8 * size))
    return _planes(zigzag.astype(_UINTS[itemsize])), itemsize


def _unpack_faces(data: bytes, code: int, n: int) -> np.ndarray | None:
    if code == 0:
        return None
    zigzag = _from_planes(data, _UINTS[code]).astype(np.uint64)
    deltas = ((zigzag >> np.uint64(1)) ^ (np.uint64(0) - (zigzag & np.uint64(1)))).view(np.int64)
    return np.ascontiguousarray(np.cumsum(deltas.reshape(3, n), axis=1).T)


def _pack_labels(labels: np.ndarray | None) -> tuple[bytes, int]:
    if labels is None:
        return b"", 0
    values = np.asarray(labels, dtype=np.int64).reshape(-1)
    if len(values) and (values.min() < np.iinfo(np.int16).min or values.max() > np.iinfo(np.int16).max):
        raise ValueError("part labels must fit int16 (-32768..32767)")
    small = len(values) == 0 or (values.min() >= -128 and values.max() <= 127)
    kept = values.astype("<i1" if small else "<i2")
    return _planes(kept), kept.dtype.itemsize


def _unpack_labels(data: bytes, code: int) -> np.ndarray | None:
    if code == 0:
        return None
    return _from_planes(data, np.int8 if code == 1 else np.int16).astype(np.int64)
