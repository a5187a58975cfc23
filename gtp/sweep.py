"""The hand's closing sweep against an object: collision along the sweep, and where the pads stop.

Collision. The hand is sampled along its sweep (gtp.hand.SWEEP_STEP apart) and every link's solid is
written into a voxel grid in the gripper frame: for each voxel, the first and last sample at which each
group of links (still links, the moving links of either side, the two pad links) covers it, grown by one
voxel so that the motion between samples and the voxel size are covered. A pose collides when a point
of the object's surface, sampled more finely than the voxels, falls in a voxel some link covers during
the part of the sweep it makes: still links always; a side's other links from the approach opening to
that side's stop; a pad link until a little before its stop (it then touches the object by design). No
link may cross a support plane over its sweep either.

Contacts. Each pad face is sampled as a grid of points; each point is moved along its path from the
approach opening towards closed (chords of the path: exact for a sliding pad, within a few micrometres
for the 2F-85's arc) and cast as rays; the pad stops at the first touch of any of its points, and the
contact is the centre of the face points that touch within CONTACT_BAND of it. Pads close independently
(the hand centres itself on the object as it closes).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import trimesh
from numba import njit
from scipy import ndimage

from gtp import hand as hand_module
from gtp.hand import HandModel
from gtp.rays import RayCaster, sample_surface

PITCH = 0.001  # voxel size of the hand's sweep grid
POINT_SPACING = 0.001  # object surface sample spacing (the grid is grown by a voxel, so this is enough)
MAX_POINTS = 300_000
PAD_SLACK = 3  # sweep samples before its stop from which a pad link must be clear
# Every group's first / last are spread to the neighbouring voxels (a margin of a voxel), the pads' too.
# Measured on ACRONYM's labelled poses (every one collision-free for the real hand): collision-free 0.688
# with the pads spread, 0.954 without; but the planner's choice of roll is tuned with the margin (the
# 2F-85 on the demo mug kept 12 of 12 asked with it, 5-10 without), so it stays on.
PAD_SPREAD = True
CONTACT_BAND = 3e-4  # face points whose first touch is this close to the pad's are in the contact patch
PAD_GRID = None  # the pad faces' sample grid: rows and columns at most 2.5 mm apart (PadFace.grid)
SNAP = 0.003  # a contact is moved onto the surface along the closing axis from at most this far
NEVER = np.iinfo(np.uint16).max
BLOCK = 8  # voxels per side of the coarse blocks that let whole cells of object points be skipped

# groups of links in the grid
STILL, LEFT, RIGHT, LEFT_PAD, RIGHT_PAD = range(5)


@dataclass(frozen=True)
class SweepGrid:
    """A hand's swept occupancy: first / last sample per group and voxel, and the samples' joint values."""

    qs: np.ndarray  # (K,) joint values from open to closed
    low: np.ndarray  # (3,) grid origin (gripper frame)
    first: np.ndarray  # (5, nx, ny, nz) uint16
    last: np.ndarray  # (5, nx, ny, nz) uint16
    hulls: list[list[np.ndarray]]  # per group, per sample: (h, 3) hull vertices in the gripper frame
    radius: float  # bounding sphere radius of the whole sweep about `centre`
    centre: np.ndarray
    coarse_first: np.ndarray  # (5, bx, by, bz) the same over blocks of BLOCK voxels, grown by a block
    coarse_last: np.ndarray

    def index_at(self, q: np.ndarray) -> np.ndarray:
        """Fractional sample index of joint values q."""
        return (
            np.interp(q, self.qs, np.arange(len(self.qs)))
            if self.qs[-1] > self.qs[0]
            else np.interp(-q, -self.qs, np.arange(len(self.qs)))
        )


def _solid_points(mesh: trimesh.Trimesh) -> np.ndarray:
    """Points covering a link's surface (half a voxel apart) and filling its solid (a voxel apart)."""
    surface = np.asarray(mesh.sample(max(200, int(mesh.area / (PITCH / 2) ** 2)), seed=0))
    points = np.concatenate((surface, mesh.vertices))
    low = points.min(axis=0) - PITCH
    cells = np.floor((points - low) / PITCH).astype(np.int64)
    shell = np.zeros(tuple(cells.max(axis=0) + 2), dtype=bool)
    shell[tuple(cells.T)] = True
    solid = ndimage.binary_fill_holes(shell) & ~shell
    inside = low + (np.argwhere(solid) + 0.5) * PITCH
    return np.concatenate((points, inside))


