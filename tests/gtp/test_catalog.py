import numpy as np

from gtp.catalog import demo_catalog


def test_the_seven_study_objects_are_watertight_and_real_sized():
    objects = demo_catalog()
    assert [o.name for o in objects] == [
        "bottle",
        "door handle extender",
        "lightbulb",
        "mug",
        "ring torus",
        "ring band",
        "screwdriver",
    ]
    for obj in objects:
        assert obj.mesh.is_watertight and obj.mesh.volume > 0, obj.name
        assert 0.01 <= obj.mesh.extents.max() <= 0.30, obj.name
        assert obj.face_labels.shape == (len(obj.mesh.faces),)
        assert set(np.unique(obj.face_labels)) == set(range(len(obj.part_names))), obj.name


def test_the_catalog_is_the_same_every_time():
    a, b = demo_catalog(), demo_catalog()
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.mesh.vertices, y.mesh.vertices) and np.array_equal(x.mesh.faces, y.mesh.faces)
