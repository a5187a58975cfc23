import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from gtp.fitting import fit_superquadric, radial_errors
from gtp.segmentation import SegmentParams, score_segmentation, segment_mesh

COMPOSITES = ["lightbulb", "screwdriver", "bottle", "mug"]


@pytest.fixture(scope="module")
def composite_scores(catalog):
    scores = {}
    for name in COMPOSITES:
        obj = catalog[name]
        seg = segment_mesh(obj.mesh, seed=0)
        scores[name] = score_segmentation(seg.face_labels, obj.face_labels)[0]
    return scores


def test_composites_are_cut_into_their_parts(composite_scores):
    # Issue 2: mean per-part IoU over the composite test objects of at least 0.7.
    assert np.mean(list(composite_scores.values())) >= 0.7, composite_scores
    assert composite_scores["lightbulb"] >= 0.8, "bulb and base"
    assert composite_scores["screwdriver"] >= 0.8, "handle, ferrule and shank"


def test_labels_cover_every_face_and_parts_partition_them(catalog):
    obj = catalog["mug"]
    seg = segment_mesh(obj.mesh, seed=0)
    f = len(obj.mesh.faces)
    assert seg.face_labels.shape == (f,)
    assert set(np.unique(seg.face_labels)) == set(range(len(seg.parts)))
    counted = np.concatenate([p.face_indices for p in seg.parts])
    assert np.array_equal(np.sort(counted), np.arange(f))
    for index, part in enumerate(seg.parts):
        assert part.index == index and part.n_faces > 0
        assert part.superquadric.volume > 0


def test_moving_the_object_moves_its_parts(catalog):
    obj = catalog["lightbulb"]
    motion = np.eye(4)
    motion[:3, :3] = Rotation.from_euler("xyz", [0.4, -1.1, 2.0]).as_matrix()
    motion[:3, 3] = [0.3, -0.2, 1.0]
    moved = obj.mesh.copy()
    moved.apply_transform(motion)
    seg = segment_mesh(moved, seed=0)
    assert score_segmentation(seg.face_labels, obj.face_labels)[0] >= 0.8


def test_the_studys_settings_shatter_the_bulb(catalog, composite_scores):
    """The study's split-merge (centroid cut, volume-only merge, all pairs) still finds the bottle's
    body, shoulder and neck, in more pieces than it has; on the lightbulb it leaves a dozen pieces where
    gtp's defaults find bulb and base."""
    study = SegmentParams(split_positions=1, merge_rule="volume", neighbours="all")
    bottle = catalog["bottle"]
    seg = segment_mesh(bottle.mesh, seed=0, params=study)
    assert seg.face_labels.shape == (len(bottle.mesh.faces),) and len(seg.parts) > 3
    assert min(score_segmentation(seg.face_labels, bottle.face_labels)[1]) >= 0.7
    bulb = catalog["lightbulb"]
    seg = segment_mesh(bulb.mesh, seed=0, params=study)
    study_score = score_segmentation(seg.face_labels, bulb.face_labels)[0]
    assert len(seg.parts) > 2
    assert composite_scores["lightbulb"] >= study_score + 0.3


def _copies(mesh: trimesh.Trimesh) -> list[tuple[str, trimesh.Trimesh, np.ndarray]]:
    """(what, copy, the original face of each copy face): the same surface in another file."""
    rng = np.random.default_rng(7)
    faces, vertices = np.asarray(mesh.faces), np.asarray(mesh.vertices)
    face_order, vertex_order = rng.permutation(len(faces)), rng.permutation(len(vertices))
    renumber = np.argsort(vertex_order)
    shuffled = trimesh.Trimesh(vertices[vertex_order], renumber[faces[face_order]], process=False)
    turn = Rotation.from_euler("xyz", [0.7, -0.4, 2.2]).as_matrix()
    moved = trimesh.Trimesh(vertices @ turn.T + [0.5, -1.0, 0.25], faces, process=False)
    split_v, split_f = trimesh.remesh.subdivide(vertices, faces)
    split = trimesh.Trimesh(split_v, split_f, process=False)
    return [
        ("shuffled", shuffled, face_order),
        ("moved", moved, np.arange(len(faces))),
        ("split in four", split, np.repeat(np.arange(len(faces)), 4)),
    ]


@pytest.mark.parametrize("name", ["screwdriver", "mug"])
def test_the_cut_is_the_surfaces_whatever_the_file_pose_triangulation_and_seed(catalog, name):
    mesh = catalog[name].mesh
    original = segment_mesh(mesh, seed=0)
    assert np.array_equal(segment_mesh(mesh, seed=5).face_labels, original.face_labels)
    for what, copy, parent in _copies(mesh):
        seg = segment_mesh(copy, seed=3)
        assert len(seg.parts) == len(original.parts), what
        # Faces of the copy labelled as the original face they came from (up to the parts' numbering).
        agreement = score_segmentation(seg.face_labels, original.face_labels[parent], copy.area_faces)[0]
        assert agreement >= 0.95, (what, agreement)


