"""Reading uploaded mesh bytes into one clean triangle mesh, refusing what cannot be used.

Pure: numpy and trimesh only. Every refusal is a `MeshError` whose message says what to change.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, replace

import numpy as np
import trimesh

from gtp import meshorder, tol

SUPPORTED_FORMATS = ("stl", "obj", "ply", "off", "glb")

# Magic numbers of compressed and archive payloads: refused outright, never unpacked, because a few
# hundred compressed bytes can expand to gigabytes.
_COMPRESSED_MAGIC = (
    (b"PK\x03\x04", "zip"),
    (b"PK\x05\x06", "zip"),
    (b"\x1f\x8b", "gzip"),
    (b"BZh", "bzip2"),
    (b"\xfd7zXZ\x00", "xz"),
    (b"7z\xbc\xaf\x27\x1c", "7z"),
    (b"\x28\xb5\x2f\xfd", "zstd"),
    (b"Rar!\x1a\x07", "rar"),
)
# A mesh whose vertices span less than this fraction of their largest extent in some direction is flat.
FLAT_RATIO = 1e-7
# Faces with an area below this fraction of the squared bounding diagonal count as degenerate.
DEGENERATE_AREA = 1e-14
# Bounding diagonals (metres) outside this range are almost surely in the wrong unit: warned, not refused.
LARGEST_PLAUSIBLE = 10.0
SMALLEST_PLAUSIBLE = 1e-3


class MeshError(ValueError):
    """The uploaded bytes cannot be used as a mesh; the message says what to change."""


class UnsupportedFormat(MeshError):
    """The format is not one gtp reads."""


@dataclass(frozen=True)
class LoadedMesh:
    """A cleaned mesh ready for segmentation and planning.

    mesh          : one triangle mesh, no visuals, merged vertices, no degenerate or duplicate faces,
                    winding made consistent and normals outward where the surface allows
    watertight    : True when the surface is closed (every edge shared by exactly two faces)
    format        : the format it was read as, one of SUPPORTED_FORMATS
    input_faces   : (f,) int for each face of `mesh`, its index among the uploaded faces (every body of
                    a scene in order, instances flattened); cleaning drops faces, never reorders them
                    (`for_storage` does)
    n_input_faces : how many faces were uploaded
    warnings      : sentences about a usable but suspicious mesh (a unit that is probably not metres)
    """

    mesh: trimesh.Trimesh
    watertight: bool
    format: str
    input_faces: np.ndarray
    n_input_faces: int
    warnings: tuple[str, ...] = ()

    def input_labels(self, labels: np.ndarray, dropped: int = -1) -> np.ndarray:
        """(n_input_faces,) int per-face values of the cleaned mesh carried back to the uploaded faces.

        labels  : (f,) int one value per face of `mesh` (e.g. part labels)
        dropped : the value given to uploaded faces that cleaning dropped (degenerate or duplicate)
        """
        out = np.full(self.n_input_faces, dropped, dtype=np.int64)
        out[self.input_faces] = np.asarray(labels, dtype=np.int64)
        return out


def normalise_format(file_type: str | None) -> str:
    """The canonical format name for an extension or format field ('.STL' -> 'stl').

    Raises UnsupportedFormat for anything outside SUPPORTED_FORMATS.
    """
    name = (file_type or "").strip().lower().lstrip(".")
    if name not in SUPPORTED_FORMATS:
        shown = repr(file_type) if file_type else "no format"
        raise UnsupportedFormat(
            f"{shown} is not a supported mesh format; send one of "
            f"{', '.join('.' + f for f in SUPPORTED_FORMATS)} (by file extension or the 'format' field)"
        )
    return name


def load_mesh(data: bytes, file_type: str, *, max_faces: int) -> LoadedMesh:
    """The cleaned mesh in `data`, read as `file_type`.

    data      : the raw uploaded bytes
    file_type : one of SUPPORTED_FORMATS (a leading dot and any case are accepted)
    max_faces : refuse meshes with more faces than this

    Raises UnsupportedFormat for other formats and MeshError for anything unusable: empty or
    unreadable bytes, a compressed payload, no triangles, NaN or infinite coordinates, too many
    faces, or a surface without volume.
    """
    fmt = normalise_format(file_type)
    if len(data) == 0:
        raise MeshError("the file is empty; upload a mesh file with triangles in it")
    for magic, kind in _COMPRESSED_MAGIC:
        if data.startswith(magic):
            raise MeshError(
                f"the file is {kind}-compressed; compressed or archived meshes are not unpacked, "
                f"upload the uncompressed .{fmt} file"
            )
    if fmt == "stl":
        _check_stl_size(data)

    loaded = _parse(data, fmt)
    if isinstance(loaded, trimesh.Scene):
        # Instances are counted from the scene graph before any copy of them is made.
        _check_face_count(_scene_faces(loaded), max_faces)
    vertices, faces = _flatten(loaded, fmt)

    if len(faces) == 0:
        raise MeshError(f"the .{fmt} file contains no triangles; upload a surface mesh, not points or lines")
    _check_face_count(len(faces), max_faces)
    if not np.all(np.isfinite(vertices)):
        raise MeshError("the mesh has NaN or infinite vertex coordinates; fix or remove those vertices")
    if len(vertices) == 0 or faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("the mesh's faces refer to vertices that do not exist; re-export the file")

    mesh, input_faces = _clean(vertices, faces)
    return LoadedMesh(
        mesh=mesh,
        watertight=bool(mesh.is_watertight),
        format=fmt,
        input_faces=input_faces,
        n_input_faces=len(faces),
        warnings=_unit_warnings(float(np.linalg.norm(mesh.extents))),
    )


def for_storage(loaded: LoadedMesh) -> LoadedMesh:
    """The cleaned mesh in storage form (gtp.meshorder): on a grid of about 1e-6 of its diagonal, in a
    canonical order, so it is kept in about half the bytes. An object is segmented and planned on this
    form, so what is stored is exactly what its parts and grasps were computed on."""
    form = in_storage_form(loaded.mesh.vertices, loaded.mesh.faces)
    mesh = trimesh.Trimesh(vertices=form.vertices, faces=form.faces, process=False, validate=False)
    return replace(
        loaded, mesh=mesh, watertight=bool(mesh.is_watertight), input_faces=loaded.input_faces[form.source]
    )


def in_storage_form(vertices: np.ndarray, faces: np.ndarray) -> meshorder.StorageForm:
    """meshorder.storage_form of a cleaned mesh's arrays, dropping faces by cleaning's own test."""
    return meshorder.storage_form(vertices, faces, kept=_kept_on)


def _check_face_count(n_faces: int, max_faces: int) -> None:
    if n_faces > max_faces:
        raise MeshError(
            f"the mesh has {n_faces} faces, more than the limit of {max_faces}; "
            "simplify (decimate) it and upload again"
        )


def _scene_faces(scene: trimesh.Scene) -> int:
    """Faces the scene places: each geometry's faces times the nodes that instance it."""
    total = 0
    for name, nodes in scene.graph.geometry_nodes.items():
        faces = getattr(scene.geometry.get(name), "faces", None)
        if faces is not None:
            total += len(faces) * len(nodes)
    return total


