import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gtp.grasps import plan_part_grasps
from gtp.segmentation import segment_mesh
from gtp.superquadric import Superquadric
from gtp.transfer import transfer_grasps

from .test_grasps import independent_check


def rigid(seed):
    motion = np.eye(4)
    motion[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    motion[:3, 3] = np.random.default_rng(seed).uniform(-0.5, 0.5, 3)
    return motion


def moved_superquadric(sq, motion):
    return Superquadric(
        sq.shape, sq.scale, motion[:3, :3] @ sq.rotation, motion[:3, :3] @ sq.translation + motion[:3, 3]
    )


@pytest.fixture(scope="module")
def stored(catalog):
    obj = catalog["bottle"]
    seg = segment_mesh(obj.mesh, seed=0)
    grasps = plan_part_grasps(obj.mesh, seg.face_labels, 32, rng=np.random.default_rng(0))
    return obj, seg, grasps


def test_grasps_carried_onto_a_moved_copy_land_on_it(stored):
    obj, seg, grasps = stored
    motion = rigid(4)
    query = obj.mesh.copy()
    query.apply_transform(motion)
    for part, part_grasps in zip(seg.parts, grasps, strict=True):
        target = moved_superquadric(part.superquadric, motion)
        result = transfer_grasps(part.superquadric, part_grasps, target, query, part.face_indices)
        assert result.attempted == len(part_grasps)
        assert result.valid == len(result.grasps) == len(result.source_index)
        assert result.valid / result.attempted >= 0.9
        g = result.grasps
        independent_check(query, g.contacts, g.normals, g.quality, 0.085, 0.5)
        # Each landed grasp is its source grasp moved.
        src = part_grasps.contacts[result.source_index] @ motion[:3, :3].T + motion[:3, 3]
        assert np.abs(g.contacts - src).max() < 1e-6


def test_a_target_frame_far_from_the_part_transfers_nothing(stored):
    obj, seg, grasps = stored
    part = seg.parts[0]
    far = Superquadric(
        part.superquadric.shape,
        part.superquadric.scale,
        part.superquadric.rotation,
        part.superquadric.translation + [5.0, 0, 0],
    )
    result = transfer_grasps(part.superquadric, grasps[0], far, obj.mesh, part.face_indices)
    assert result.attempted == len(grasps[0]) and result.valid == 0 and len(result.grasps) == 0


def test_unknown_method_is_refused(stored):
    obj, seg, grasps = stored
    part = seg.parts[0]
    with pytest.raises(ValueError, match="method must be one of"):
        transfer_grasps(
            part.superquadric, grasps[0], part.superquadric, obj.mesh, part.face_indices, method="x"
        )


def test_gtp_method_lands_on_a_moved_copy(stored):
    obj, seg, grasps = stored
    motion = rigid(9)
    query = obj.mesh.copy()
    query.apply_transform(motion)
    for part, part_grasps in zip(seg.parts, grasps, strict=True):
        target = moved_superquadric(part.superquadric, motion)
        moved_points = part.points @ motion[:3, :3].T + motion[:3, 3]
        result = transfer_grasps(
            part.superquadric,
            part_grasps,
            target,
            query,
            part.face_indices,
            method="gtp",
            source_points=part.points,
            target_points=moved_points,
        )
        assert result.attempted == len(part_grasps) and result.valid == len(result.grasps)
        assert result.valid / result.attempted >= 0.95
        g = result.grasps
        independent_check(query, g.contacts, g.normals, g.quality, 0.085, 0.5)
        # Each landed grasp stays near its source grasp moved (it may be re-aimed a little).
        src = part_grasps.contacts[result.source_index] @ motion[:3, :3].T + motion[:3, 3]
        assert np.median(np.linalg.norm(g.contacts.mean(axis=1) - src.mean(axis=1), axis=1)) < 0.005


def test_gtp_method_carries_a_wide_cylinders_grasps_onto_a_narrow_one():
    import trimesh

    from gtp.grasps import plan_grasps

    wide = trimesh.creation.cylinder(radius=0.03, height=0.12, sections=48)
    narrow = trimesh.creation.cylinder(radius=0.008, height=0.10, sections=48)
    narrow.apply_transform(rigid(2))
    seg_wide, seg_narrow = segment_mesh(wide, seed=0), segment_mesh(narrow, seed=0)
    assert len(seg_wide.parts) == 1 and len(seg_narrow.parts) == 1
    source, target = seg_wide.parts[0], seg_narrow.parts[0]
    grasps = plan_grasps(wide, 40, rng=np.random.default_rng(0)).grasps
    results = {
        method: transfer_grasps(
            source.superquadric,
            grasps,
            target.superquadric,
            narrow,
            target.face_indices,
            method=method,
            source_points=source.points,
            target_points=target.points,
        )
        for method in ("paper", "gtp")
    }
    ours = results["gtp"]
    assert ours.valid / ours.attempted >= 0.9
    assert ours.valid > results["paper"].valid
    independent_check(narrow, ours.grasps.contacts, ours.grasps.normals, ours.grasps.quality, 0.085, 0.5)
    # Grasps across the wide body (6 cm) become grasps across the narrow one (1.6 cm), or along it.
    assert np.all(ours.grasps.width <= 0.10 + 1e-9)


def test_gtp_method_needs_the_parts_surface_samples(stored):
    obj, seg, grasps = stored
    part = seg.parts[0]
    with pytest.raises(ValueError, match="needs source_points and target_points"):
        transfer_grasps(
            part.superquadric, grasps[0], part.superquadric, obj.mesh, part.face_indices, method="gtp"
        )
