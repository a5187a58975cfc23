"""How an object's kept mesh (cleaned vertices, faces and the part label of each face) is packed into
the one `objects.mesh` value, losslessly.

The value is a 14-byte header then one xz (LZMA2) stream of the three arrays, each stored in the way
that compresses best without losing a bit:

- vertices: float32 when every coordinate is exactly a float32 (a mesh read from a PLY or STL file
  always is), float64 otherwise; by coordinate (all x, then all y, then all z), split into byte planes.
- faces: the change of each of the three vertex columns from one face to the next (neighbouring faces
  share vertices), zigzag coded in the smallest unsigned integer that holds them, in byte planes.
- labels: int8 when every label fits (fewer than 128 parts), int16 otherwise, in byte planes.

Version 2, written when one of its codings applies, codes a mesh in storage form (gtp.meshorder) in
about half the bytes:

- faces: when the breadth-first walk of the faces gives them back unchanged (a mesh in storage form),
  the walk's symbols, offsets and seed codes in place of the deltas;
- vertices: when every coordinate is an integer multiple of one power of two 2^e (the storage grid) with
  multiples under 2^31, those integers minus their parallelogram prediction along the walk (the
  previous vertex where there is no walk), zigzag coded.

A version 2 body is a run of sections, one per array: its itemsize (1 byte), its element count
(4 bytes), its byte planes.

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

from gtp import meshorder

MAGIC = b"gm"
VERSION = 1
GRID_VERSION = 2
# magic, version, vertex itemsize (0 absent, 4, 8), face delta itemsize (0 absent, 1, 2, 4, 8),
# label itemsize (0 absent, 1, 2), number of vertices, number of faces (also of labels).
_HEADER = struct.Struct("<2sBBBBII")
# Version 2: magic, version, vertex kind (0 absent, 4 or 8 float planes, 3 grid), face kind (0 absent,
# 1 deltas, 2 walk), label itemsize, the grid's exponent e, number of vertices, number of faces.
_HEADER_2 = struct.Struct("<2sBBBBhII")
_SECTION = struct.Struct("<BI")
_GRID = 3
_DELTAS, _WALK = 1, 2
# Grid multiples of 2^this or more are not coded as integers (an unrounded float32 scan's are ~2^38).
_GRID_LIMIT_BITS = 31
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
    grid = _grid_of(vertices)
    walk = _walk_of(faces, n_vertices)
    if grid is not None or walk is not None:
        return _pack_2(grid, walk, faces, labels, (vertex_planes, vertex_code), n_vertices, n_faces)
    header = _HEADER.pack(MAGIC, VERSION, vertex_code, face_code, label_code, n_vertices, n_faces)
    return header + _xz(vertex_planes + face_planes + label_planes)


def unpack_mesh(value: bytes) -> StoredMesh:
    """The arrays of an objects.mesh value (pack_mesh), equal to those packed."""
    if len(value) < _HEADER.size or value[:2] != MAGIC:
        raise ValueError(f"not a packed mesh (it starts {value[:2]!r}, not {MAGIC!r})")
    if value[2] == GRID_VERSION:
        return _unpack_2(value)
    magic, version, vertex_code, face_code, label_code, n_vertices, n_faces = _HEADER.unpack_from(value)
    if version != VERSION:
        raise ValueError(
            f"a packed mesh of format version {version}; this gtp reads versions {VERSION} and {GRID_VERSION}"
        )
    body = _unxz(value[_HEADER.size :])
    sizes = (vertex_code * 3 * n_vertices, face_code * 3 * n_faces, label_code * n_faces)
    if len(body) != sum(sizes):
        raise ValueError(f"a packed mesh of {len(body)} bytes where its header says {sum(sizes)}")
    v_end, f_end = sizes[0], sizes[0] + sizes[1]
    return StoredMesh(
        vertices=_unpack_vertices(body[:v_end], vertex_code, n_vertices),
        faces=_unpack_faces(body[v_end:f_end], face_code, n_faces),
        labels=_unpack_labels(body[f_end:], label_code),
    )


def _xz(body: bytes) -> bytes:
    return lzma.compress(body, format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC32, filters=_FILTERS)


def _unxz(data: bytes) -> bytes:
    try:
        return lzma.decompress(data, format=lzma.FORMAT_XZ)
    except lzma.LZMAError as error:
        raise ValueError(f"a packed mesh whose compressed body is damaged ({error})") from error


def _pack_2(
    grid: tuple[np.ndarray, int] | None,
    walk: meshorder.Traversal | None,
    faces: np.ndarray | None,
    labels: np.ndarray | None,
    floats: tuple[bytes, int],
    n_vertices: int,
    n_faces: int,
) -> bytes:
    """A version 2 value: the walk's codes or the face deltas, the grid's residuals or the float planes."""
    sections = []
    plan = -np.ones((n_vertices, 3), dtype=np.int64) if walk is None else walk.plan
    if grid is not None:
        multiples, exponent = grid
        residuals = meshorder.residuals(multiples, plan)
        vertex_kind = _GRID
        sections.append(_uint_section(_zigzag(residuals.T.reshape(-1))))
    else:
        exponent, (planes, vertex_kind) = 0, floats
        sections.append(_SECTION.pack(vertex_kind, 3 * n_vertices if vertex_kind else 0) + planes)
    if walk is not None:
        face_kind = _WALK
        sections += [
            _uint_section(walk.symbols.astype(np.uint64)),
            _uint_section(_zigzag(walk.offsets)),
            _uint_section(walk.seeds.astype(np.uint64)),
        ]
    elif faces is not None:
        face_kind = _DELTAS
        sections.append(_uint_section(_face_zigzag(np.asarray(faces, dtype=np.int64).reshape(-1, 3))))
    else:
        face_kind = 0
    label_planes, label_code = _pack_labels(labels)
    sections.append(_SECTION.pack(label_code, n_faces if label_code else 0) + label_planes)
    header = _HEADER_2.pack(
        MAGIC, GRID_VERSION, vertex_kind, face_kind, label_code, exponent, n_vertices, n_faces
    )
    return header + _xz(b"".join(sections))


def _unpack_2(value: bytes) -> StoredMesh:
    if len(value) < _HEADER_2.size:
        raise ValueError("a packed mesh shorter than its header")
    _, _, vertex_kind, face_kind, label_code, exponent, n_vertices, n_faces = _HEADER_2.unpack_from(value)
    body = _unxz(value[_HEADER_2.size :])
    sections = _sections(body)
    vertex_section = sections.pop(0)
    faces, plan = None, -np.ones((n_vertices, 3), dtype=np.int64)
    if face_kind == _WALK:
        symbols, offsets, seeds = (_uints(sections.pop(0)) for _ in range(3))
        faces, plan = meshorder.rebuild(symbols, _unzigzag(offsets), seeds, n_faces, n_vertices)
    elif face_kind == _DELTAS:
        faces = _faces_of_zigzag(_uints(sections.pop(0)), n_faces)
    vertices: np.ndarray | None = None
    if vertex_kind == _GRID:
        multiples = meshorder.predicted(_unzigzag(_uints(vertex_section)).reshape(3, n_vertices).T, plan)
        vertices = np.ldexp(multiples.astype(np.float64), exponent)
    elif vertex_kind:
        vertices = _unpack_vertices(vertex_section[1], vertex_kind, n_vertices)
    labels = _unpack_labels(sections.pop(0)[1], label_code) if sections else None
    if sections or (labels is not None and len(labels) != n_faces):
        raise ValueError("a packed mesh whose sections do not match its header")
    return StoredMesh(vertices=vertices, faces=faces, labels=labels)


def _uint_planes(values: np.ndarray) -> tuple[bytes, int]:
    """The byte planes of unsigned values in the smallest of _UINTS that holds them, and its itemsize."""
    top = int(values.max()) if len(values) else 0
    itemsize = next(size for size in _UINTS if top < 1 << (8 * size))
    return _planes(values.astype(_UINTS[itemsize])), itemsize


def _uint_section(values: np.ndarray) -> bytes:
    planes, itemsize = _uint_planes(values)
    return _SECTION.pack(itemsize, len(values)) + planes


def _sections(body: bytes) -> list[tuple[int, bytes]]:
    """The (itemsize, byte planes) of each section of a version 2 body, in order."""
    out, at = [], 0
    while at < len(body):
        itemsize, count = _SECTION.unpack_from(body, at)
        at += _SECTION.size
        end = at + itemsize * count
        if end > len(body) or itemsize not in (0, *_UINTS):
            raise ValueError("a packed mesh whose sections do not fit its length")
        out.append((itemsize, body[at:end]))
        at = end
    return out


def _uints(section: tuple[int, bytes]) -> np.ndarray:
    itemsize, data = section
    return _from_planes(data, _UINTS[itemsize]) if itemsize else np.zeros(0, dtype=np.uint64)


def _zigzag(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, dtype=np.int64)
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def _unzigzag(values: np.ndarray) -> np.ndarray:
    z = np.asarray(values).astype(np.uint64)
    return ((z >> np.uint64(1)) ^ (np.uint64(0) - (z & np.uint64(1)))).view(np.int64)


def _grid_of(vertices: np.ndarray | None) -> tuple[np.ndarray, int] | None:
    """(multiples (v, 3) int64, e) when every coordinate is exactly multiple * 2^e, |multiple| < 2^31."""
    if vertices is None or len(vertices) == 0:
        return None
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        return None
    nonzero = v[v != 0.0]
    exponent = 0
    if len(nonzero):
        mantissas, exponents = np.frexp(nonzero)
        whole = np.abs(np.ldexp(mantissas, 53).astype(np.int64))
        trailing = np.log2((whole & -whole).astype(np.float64)).astype(np.int64)
        exponent = int(np.min(exponents.astype(np.int64) - 53 + trailing))
    # |v| < 2^frexp-exponent, so multiples stay under the limit when this holds (no overflow either).
    top = int(np.max(np.frexp(np.abs(v))[1]))
    if not -32768 <= exponent <= 32767 or top - exponent > _GRID_LIMIT_BITS:
        return None
    scaled = np.ldexp(v, -exponent)
    multiples = scaled.astype(np.int64)
    # Bit for bit (a -0.0 would come back as 0.0).
    if not np.array_equal(np.ldexp(multiples.astype(np.float64), exponent).view(np.int64), v.view(np.int64)):
        return None
    return multiples, exponent


def _walk_of(faces: np.ndarray | None, n_vertices: int) -> meshorder.Traversal | None:
    """The faces' walk when it gives them back unchanged (the mesh is in storage form)."""
    if faces is None or len(faces) == 0 or n_vertices == 0:
        return None
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if f.min() < 0 or f.max() >= n_vertices:
        return None
    walk = meshorder.traverse(f, n_vertices)
    return walk if walk.is_identity(f, n_vertices) else None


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
    return _uint_planes(_face_zigzag(np.asarray(faces, dtype=np.int64).reshape(-1, 3)))


def _unpack_faces(data: bytes, code: int, n: int) -> np.ndarray | None:
    if code == 0:
        return None
    return _faces_of_zigzag(_from_planes(data, _UINTS[code]), n)


def _face_zigzag(f: np.ndarray) -> np.ndarray:
    """The change of each vertex column from one face to the next, zigzag coded, column after column."""
    return _zigzag(np.diff(f, axis=0, prepend=np.zeros((1, 3), dtype=np.int64)).T.reshape(-1))


def _faces_of_zigzag(zigzag: np.ndarray, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.cumsum(_unzigzag(zigzag).reshape(3, n), axis=1).T)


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