def _unit_warnings(diagonal: float) -> tuple[str, ...]:
    if diagonal > LARGEST_PLAUSIBLE:
        return (
            f"the mesh is {diagonal:.3g} m across its bounding box; gtp works in metres; is this in "
            "millimetres? Scale it by 0.001 before uploading, or grasps will not fit the gripper",
        )
    if diagonal < SMALLEST_PLAUSIBLE:
        return (
            f"the mesh is {diagonal:.3g} m across its bounding box; gtp works in metres; an object this "
            "small cannot be grasped, check the unit it was exported in",
        )
    return ()


def _check_stl_size(data: bytes) -> None:
    # A binary STL states its face count in bytes 80..84; a file shorter than that count was cut off.
    # ASCII STL starts with "solid" and is checked by the parser instead.
    if _is_ascii_stl(data):
        return
    if len(data) < 84:
        raise MeshError("the STL file is shorter than its 84-byte header; it is truncated or not an STL")
    n = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    expected = 84 + 50 * n
    if len(data) < expected:
        raise MeshError(
            f"the binary STL declares {n} triangles ({expected} bytes) but has {len(data)} bytes; "
            "the file is truncated or not an STL, upload the complete file"
        )


def _is_ascii_stl(data: bytes) -> bool:
    return data[:5].lower() == b"solid" and b"facet" in data[:4096]