def test_score_matches_parts_one_to_one():
    truth = np.array([0, 0, 0, 1, 1, 1])
    assert score_segmentation(np.array([5, 5, 5, 2, 2, 2]), truth)[0] == 1.0
    # One predicted part covering everything matches one true part: IoU 0.5 and 0 for the other.
    mean, per = score_segmentation(np.zeros(6, dtype=int), truth)
    assert mean == 0.25 and sorted(per) == [0.0, 0.5]


def test_a_real_screwdriver_splits_into_handle_and_shaft(real_mesh):
    from .conftest import MESHES

    mesh = real_mesh("wt_nut_screwdriver")
    truth = np.load(MESHES / "parts" / "wt_nut_screwdriver.face_labels.npy")
    seg = segment_mesh(mesh, seed=0)
    assert score_segmentation(seg.face_labels, truth)[0] >= 0.8


def test_a_mesh_in_several_pieces_is_cut_into_parts_that_fit_better_than_one(real_mesh):
    mesh: trimesh.Trimesh = real_mesh("gz_door_handle")  # 650 faces in 4 pieces, not watertight
    seg = segment_mesh(mesh, seed=0)
    assert len(seg.face_labels) == len(mesh.faces)
    assert np.array_equal(
        np.sort(np.concatenate([p.face_indices for p in seg.parts])), np.arange(len(mesh.faces))
    )
    assert len(seg.parts) >= 2 and all(p.n_faces > 0 for p in seg.parts)
    # Each part's superquadric explains its own points far better than one superquadric explains the
    # whole handle (measured: parts 0.0005-0.021 of the diagonal, the whole 0.053).
    whole = fit_superquadric(np.concatenate([p.points for p in seg.parts])[::5]).error
    errors = np.array([radial_errors(p.superquadric, p.points).mean() for p in seg.parts])
    counts = np.array([len(p.points) for p in seg.parts])
    assert np.all(errors <= 0.6 * whole), errors / whole
    assert (errors * counts).sum() / counts.sum() <= 0.4 * whole


def test_batched_and_reused_fits_give_the_parts_of_fitting_one_by_one(catalog, monkeypatch):
    # Segmentation batches its fits and reuses the fit of an index set it has fitted before; neither
    # may change a part: fitting every set alone, afresh, must give the same labels and solids.
    import gtp.segmentation as segmentation
    from gtp.fitting import fit_superquadric

    mesh = catalog["screwdriver"].mesh
    batched = segment_mesh(mesh, seed=1)
    calls: list[int] = []

    def one_by_one(point_sets, *, retry_poor):
        calls.append(len(point_sets))
        return [fit_superquadric(points, retry_poor=retry_poor) for points in point_sets]

    monkeypatch.setattr(segmentation, "fit_superquadrics", one_by_one)
    monkeypatch.setattr(segmentation._Segmenter, "fit_drawn", _fit_drawn_without_reuse)
    alone = segment_mesh(mesh, seed=1)
    assert calls and max(calls) > 1, "the batched path was not exercised"
    assert np.array_equal(batched.face_labels, alone.face_labels)
    assert (batched.n_leaves, batched.merges) == (alone.n_leaves, alone.merges)
    for a, b in zip(batched.parts, alone.parts, strict=True):
        assert np.array_equal(a.points, b.points)
        for name in ("shape", "scale", "rotation", "translation"):
            assert np.allclose(
                getattr(a.superquadric, name), getattr(b.superquadric, name), rtol=1e-9, atol=1e-12
            )


def _fit_drawn_without_reuse(self, drawn):
    import gtp.segmentation as segmentation

    return segmentation.fit_superquadrics([self.points[members] for members in drawn], retry_poor=False)


@pytest.mark.parametrize("name", ["bottle", "ring torus", "ring band"])
def test_faces_and_vertices_in_another_order_give_the_very_same_parts(catalog, name):
    """Objects whose cut is close to a tie (a torus, a band of twelve arcs, a bottle) are cut the same
    way, to the bit, whatever the order of the file's faces and vertices."""
    mesh = catalog[name].mesh
    original = segment_mesh(mesh)
    _, shuffled, parent = _copies(mesh)[0]
    seg = segment_mesh(shuffled)
    assert len(seg.parts) == len(original.parts)
    assert score_segmentation(seg.face_labels, original.face_labels[parent])[0] == 1.0
    for a, b in zip(seg.parts, original.parts, strict=True):
        np.testing.assert_array_equal(a.superquadric.scale, b.superquadric.scale)
