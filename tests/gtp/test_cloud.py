"""Partial views: point files and depth images in, the support plane and the object found, grasps that
hold on the full object, and clear refusals of clouds that cannot be used."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh

from gtp.depth_render import (
    DEFAULT_INTRINSICS,
    TABLE_PLANE,
    on_table,
    orbit_camera,
    render_depth,
    standard_view,
)
from gtp.partial import PartialParams, observe, plan_partial_grasps
from gtp.pointfile import (
    CloudError,
    depth_to_points,
    read_cloud,
    read_depth,
    read_png16,
    write_ply_points,
    write_png16,
)
from gtp.poses import CollisionChecker
from gtp.rays import RayCaster
from gtp.robot_grasps import evaluate_poses
from tests.meshes import example_mesh


@pytest.fixture(scope="module")
def can():
    mesh = on_table(trimesh.load(example_mesh("gz_coke_can"), force="mesh"))
    caster = RayCaster(mesh)
    return mesh, caster, standard_view(mesh, 0, caster=caster)


def _pcd(points: np.ndarray, binary: bool) -> bytes:
    head = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n"
    )
    if binary:
        return (head + "DATA binary\n").encode() + points.astype("<f4").tobytes()
    body = "\n".join(" ".join(f"{v:.6f}" for v in p) for p in points)
    return (head + "DATA ascii\n" + body + "\n").encode()


def test_every_point_format_reads_the_same_points() -> None:
    points = np.random.default_rng(0).uniform(-0.2, 0.2, (50, 3)).astype(np.float32).astype(np.float64)
    normals = np.tile([0.0, 0.0, 1.0], (50, 1))
    ascii_ply = (
        "ply\nformat ascii 1.0\nelement vertex 50\nproperty float x\nproperty float y\nproperty float z\n"
    )
    ascii_ply += "end_header\n" + "\n".join(" ".join(f"{v:.7f}" for v in p) for p in points) + "\n"
    buffer = io.BytesIO()
    np.save(buffer, np.concatenate((points, normals), axis=1))
    xyz = "\n".join(" ".join(f"{v:.7f}" for v in p) for p in points).encode()
    files = {
        "binary ply": (write_ply_points(points, normals), "ply"),
        "ascii ply": (ascii_ply.encode(), "ply"),
        "ascii pcd": (_pcd(points, False), "pcd"),
        "binary pcd": (_pcd(points, True), "pcd"),
        "npy (N, 6)": (buffer.getvalue(), "npy"),
        "xyz": (xyz, "xyz"),
    }
    for label, (data, fmt) in files.items():
        read, read_normals = read_cloud(data, fmt)
        assert np.allclose(read, points, atol=1e-6), label
    assert np.allclose(read_cloud(write_ply_points(points, normals), "ply")[1], normals)
    assert read_cloud(files["npy (N, 6)"][0], "npy")[1] is not None


def test_a_depth_png_round_trips_millimetres_and_lands_on_the_table(can) -> None:
    _, _, view = can
    millimetres = np.round(view.depth * 1000).astype(np.uint16)
    assert np.array_equal(read_png16(write_png16(millimetres)), millimetres)
    depth = read_depth(write_png16(millimetres), "png")
    points = depth_to_points(depth, view.intrinsics, view.extrinsics)
    # most of the picture is table: its points are at z = 0 within the noise and the rounding
    assert np.median(np.abs(points[:, 2])) < 0.002


def test_the_table_is_found_and_the_object_stands_on_it(can) -> None:
    mesh, _, view = can
    seen = observe(view.points(), view.viewpoint)
    angle = np.degrees(np.arccos(min(1.0, seen.plane[:3] @ [0.0, 0.0, 1.0])))
    assert angle < 1.0 and abs(seen.plane[3]) < 0.002  # z = 0, normal up (toward the camera)
    # the object's points lie on the true can, none on the table, and they face the camera
    distance = np.abs(trimesh.proximity.signed_distance(mesh, seen.object_points[::7]))
    assert np.percentile(distance, 95) < 0.002
    assert (seen.object_points[:, 2] > 0.005).all()
    assert (np.einsum("ij,ij->i", seen.object_normals, view.viewpoint - seen.object_points) > 0).all()
    assert len(seen.parts) >= 1 and seen.n_observed > 0


def test_the_same_cloud_gives_the_same_plane_and_parts(can) -> None:
    _, _, view = can
    a, b = observe(view.points(), view.viewpoint), observe(view.points(), view.viewpoint)
    assert np.array_equal(a.plane, b.plane)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)


def test_grasps_on_one_view_hold_on_the_full_can(can) -> None:
    mesh, caster, view = can
    seen = observe(view.points(), view.viewpoint)
    plan = plan_partial_grasps(seen, 16, "franka", rng=np.random.default_rng(0))
    poses = plan.result.grasps.pose
    assert len(poses) >= 10
    truth = evaluate_poses(
        mesh, poses, "franka", rng=np.random.default_rng(1), caster=caster,
        checker=CollisionChecker(mesh, TABLE_PLANE),
    )  # fmt: skip
    assert truth.valid.mean() >= 0.8
    assert plan.observed_contacts.any(axis=1).all()  # jaw 1 is always on what the camera saw


def test_of_two_objects_the_larger_is_planned_on_and_the_other_kept_as_an_obstacle() -> None:
    big = trimesh.creation.box((0.06, 0.06, 0.10))
    big.apply_translation([0.0, 0.0, 0.05])
    small = trimesh.creation.box((0.03, 0.03, 0.04))
    small.apply_translation([0.0, 0.12, 0.02])
    scene = trimesh.util.concatenate([big, small])
    view = render_depth(scene, orbit_camera([0.0, 0.05, 0.04], 0.5, 45.0, 10.0), DEFAULT_INTRINSICS)
    seen = observe(view.points(), view.viewpoint)
    assert seen.clusters == 2
    assert np.abs(seen.object_points[:, 1]).max() < 0.04  # the big box's points only
    assert len(seen.obstacle_points) > 0 and seen.obstacle_points[:, 1].min() > 0.09


def test_clouds_that_cannot_be_used_are_refused_with_the_reason(can) -> None:
    _, _, view = can
    points = view.points()
    with pytest.raises(CloudError, match="empty"):
        observe(np.zeros((0, 3)))
    broken = points.copy()
    broken[5, 1] = np.nan
    with pytest.raises(CloudError, match="NaN or Inf"):
        observe(broken, view.viewpoint)
    with pytest.raises(CloudError, match="millimetres"):
        observe(points * 1000, view.viewpoint * 1000)
    with pytest.raises(CloudError, match="limit"):
        observe(points, view.viewpoint, params=PartialParams(max_points=1000))
    table_only = points[points[:, 2] < 0.004]
    with pytest.raises(CloudError, match="nothing stands on the support plane"):
        observe(table_only, view.viewpoint)
    square = io.BytesIO()
    np.save(square, np.zeros((4, 4)))
    with pytest.raises(CloudError, match="shape"):
        read_cloud(square.getvalue(), "npy")
    with pytest.raises(CloudError, match="16-bit"):
        read_depth(b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\x0dIHDR" + bytes(17), "png")