@functools.cache
def sweep_grid(hand: HandModel) -> SweepGrid:
    """The hand's SweepGrid, once per hand and process: read from the grid cache (grid_cache_dir) when
    this hand's grid was built before by this code, else built (seconds) and written there."""
    path = _grid_path(hand)
    if path is not None and path.is_file():
        try:
            return _read_grid(path)
        except (OSError, ValueError, KeyError):
            pass  # a damaged or foreign file: build again and replace it
    grid = build_sweep_grid(hand)
    if path is not None:
        _write_grid(grid, path)
    return grid


def grid_cache_dir() -> Path | None:
    """Where built sweep grids are kept: GTP_GRID_CACHE when set ('' keeps none), else beside gtp's
    compiled modules when that folder can be written, else a folder in the temporary directory."""
    setting = os.environ.get("GTP_GRID_CACHE")
    if setting is not None:
        return Path(setting) if setting else None
    beside = Path(__file__).resolve().parent / "__pycache__"
    try:
        beside.mkdir(exist_ok=True)
        if os.access(beside, os.W_OK):
            return beside
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / "gtp-grids"


def _grid_path(hand: HandModel) -> Path | None:
    """The cache file of this hand's grid: named by a digest of the hand's geometry and kinematics, the
    grid's settings and the source of the code that builds it (so a change to either builds anew)."""
    folder = grid_cache_dir()
    if folder is None:
        return None
    digest = hashlib.sha256()
    for source in (__file__, hand_module.__file__):
        digest.update(Path(source).read_bytes())
    digest.update(np.array([PITCH, PAD_SPREAD, hand.q_open, hand.q_closed], dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(hand.frame, dtype=np.float64).tobytes())
    digest.update(repr((hand.base_link, hand.finger_joint, hand.pads, sorted(hand.side.items()))).encode())
    for joint in hand.joints:
        digest.update(repr((joint.name, joint.kind, joint.parent, joint.child, joint.multiplier)).encode())
        digest.update(np.concatenate((joint.origin.ravel(), joint.axis, [joint.offset])).tobytes())
    for name in sorted(hand.links):
        mesh = hand.links[name]
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return folder / f"sweep-grid-{digest.hexdigest()[:24]}.npz"


def _write_grid(grid: SweepGrid, path: Path) -> None:
    """Write the grid (atomically: a reader never sees half a file); a folder that cannot be written is
    left alone (the grid is then built again by the next process)."""
    counts = np.array([[len(h) for h in group] for group in grid.hulls], dtype=np.int64)
    hulls = np.concatenate([h for group in grid.hulls for h in group]).reshape(-1, 3)
    arrays = {f.name: getattr(grid, f.name) for f in fields(SweepGrid) if f.name != "hulls"}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as handle:
            np.savez(handle, hull_counts=counts, hull_points=hulls, **arrays)
        os.replace(handle.name, path)
    except OSError:
        with contextlib.suppress(OSError, UnboundLocalError):
            os.unlink(handle.name)


def _read_grid(path: Path) -> SweepGrid:
    with np.load(path, allow_pickle=False) as data:
        values = {f.name: data[f.name] for f in fields(SweepGrid) if f.name != "hulls"}
        counts, points = data["hull_counts"], data["hull_points"]
    ends = np.cumsum(counts.ravel())
    pieces = np.split(points, ends[:-1])
    hulls = [pieces[g * counts.shape[1] : (g + 1) * counts.shape[1]] for g in range(counts.shape[0])]
    values["radius"] = float(values["radius"])
    return SweepGrid(hulls=hulls, **values)


def build_sweep_grid(hand: HandModel) -> SweepGrid:
    """The hand's SweepGrid built from its links (seconds: sweep_grid keeps it)."""
    qs = hand.sweep_samples(hand.q_open, hand.q_closed)
    group_of = {}
    for name in hand.links:
        side = hand.side[name]
        if name == hand.pads[0]:
            group_of[name] = LEFT_PAD
        elif name == hand.pads[1]:
            group_of[name] = RIGHT_PAD
        else:
            group_of[name] = STILL if side == 0 else (LEFT if side < 0 else RIGHT)
    points = {name: _solid_points(mesh) for name, mesh in hand.links.items()}
    hull = {name: np.asarray(mesh.convex_hull.vertices) for name, mesh in hand.links.items()}
    poses_at = [hand.link_poses(float(q)) for q in qs]
    hulls: list[list[np.ndarray]] = [[np.zeros((0, 3)) for _ in qs] for _ in range(5)]
    for k, poses in enumerate(poses_at):
        for name in points:
            if k == 0 or group_of[name] != STILL:
                g, pose = group_of[name], poses[name]
                hulls[g][k] = np.concatenate((hulls[g][k], hull[name] @ pose[:3, :3].T + pose[:3, 3]))
    every = np.concatenate([h for group in hulls for h in group])
    low = every.min(axis=0) - 3 * PITCH
    dims = np.ceil((every.max(axis=0) + 3 * PITCH - low) / PITCH).astype(np.int64) + 1
    first = np.full((5, *dims), NEVER, dtype=np.uint16)
    last = np.zeros((5, *dims), dtype=np.uint16)
    for k, poses in enumerate(poses_at):
        for name, p in points.items():
            g = group_of[name]
            if k > 0 and g == STILL:
                continue  # a still link is written once (its voxels then hold for every sample)
            placed = p @ poses[name][:3, :3].T + poses[name][:3, 3]
            cells = np.floor((placed - low) / PITCH).astype(np.int64)
            flat = np.unique(np.ravel_multi_index(cells.T, tuple(dims)))
            f, la = first[g].reshape(-1), last[g].reshape(-1)
            f[flat] = np.minimum(f[flat], k)  # samples come in order: the first write is the earliest
            la[flat] = k
    top = len(qs) - 1
    last[STILL] = np.where(first[STILL] == 0, top, 0)
    for g in range(5):
        if g in (LEFT_PAD, RIGHT_PAD) and not PAD_SPREAD:
            continue
        first[g] = ndimage.grey_erosion(first[g], size=3)  # a voxel's first is its neighbours' earliest
        last[g] = np.where(first[g] == NEVER, 0, ndimage.grey_dilation(last[g], size=3))
    centre = 0.5 * (every.min(axis=0) + every.max(axis=0))
    radius = float(np.linalg.norm(every - centre, axis=1).max()) + 2 * PITCH
    coarse_first, coarse_last = _coarse(first, last)
    return SweepGrid(qs, low, first, last, hulls, radius, centre, coarse_first, coarse_last)


def _coarse(first: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Block-wise earliest first and latest last, each block's value spread to its neighbours."""
    dims = np.array(first.shape[1:])
    blocks = -(-dims // BLOCK)
    pad = [(0, 0)] + [(0, int(b * BLOCK - d)) for b, d in zip(blocks, dims, strict=True)]
    f = np.pad(first, pad, constant_values=NEVER).reshape(
        5, blocks[0], BLOCK, blocks[1], BLOCK, blocks[2], BLOCK
    )
    la = np.pad(last, pad, constant_values=0).reshape(f.shape)
    cf = f.min(axis=(2, 4, 6))
    cl = la.max(axis=(2, 4, 6))
    cf = np.stack([ndimage.grey_erosion(c, size=3, mode="constant", cval=NEVER) for c in cf])
    cl = np.stack([ndimage.grey_dilation(c, size=3, mode="constant", cval=0) for c in cl])
    return np.ascontiguousarray(cf), np.ascontiguousarray(cl)


@njit(cache=True)
def _sweep_hits(
    points, starts, cell_centres, rotations, translations, lo_k, hi_k, low, pitch, first, last, cfirst, clast
):  # pragma: no cover - compiled
    m = rotations.shape[0]
    nx, ny, nz = first.shape[1], first.shape[2], first.shape[3]
    bx, by, bz = cfirst.shape[1], cfirst.shape[2], cfirst.shape[3]
    block = pitch * BLOCK
    out = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        R = rotations[i]
        t = translations[i]
        for cell in range(cell_centres.shape[0]):
            dx = cell_centres[cell, 0] - t[0]
            dy = cell_centres[cell, 1] - t[1]
            dz = cell_centres[cell, 2] - t[2]
            gx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
            gy = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
            gz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
            a = int(np.floor((gx - low[0]) / block))
            b = int(np.floor((gy - low[1]) / block))
            c = int(np.floor((gz - low[2]) / block))
            if a < -1 or b < -1 or c < -1 or a > bx or b > by or c > bz:
                continue
            a = min(max(a, 0), bx - 1)
            b = min(max(b, 0), by - 1)
            c = min(max(c, 0), bz - 1)
            near = False
            for g in range(5):
                if cfirst[g, a, b, c] <= hi_k[i, g] and clast[g, a, b, c] >= lo_k[i, g]:
                    near = True
                    break
            if not near:
                continue
            for j in range(starts[cell], starts[cell + 1]):
                dx = points[j, 0] - t[0]
                dy = points[j, 1] - t[1]
                dz = points[j, 2] - t[2]
                gx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
                gy = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
                gz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
                a = int(np.floor((gx - low[0]) / pitch))
                b = int(np.floor((gy - low[1]) / pitch))
                c = int(np.floor((gz - low[2]) / pitch))
                if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz:
                    continue
                for g in range(5):
                    if first[g, a, b, c] <= hi_k[i, g] and last[g, a, b, c] >= lo_k[i, g]:
                        out[i] = True
                        break
                if out[i]:
                    break
            if out[i]:
                break
    return out


def warm_up() -> None:
    """Compile (or load from the cache) the sweep kernel."""
    first = np.full((5, 2, 2, 2), NEVER, dtype=np.uint16)
    k = np.zeros((1, 5), np.int64)
    _sweep_hits(
        np.zeros((1, 3)), np.array([0, 1]), np.zeros((1, 3)), np.eye(3)[None], np.zeros((1, 3)), k, k,
        np.zeros(3), 1.0, first, first.copy(), first.copy(), first.copy(),
    )  # fmt: skip


class ObjectSweep:
    """An object's surface points for sweep checks; build once per mesh (and support plane) and reuse."""

    def __init__(self, mesh: trimesh.Trimesh, plane: np.ndarray | None = None, *, seed: int = 0):
        n = int(min(MAX_POINTS, max(2000, mesh.area / POINT_SPACING**2)))
        rng = np.random.default_rng(seed)
        points = sample_surface(mesh, n, rng)[0]
        points = np.concatenate((points, mesh.vertices))
        # points sorted into cells of a coarse block's size, so a pose skips the cells far from the hand
        size = PITCH * BLOCK
        cells = np.floor((points - points.min(axis=0)) / size).astype(np.int64)
        key = np.ravel_multi_index(cells.T, tuple(cells.max(axis=0) + 1))
        order = np.argsort(key, kind="stable")
        unique, starts = np.unique(key[order], return_index=True)
        self.points = np.ascontiguousarray(points[order], dtype=np.float64)
        self.starts = np.append(starts, len(points)).astype(np.int64)
        corner = points.min(axis=0)
        index = np.stack(np.unravel_index(unique, tuple(cells.max(axis=0) + 1)), axis=1)
        self.cell_centres = np.ascontiguousarray(corner + (index + 0.5) * size)
        self.plane = None if plane is None else np.asarray(plane, dtype=np.float64)

    def with_plane(self, plane: np.ndarray | None) -> ObjectSweep:
        """The same surface samples with another support plane (None: none)."""
        other = object.__new__(ObjectSweep)
        other.__dict__.update(self.__dict__)
        other.plane = None if plane is None else np.asarray(plane, dtype=np.float64)
        return other

    def collides(
        self, hand: HandModel, poses: np.ndarray, q_from: np.ndarray, q_stop: np.ndarray
    ) -> np.ndarray:
        """(m,) bool: some link meets the object (or crosses the plane) over the sweep of each pose.

        poses : (m, 4, 4) mesh_from_gripper; q_from : (m,) approach joint values; q_stop : (m, 2) the joint
        value at which the left and right pads stop (the sweep of each side ends there)
        """
        grid = sweep_grid(hand)
        poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        m = len(poses)
        if m == 0:
            return np.zeros(0, dtype=bool)
        k_from = np.floor(grid.index_at(np.asarray(q_from, dtype=float))).astype(np.int64).reshape(m)
        k_stop = grid.index_at(np.asarray(q_stop, dtype=float)).reshape(m, 2)
        top = len(grid.qs) - 1
        lo = np.repeat(k_from[:, None], 5, axis=1)
        hi = np.zeros((m, 5), dtype=np.int64)
        hi[:, STILL], lo[:, STILL] = top, 0
        hi[:, LEFT] = np.minimum(np.ceil(k_stop[:, 0]), top)
        hi[:, RIGHT] = np.minimum(np.ceil(k_stop[:, 1]), top)
        # a pad link is clear from the opening until PAD_SLACK samples before its stop, and at the opening
        # whatever the stop
        hi[:, LEFT_PAD] = np.maximum(np.floor(k_stop[:, 0]) - PAD_SLACK, k_from)
        hi[:, RIGHT_PAD] = np.maximum(np.floor(k_stop[:, 1]) - PAD_SLACK, k_from)
        hits = _sweep_hits(
            self.points, self.starts, self.cell_centres, np.ascontiguousarray(poses[:, :3, :3]),
            np.ascontiguousarray(poses[:, :3, 3]), lo, hi, grid.low, PITCH, grid.first, grid.last,
            grid.coarse_first, grid.coarse_last,
        )  # fmt: skip
        if self.plane is not None:
            hits |= self._crosses_plane(grid, poses, lo, hi)
        return hits

    def _crosses_plane(
        self, grid: SweepGrid, poses: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        assert self.plane is not None
        normal, offset = self.plane[:3], self.plane[3]
        scale = float(np.linalg.norm(normal))
        normal, offset = normal / scale, offset / scale
        local = np.einsum("mji,j->mi", poses[:, :3, :3], normal)  # the normal in each gripper frame
        base = poses[:, :3, 3] @ normal + offset
        out = np.zeros(len(poses), dtype=bool)
        near = base - np.abs(local @ grid.centre) - grid.radius < 0  # far poses cannot reach the plane
        for i in np.flatnonzero(near):
            for g in range(5):
                for k in range(max(lo[i, g], 0), min(hi[i, g], len(grid.qs) - 1) + 1):
                    h = grid.hulls[g][k]
                    if len(h) and float((h @ local[i]).min()) + base[i] < 0:
                        out[i] = True
                        break
                if out[i]:
                    break
        return out


@dataclass(frozen=True)
class PadStops:
    """Where the pads of m poses stop: contacts (m, 2, 3), normals, faces (m, 2), q (m, 2) per pad,
    width (m,), closed (m,) both pads touched, inside (m,) a pad started inside the material."""

    contacts: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    q: np.ndarray
    width: np.ndarray
    closed: np.ndarray
    inside: np.ndarray


def pad_paths(
    hand: HandModel, q_from: float, segments: int, grid_n: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """(2, p, s + 1, 3) face points along their paths in the gripper frame, and (s + 1,) joint values."""
    assert hand.faces is not None
    qs = np.linspace(q_from, hand.q_closed, segments + 1)
    local = [face.grid(grid_n) for face in hand.faces]
    out = np.zeros((2, len(local[0]), len(qs), 3))
    for s, q in enumerate(qs):
        frames = hand.pad_frames(float(q))
        for side in range(2):
            out[side, :, s] = local[side] @ frames[side][:3, :3].T + frames[side][:3, 3]
    return out, qs


@functools.lru_cache(maxsize=512)
def _paths(hand: HandModel, q_from: float, grid_n: int | None) -> tuple[np.ndarray, np.ndarray]:
    prismatic = all(j.kind in ("prismatic", "fixed") for j in hand.joints if j.driven)
    span = abs(hand.q_closed - q_from) / max(abs(hand.q_closed - hand.q_open), 1e-12)
    return pad_paths(hand, q_from, 1 if prismatic else max(1, int(np.ceil(8 * span))), grid_n)


def close_pads(
    caster: RayCaster, hand: HandModel, poses: np.ndarray, q_from: float, *, grid_n: int | None = PAD_GRID
) -> PadStops:
    """PadStops of (m, 4, 4) mesh_from_gripper poses closing from joint value q_from."""
    poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    paths, qs = _paths(hand, float(q_from), grid_n)  # (2, p, s+1, 3)
    touch = _first_touches(caster, poses, paths, qs)
    sign = 1.0 if qs[-1] > qs[0] else -1.0
    best = touch.key.min(axis=2)  # (m, 2): each pad's first touch (joint value, signed to grow)
    closed_side = np.isfinite(best)
    # the contact patch: points whose first touch is within CONTACT_BAND of the pad's travel
    band = CONTACT_BAND / (hand.reach if hand.reach > 0 else 1.0)
    in_patch = np.isfinite(touch.key) & (touch.key <= best[..., None] + band)
    contacts, faces, normals = _patch_contacts(caster, poses, in_patch, touch.where, touch.face)
    starts_inside = (np.isfinite(touch.key) & ~touch.entering).any(axis=2).any(axis=1)
    q_stop = np.where(closed_side, sign * best, qs[-1])
    return PadStops(
        contacts=np.where(closed_side[..., None], contacts, np.nan),
        normals=normals,
        faces=np.where(closed_side, faces, -1),
        q=q_stop,
        width=_widths(hand, q_stop).mean(axis=1),
        closed=closed_side.all(axis=1) & ~starts_inside,
        inside=starts_inside,
    )


@dataclass(frozen=True)
class _Touches:
    """Per pose, pad and face point (m, 2, p): the signed joint value of its first touch (inf: none),
    where (3,), on which face, and whether the ray entered the material there."""

    key: np.ndarray
    where: np.ndarray
    face: np.ndarray
    entering: np.ndarray


def _first_touches(caster: RayCaster, poses: np.ndarray, paths: np.ndarray, qs: np.ndarray) -> _Touches:
    """Each face point's first touch along its path (cast as one ray per chord)."""
    m = len(poses)
    _, p, s1, _ = paths.shape
    world = np.einsum("mij,cpsj->mcpsi", poses[:, :3, :3], paths) + poses[:, None, None, None, :3, 3]
    origins = world[:, :, :, :-1].reshape(-1, 3)
    steps = (world[:, :, :, 1:] - world[:, :, :, :-1]).reshape(-1, 3)
    length = np.linalg.norm(steps, axis=1)
    directions = steps / np.maximum(length, 1e-12)[:, None]
    hit, where, face = caster.first_hits(origins, directions)
    t = np.where(hit, np.einsum("rd,rd->r", np.nan_to_num(where) - origins, directions), np.inf)
    ok = hit & (t <= length + 1e-12) & (t >= -1e-9)
    entering = np.einsum("rd,rd->r", directions, caster.face_normals[np.maximum(face, 0)]) < 0
    shape = (m, 2, p, s1 - 1)
    # travel in joint value: chord start + the fraction of it travelled
    q_start = np.broadcast_to(qs[:-1], shape).reshape(-1)
    q_step = np.broadcast_to(np.diff(qs), shape).reshape(-1)
    q_hit = q_start + np.clip(t / np.maximum(length, 1e-12), 0, 1) * q_step
    sign = 1.0 if qs[-1] > qs[0] else -1.0
    key = np.where(ok, sign * q_hit, np.inf).reshape(shape)
    first = np.argmin(key, axis=3)  # (m, 2, p): the chord of each point's first hit
    flat = np.ravel_multi_index((*np.indices((m, 2, p)), first), shape)
    return _Touches(
        key=np.take_along_axis(key, first[..., None], axis=3)[..., 0],
        where=np.nan_to_num(where.reshape(-1, 3)[flat]),
        face=face.reshape(-1)[flat],
        entering=entering[flat],
    )


def _patch_contacts(
    caster: RayCaster, poses: np.ndarray, in_patch: np.ndarray, loc: np.ndarray, face: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m, 2, 3) contacts, (m, 2) faces and (m, 2, 3) normals of the touching patches: the centre of the
    face points that touch, moved onto the surface (a concave surface touched along two edges of the pad
    is held between them)."""
    weights = in_patch.astype(float)
    count = np.maximum(weights.sum(axis=2), 1.0)
    centres = np.einsum("mcp,mcpd->mcd", weights, loc) / count[..., None]
    dist = np.where(in_patch, np.linalg.norm(loc - centres[:, :, None], axis=3), np.inf)
    pick = np.argmin(dist, axis=2)
    faces = np.take_along_axis(face, pick[..., None], axis=2)[..., 0]
    nearest = np.take_along_axis(loc, pick[..., None, None], axis=2)[:, :, 0]
    return _on_surface(caster, poses, centres, faces, nearest)


def _on_surface(
    caster: RayCaster,
    poses: np.ndarray,
    centres: np.ndarray,
    faces: np.ndarray,
    nearest: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The patch centres (m, 2, 3) moved onto the surface along the closing axis (each pad's way in),
    with the faces and face normals there; where the surface there lies deeper than the patch, the
    touching point nearest the centre."""
    m = len(poses)
    if m == 0:
        return centres, faces, np.zeros_like(centres)
    way = np.stack((poses[:, :3, 0], -poses[:, :3, 0]), axis=1)  # pad 1 closes along +x, pad 2 along -x
    origins = np.nan_to_num(centres - SNAP * way).reshape(-1, 3)
    hit, where, face = caster.first_hits(origins, way.reshape(-1, 3))
    reach = np.where(hit, np.einsum("rd,rd->r", np.nan_to_num(where) - origins, way.reshape(-1, 3)), np.inf)
    # the surface behind a centre counts only as deep as the patch itself (a pad that touches a concave
    # surface along its edges reports an edge: the surface between lies deeper than the pad reaches)
    ok = (hit & (reach <= SNAP + CONTACT_BAND + 2e-4)).reshape(m, 2)
    points = np.where(ok[..., None], np.nan_to_num(where).reshape(m, 2, 3), nearest)
    chosen = np.where(ok, face.reshape(m, 2), faces)
    return points, chosen, caster.face_normals[np.maximum(chosen, 0)]


def _widths(hand: HandModel, q: np.ndarray) -> np.ndarray:
    qs, widths, _ = hand.table
    if qs[-1] > qs[0]:
        return np.interp(q, qs, widths)
    return np.interp(-q, -qs, widths)
