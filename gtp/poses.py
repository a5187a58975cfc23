"""Gripper poses for contact pairs: rolls about the closing axis, fcl collision checks, jaws closed by rays.

A pose is a (4, 4) mesh_from_gripper transform: the gripper frame (API.md) in the mesh frame. For a
contact pair the closing axis x runs from c1 to c2 and the grasp centre is their midpoint, so the only
freedom left is the roll of the hand about x: the approach z turns in the plane normal to x.
Tilting the approach any other way would move x off the contacts, so rolls are all we search.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
import trimesh
from scipy import ndimage

from gtp import box_screen, tol
from gtp.grasps import perpendicular_basis
from gtp.gripper import Gripper
from gtp.rays import RayCaster


def roll_angles(r: int) -> np.ndarray:
    """(r,) float roll angles evenly spaced over a full turn, starting at 0."""
    return np.arange(r) * (2 * np.pi / r)


def poses_from_contacts(contacts: np.ndarray, centre_depth: float, rolls: np.ndarray) -> np.ndarray:
    """(k, r, 4, 4) float mesh_from_gripper poses of k contact pairs at r roll angles.

    contacts : (k, 2, 3) float, jaw 1 then jaw 2; x runs c1 -> c2 and the grasp centre is the midpoint
    rolls    : (r,) float radians; roll 0 puts the approach along the first perpendicular_basis vector
    """
    contacts = np.asanyarray(contacts, dtype=np.float64)
    rolls = np.asanyarray(rolls, dtype=np.float64)
    axis = contacts[:, 1] - contacts[:, 0]
    x = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), tol.NONZERO)  # (k, 3)
    e1, e2 = perpendicular_basis(x)
    z = np.cos(rolls)[None, :, None] * e1[:, None] + np.sin(rolls)[None, :, None] * e2[:, None]  # (k, r, 3)
    x = np.broadcast_to(x[:, None], z.shape)
    y = np.cross(z, x)  # y = z x x keeps the frame right-handed
    centre = contacts.mean(axis=1)[:, None]  # (k, 1, 3)
    poses = np.zeros((*z.shape[:2], 4, 4))
    poses[..., :3, 0], poses[..., :3, 1], poses[..., :3, 2] = x, y, z
    poses[..., :3, 3] = centre - centre_depth * z
    poses[..., 3, 3] = 1.0
    return poses


def grasp_centres(gripper: Gripper, poses: np.ndarray) -> np.ndarray:
    """(m, 3) float grasp centres of (m, 4, 4) poses: the flange origin pushed centre_depth along z."""
    return poses[:, :3, 3] + gripper.centre_depth * poses[:, :3, 2]


def to_gripper_frame(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, q, 3) float points of (k, q, 3) mesh-frame points in the frames of (k, 4, 4) poses."""
    rotation, origin = poses[:, :3, :3], poses[:, :3, 3]
    return np.einsum("kji,kqj->kqi", rotation, points - origin[:, None])


