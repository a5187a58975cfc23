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