def _parse(data: bytes, fmt: str) -> trimesh.parent.Geometry:
    if fmt in ("obj", "off") or (fmt == "stl" and _is_ascii_stl(data)):
        # Text formats: undecodable bytes become U+FFFD here, so the parser never guesses an encoding.
        data = data.decode("utf-8", errors="replace").encode("utf-8")
    try:
        # No resolver: a file that references other files (textures, buffers) is read without them.
        with np.errstate(all="ignore"):
            return trimesh.load(
                io.BytesIO(data), file_type=fmt, process=False, resolver=None, allow_remote=False
            )
    except MeshError:
        raise
    except Exception as error:  # the parsers raise anything from KeyError to struct.error on bad bytes
        raise MeshError(
            f"the file could not be read as .{fmt}; check that it is a complete, valid .{fmt} file "
            "or send the right format"
        ) from error


def _flatten(loaded: object, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    """(v, 3) float vertices and (f, 3) int faces of every triangle body, transforms applied."""
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
    elif isinstance(loaded, trimesh.Trimesh):
        meshes = [loaded]
    else:
        meshes = []
    meshes = [m for m in meshes if len(m.faces) > 0]
    if not meshes:
        raise MeshError(f"the .{fmt} file contains no triangles; upload a surface mesh, not points or lines")
    vertices, faces, offset = [], [], 0
    for m in meshes:
        vertices.append(np.asarray(m.vertices, dtype=np.float64))
        faces.append(np.asarray(m.faces, dtype=np.int64) + offset)
        offset += len(m.vertices)
    return np.concatenate(vertices), np.concatenate(faces)


def _clean(vertices: np.ndarray, faces: np.ndarray) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The mesh with merged vertices, no degenerate or duplicate faces and outward normals, and
    (f,) int the input index of each of its faces."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    input_faces = np.arange(len(faces), dtype=np.int64)
    mesh.merge_vertices()
    diagonal = float(np.linalg.norm(mesh.extents)) if len(mesh.vertices) else 0.0
    if diagonal == 0.0:
        raise MeshError("all vertices of the mesh are at one point; upload a mesh with volume")
    keep = _kept_faces(mesh, diagonal)
    if not keep.any():
        raise MeshError("every face of the mesh has zero area; upload a mesh with volume")
    mesh.update_faces(keep)
    input_faces = input_faces[keep]
    mesh.remove_unreferenced_vertices()

    # Flat: the vertices span (almost) no extent along some direction, so there is no volume.
    centred = mesh.vertices - mesh.vertices.mean(axis=0)
    spans = np.linalg.svd(centred, compute_uv=False)  # (3,) singular values, largest first
    if len(spans) < 3 or spans[2] <= FLAT_RATIO * spans[0]:
        raise MeshError("the mesh is flat (zero volume); upload a solid object, not a plane or a sheet")

    # Consistent winding needs networkx (a dependency): scans often have a few reversed triangles.
    _fix_normals(mesh)
    if len(mesh.faces) != len(input_faces):
        raise AssertionError("fixing normals changed the face count; input_faces would be wrong")
    return mesh, input_faces


def _kept_faces(mesh: trimesh.Trimesh, diagonal: float) -> np.ndarray:
    """(f,) bool the faces cleaning keeps: not degenerate (no side of their bounding rectangle under
    tol.DEGENERATE_HEIGHT of the diagonal, area over DEGENERATE_AREA of its square), and of faces on the
    same three vertices, the first."""
    keep = mesh.nondegenerate_faces(height=diagonal * tol.DEGENERATE_HEIGHT)
    keep &= mesh.area_faces > DEGENERATE_AREA * diagonal**2
    kept = np.flatnonzero(keep)
    first = trimesh.grouping.unique_rows(np.sort(np.asarray(mesh.faces)[kept], axis=1))[0]
    out = np.zeros(len(mesh.faces), dtype=bool)
    out[kept[first]] = True
    return out


def _kept_on(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """_kept_faces of the mesh of these arrays (the storage form's grid drops faces as cleaning does)."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    return _kept_faces(mesh, float(np.linalg.norm(mesh.extents)))


# A body's volume this close to zero, relative to the sum of its faces' absolute terms, is decided by
# trimesh's own integral (rounding could give the two sums different signs).
_VOLUME_MARGIN = 1e-6


def _fix_normals(mesh: trimesh.Trimesh) -> None:
    """trimesh.repair.fix_normals(mesh, multibody=True) in place, the same faces in less time when the
    winding is already consistent (most uploads).

    fix_winding then changes nothing, and fix_inversion flips every body (edge-connected set of at least 4
    faces) that is watertight and wound on its own and whose volume is negative. Here the bodies' checks
    and signed volumes come from one pass over all faces instead of a pass, and trimesh's full mass
    integral, per body.
    """
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_normals(mesh, multibody=True)
        return
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.faces)
    adjacency = np.asarray(mesh.face_adjacency)  # (a, 2) int
    graph = coo_matrix((np.ones(len(adjacency)), (adjacency[:, 0], adjacency[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    size = np.bincount(labels, minlength=count)
    tri = mesh.triangles  # (n, 3, 3)
    term = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))  # 6 x signed volume per face
    volume = np.bincount(labels, weights=term, minlength=count)
    scale = np.bincount(labels, weights=np.abs(term), minlength=count)
    unsure = np.abs(volume) <= _VOLUME_MARGIN * scale
    if not np.any((size >= 4) & ((volume < 0.0) | unsure)):
        return  # no body could be flipped: the closedness pass is not needed
    candidate = (size >= 4) & _closed_bodies(np.asarray(mesh.edges), labels, count)
    negative = volume < 0.0
    for body in np.flatnonzero(candidate & unsure):
        faces = np.flatnonzero(labels == body)
        negative[body] = trimesh.triangles.mass_properties(tri[faces], skip_inertia=True).volume < 0.0
    flip = (candidate & negative)[labels]  # (n,) bool
    if flip.any():
        normals = mesh.face_normals.copy() if "face_normals" in mesh._cache else None
        mesh.faces[flip] = np.fliplr(mesh.faces[flip])
        if normals is not None:
            normals[flip] *= -1.0
            mesh.face_normals = normals


def _closed_bodies(edges: np.ndarray, labels: np.ndarray, count: int) -> np.ndarray:
    """(count,) bool per body of a consistently wound mesh: watertight and wound on its own, as
    trimesh.graph.is_watertight finds for its faces' edges (every undirected edge held exactly twice, the
    two in opposite directions).

    edges: (3n, 2) int directed edges, face i's at rows 3i..3i+2; labels: (n,) int body of each face.
    An edge two faces hold overall is held by two faces of one body (they are adjacent across it) and,
    the winding being consistent, in opposite directions; only the other edges are counted per body.
    """
    body = np.repeat(np.asarray(labels, dtype=np.int64), 3)
    span = int(edges.max()) + 1 if len(edges) else 1
    ordered = np.sort(edges, axis=1).astype(np.int64)
    undirected = ordered[:, 0] * span + ordered[:, 1]
    _, inverse, held = np.unique(undirected, return_inverse=True, return_counts=True)
    odd = held[inverse] != 2  # (3n,) bool
    ok = np.ones(count, dtype=bool)
    directed = edges[odd, 0].astype(np.int64) * span + edges[odd, 1]
    for key, wanted in ((undirected[odd], 2), (directed, 1)):
        if len(key) == 0:
            continue
        rank = np.unique(key, return_inverse=True)[1]
        width = int(rank.max()) + 1
        keys, counts = np.unique(body[odd] * width + rank, return_counts=True)
        ok[keys[counts != wanted] // width] = False
    return ok