class TriangleGrid:
    """Which cells of a regular grid over the mesh's bounds some triangle's bounding box touches.

    A box whose axis-aligned bounds meet no touched cell meets no triangle's bounds, so it cannot
    intersect a triangle: fcl would answer no collision, and the box need not be sent to it. The
    count of touched cells in any range of cells is O(1) from a summed-volume table.
    """

    def __init__(self, mesh: trimesh.Trimesh, cells: int = tol.SCREEN_CELLS):
        triangles = np.asarray(mesh.triangles, dtype=np.float64)
        self.low = triangles.reshape(-1, 3).min(axis=0)
        span = triangles.reshape(-1, 3).max(axis=0) - self.low
        self.cell = max(float(span.max()) / cells, tol.TINY)
        self.dims = np.floor(span / self.cell).astype(np.int64) + 1
        first, last = self._cells(triangles.min(axis=1)), self._cells(triangles.max(axis=1)) + 1
        # Each triangle's range of cells, added as a 3-D difference array (inclusion-exclusion on its
        # 8 corners), then summed along the three axes: cover[i, j, k] > 0 where some triangle touches.
        shape = tuple(int(d) for d in self.dims + 1)
        cover = np.zeros(int(np.prod(shape)), dtype=np.int64)
        for corner in range(8):
            pick = [(corner >> axis) & 1 for axis in range(3)]
            ends = tuple(np.where(pick[a], last[:, a], first[:, a]) for a in range(3))
            flat = np.ravel_multi_index(ends, shape)
            cover += (-1) ** sum(pick) * np.bincount(flat, minlength=len(cover))
        touched = cover.reshape(shape).cumsum(0).cumsum(1).cumsum(2)[:-1, :-1, :-1] > 0
        self.table = np.zeros(shape, dtype=np.int64)
        self.table[1:, 1:, 1:] = touched.cumsum(0).cumsum(1).cumsum(2)
        self.margin = tol.SCREEN_MARGIN * float(np.linalg.norm(span))
        # The triangles of each cell, for the box screen (gtp.box_screen) that settles most boxes.
        starts, members = box_screen.cell_members(first, last - 1, self.dims)
        eps = tol.BOX_SCREEN_EPS * float(np.linalg.norm(span))
        # What box_screen.screen_boxes reads of the grid, in its order.
        self.screen_arrays = (
            np.ascontiguousarray(triangles),
            starts,
            members,
            self.table,
            self.low,
            self.cell,
            self.dims,
            eps,
        )

    def _cells(self, points: np.ndarray) -> np.ndarray:
        return np.clip(np.floor((points - self.low) / self.cell).astype(np.int64), 0, self.dims - 1)

    def may_touch(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """(n,) bool for (n, 3) axis-aligned bounds: they meet a touched cell (False: no triangle)."""
        low, high = low - self.margin, high + self.margin
        outside = np.any((high < self.low) | (low > self.low + self.dims * self.cell), axis=1)
        count = box_screen.touched_counts(self.table, self._cells(low), self._cells(high) + 1)
        return (count > 0) & ~outside


class CollisionChecker:
    """Collision queries of gripper boxes against one mesh; build once per mesh and reuse.

    fcl decides every box the screen (gtp.box_screen, over the mesh's TriangleGrid) cannot: one that
    certainly meets a triangle, or is certainly more than the screen's eps from every triangle, is
    settled there; fcl is asked about the rest, against the triangles the box is unsure of (all others
    are too far to change its answer), in a BVH built for that box. Boxes whose bounds meet no touched
    cell of the grid are free without either. fcl tests box against triangles, so a box wholly inside
    the material touches none: on a watertight mesh, box centres are also tested for containment.
    """

    def __init__(self, mesh: trimesh.Trimesh, grid: TriangleGrid | None = None):
        """grid: the mesh's TriangleGrid when already built, else built here."""
        self.mesh = mesh
        self._request = fcl.CollisionRequest()
        self._watertight = bool(mesh.is_watertight)
        self._grid = TriangleGrid(mesh) if grid is None else grid
        self._regions: tuple[np.ndarray, np.ndarray] | None = None  # _free_regions, on first use

    def collides(self, gripper: Gripper, poses: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
        """(m,) bool: the gripper opened to max_opening, boxes grown by margin on every side, hits the mesh.

        poses : (m, 4, 4) float mesh_from_gripper
        """
        poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        extents, gripper_from_box = gripper.collision_geometry()
        grown = extents + 2 * margin  # (b, 3)
        world = np.einsum("mij,bjk->mbik", poses, gripper_from_box)  # (m, b, 4, 4) mesh_from_box
        reach = np.einsum("mbij,bj->mbi", np.abs(world[..., :3, :3]), grown / 2)  # (m, b, 3) half bounds
        centres = world[..., :3, 3]
        ask = self._grid.may_touch(
            (centres - reach).reshape(-1, 3), (centres + reach).reshape(-1, 3)
        ).reshape(reach.shape[:2])
        # A pose collides when any of its boxes does, so the order boxes are asked in changes only how
        # much work it takes: the largest box first (the palm, which meets the mesh far more often than
        # the fingers), and a pose's other boxes only while it is still free.
        order = np.argsort(-np.prod(grown, axis=1), kind="stable")
        rows, ranks = np.nonzero(ask[:, order])  # row-major: each pose's boxes, largest first
        cols = order[ranks]
        rotations = np.ascontiguousarray(world[rows, cols, :3, :3])
        translations = np.ascontiguousarray(world[rows, cols, :3, 3])
        halves = np.ascontiguousarray(grown[cols] / 2)
        grid = self._grid.screen_arrays
        state = box_screen.screen_boxes(rows, rotations, translations, halves, grid)
        hit = np.zeros(len(poses), dtype=bool)
        hit[rows[state == box_screen.HIT]] = True
        for at in np.flatnonzero(state == box_screen.UNSURE):
            i = rows[at]
            if hit[i]:
                continue
            near = box_screen.unsure_triangles(rotations[at], translations[at], halves[at], grid)
            hit[i] = self._fcl_collides(grown[cols[at]], rotations[at], translations[at], grid[0][near])
        if self._watertight and not hit.all():
            free = np.flatnonzero(~hit)
            inside = self._contains(centres[free].reshape(-1, 3)).reshape(len(free), -1).any(axis=1)
            hit[free[inside]] = True
        return hit

    def _contains(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: the (watertight) mesh's contains for (n, 3) points, asked of trimesh only for points
        near a triangle. A region of grid cells that neither hold a triangle nor border a cell that does
        lies wholly on one side of the surface, so each such region is asked once, at one cell's centre;
        a region that reaches the grid's edge is outside, as is every point beyond the grid."""
        if self._regions is None:
            self._regions = self._free_regions()
        labels, side = self._regions
        grid = self._grid
        index = np.floor((points - grid.low) / grid.cell).astype(np.int64)
        beyond = np.any((index < 0) | (index >= grid.dims), axis=1)
        index = np.clip(index, 0, grid.dims - 1)
        label = np.where(beyond, 0, labels[index[:, 0], index[:, 1], index[:, 2]])
        inside = side[label]
        ask = (label == 0) & ~beyond
        if ask.any():
            inside[ask] = self.mesh.contains(points[ask])
        return inside

    def _free_regions(self) -> tuple[np.ndarray, np.ndarray]:
        """(labels, side): the grid's cells labelled by region of cells free of triangles and of their
        neighbours (0: not free), and whether each region (by label) is inside the mesh."""
        grid = self._grid
        starts = grid.screen_arrays[1]
        touched = (np.diff(starts) > 0).reshape(tuple(int(d) for d in grid.dims))
        free = ~ndimage.binary_dilation(touched, iterations=1)
        labels, count = ndimage.label(free)  # 6-connected: regions meet across cell faces
        rim = np.unique(np.concatenate([
            labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(), labels[:, :, [0, -1]].ravel()
        ]))  # fmt: skip
        side = np.zeros(count + 1, dtype=bool)
        inner = np.setdiff1d(np.arange(1, count + 1), rim)
        if len(inner):
            flat = labels.ravel()
            present, first = np.unique(flat, return_index=True)  # each label's first cell
            cells = np.stack(np.unravel_index(first[np.searchsorted(present, inner)], labels.shape), axis=1)
            side[inner] = self.mesh.contains(grid.low + (cells + 0.5) * grid.cell)
        return labels, side

    def _fcl_collides(
        self, extents: np.ndarray, rotation: np.ndarray, translation: np.ndarray, triangles: np.ndarray
    ) -> bool:
        """fcl's answer for one box (extents, mesh_from_box rotation and translation) against (t, 3, 3)
        triangles."""
        if len(triangles) == 0:
            return False
        bvh = fcl.BVHModel()
        bvh.beginModel(3 * len(triangles), len(triangles))
        bvh.addSubModel(
            triangles.reshape(-1, 3), np.arange(3 * len(triangles), dtype=np.int64).reshape(-1, 3)
        )
        bvh.endModel()
        box = fcl.CollisionObject(fcl.Box(*extents), fcl.Transform(rotation, translation))
        target = fcl.CollisionObject(bvh, fcl.Transform())
        return bool(fcl.collide(box, target, self._request, fcl.CollisionResult()))

    def clearance(self, gripper: Gripper, poses: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """(m,) float lower bound on the opened gripper's distance to the mesh, from inflated-box checks.

        The largest margin of tol.CLEARANCE_LEVELS at which boxes grown by it stay collision-free; 0 when
        only the plain gripper is free; -1 where it collides. free: (m,) bool, known collision-free poses.
        (fcl's exact distance costs ~1 ms per box on a 16k-face mesh; a collide call ~10 us.)
        """
        poses = np.asanyarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        free = ~self.collides(gripper, poses) if free is None else np.asarray(free, dtype=bool)
        out = np.where(free, 0.0, -1.0)
        alive = np.flatnonzero(free)
        for level in tol.CLEARANCE_LEVELS:
            if len(alive) == 0:
                break
            ok = ~self.collides(gripper, poses[alive], margin=level)
            out[alive[ok]] = level
            alive = alive[ok]
        return out


@dataclass(frozen=True)
class PoseChoice:
    """The chosen pose of each of k contact pairs.

    pose           : (k, 4, 4) float mesh_from_gripper (the most-clearance free roll; roll 0 if none is free)
    collision_free : (k,) bool, some roll is free and the contacts lie between the pads
    clearance      : (k,) float, CollisionChecker.clearance of the chosen pose (-1 when it collides)
    free_rolls     : (k,) int, how many of the rolls tried were collision-free
    """

    pose: np.ndarray
    collision_free: np.ndarray
    clearance: np.ndarray
    free_rolls: np.ndarray

    @property
    def approach(self) -> np.ndarray:
        """(k, 3) float approach directions: the poses' z axes."""
        return self.pose[:, :3, 2]


def choose_poses(
    checker: CollisionChecker, gripper: Gripper, contacts: np.ndarray, *, rolls: int = tol.ROLLS
) -> PoseChoice:
    """PoseChoice for (k, 2, 3) contact pairs: of r rolls, the free one with the most clearance.

    Ties in the clearance ladder go to the roll farthest (in roll steps) from a colliding roll, so the
    hand sits in the middle of its free arc, where small pose errors are least likely to collide.
    """
    contacts = np.asanyarray(contacts, dtype=np.float64).reshape(-1, 2, 3)
    k = len(contacts)
    poses = poses_from_contacts(contacts, gripper.centre_depth, roll_angles(rolls))  # (k, r, 4, 4)
    # Both contacts between the pads (checked at roll 0: the pads turn with the roll about x).
    local = to_gripper_frame(poses[:, 0], contacts)  # (k, 2, 3)
    width = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=1)
    fits = (width > 0) & gripper.between_pads(local.reshape(-1, 3)).reshape(k, 2).all(axis=1)
    free = np.zeros((k, rolls), dtype=bool)
    free[fits] = ~checker.collides(gripper, poses[fits].reshape(-1, 4, 4)).reshape(-1, rolls)
    arc = _free_arc(free)
    # The widest-arc free roll of each pair wins outright when it stays free at the top of the ladder
    # (nothing scores higher), so it is tested first and the ladder runs only where it does not.
    top = np.argmax(np.where(free, arc, -1), axis=1)  # the first roll of the widest arc
    clearance = np.where(free, 0.0, -1.0)
    rows = np.flatnonzero(free.any(axis=1))
    widest = ~checker.collides(gripper, poses[rows, top[rows]], margin=tol.CLEARANCE_LEVELS[-1])
    clearance[rows[widest], top[rows[widest]]] = tol.CLEARANCE_LEVELS[-1]
    rest = np.zeros(k, dtype=bool)
    rest[rows[~widest]] = True
    ladder = free & rest[:, None]
    clearance[ladder] = checker.clearance(gripper, poses[ladder], np.ones(int(ladder.sum()), dtype=bool))
    levels = np.searchsorted(np.array([0.0, *tol.CLEARANCE_LEVELS]), clearance)  # -1 -> 0, 0 -> 0, ...
    score = np.where(free, levels * (rolls + 1) + arc, -1)
    best = np.argmax(score, axis=1)  # first roll wins an exact tie: deterministic
    pick = np.arange(k)
    return PoseChoice(
        poses[pick, best], np.asarray(free.any(axis=1)), clearance[pick, best], free.sum(axis=1)
    )


def _free_arc(free: np.ndarray) -> np.ndarray:
    """(k, r) int for (k, r) bool free rolls: roll steps to the nearest colliding roll (r if none)."""
    k, r = free.shape
    arc = np.where(free, r, 0)
    for d in range(r // 2, 0, -1):
        blocked = ~np.roll(free, d, axis=1) | ~np.roll(free, -d, axis=1)
        arc = np.where(free & blocked, d, arc)
    return arc


def close_on_axes(
    caster: RayCaster, centres: np.ndarray, axes: np.ndarray, half_opening: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Jaws closed along m lines: (m,) bool closed, (m, 3) c1, (m,) int f1, (m, 3) c2, (m,) int f2.

    Jaw 1 starts at centre - half_opening * axis and moves along +axis, jaw 2 from the other end along
    -axis; each stops at the first surface it meets. closed: both met a surface within the opening.
    centres : (m, 3) float grasp centres; axes : (m, 3) float unit closing directions
    """
    centres = np.asanyarray(centres, dtype=np.float64)
    axes = np.asanyarray(axes, dtype=np.float64)
    m = len(centres)
    origins = np.concatenate((centres - half_opening * axes, centres + half_opening * axes))
    directions = np.concatenate((axes, -axes))
    hit, where, face = caster.first_hits(origins, directions)  # one batch: (2m,)
    reach = np.where(hit, np.einsum("md,md->m", np.nan_to_num(where) - origins, directions), np.inf)
    t1, t2 = reach[:m], reach[m:]
    closed = hit[:m] & hit[m:] & (t1 + t2 <= 2 * half_opening)
    c1 = np.where(closed[:, None], where[:m], np.nan)
    c2 = np.where(closed[:, None], where[m:], np.nan)
    return closed, c1, np.where(closed, face[:m], -1), c2, np.where(closed, face[m:], -1)
