"""Same input and seed, same parts and grasps (STYLE.md habit 5)."""

import numpy as np

from gtp.grasps import plan_grasps, plan_part_grasps
from gtp.segmentation import segment_mesh

# Cross-machine reproducibility holds to about 1e-8: BLAS builds sum in different orders.
CLOSE = {"rtol": 1e-8, "atol": 1e-10}


def assert_same_grasps(a, b):
    assert len(a) == len(b) > 0
    assert np.array_equal(a.faces, b.faces)
    assert np.allclose(a.contacts, b.contacts, **CLOSE)
    assert np.allclose(a.normals, b.normals, **CLOSE)
    assert np.allclose(a.quality, b.quality, **CLOSE)


def test_same_mesh_and_seed_give_the_same_parts_and_grasps(catalog):
    """Two runs on the same mesh with the same seed give the same parts (face labels, superquadrics,
    surface samples) and the same grasps, per part and on the whole mesh.

    Floating-point values are compared with a tolerance (rtol 1e-8, atol 1e-10), not exactly: on one
    machine the runs agree bit for bit, but across machines reproducibility holds to about 1e-8,
    because BLAS builds differ in floating-point summation order. Labels and face indices are
    integer decisions and must agree exactly.
    """
    mesh = catalog["screwdriver"].mesh
    first, second = segment_mesh(mesh, seed=3), segment_mesh(mesh, seed=3)
    assert np.array_equal(first.face_labels, second.face_labels)
    assert len(first.parts) == len(second.parts) >= 2
    for a, b in zip(first.parts, second.parts, strict=True):
        assert np.array_equal(a.face_indices, b.face_indices)
        assert np.allclose(a.points, b.points, **CLOSE)
        for field in ("shape", "scale", "rotation", "translation"):
            assert np.allclose(getattr(a.superquadric, field), getattr(b.superquadric, field), **CLOSE)
        assert np.isclose(a.error, b.error, **CLOSE)

    per_part = [plan_part_grasps(mesh, first.face_labels, 8, rng=np.random.default_rng(5)) for _ in range(2)]
    for a, b in zip(*per_part, strict=True):
        assert_same_grasps(a, b)
    whole = [plan_grasps(mesh, 20, rng=np.random.default_rng(5)).grasps for _ in range(2)]
    assert_same_grasps(*whole)


def test_a_different_seed_gives_different_grasps(catalog):
    """The seed is what fixes the draw: the comparison above is not blind."""
    mesh = catalog["screwdriver"].mesh
    a = plan_grasps(mesh, 20, rng=np.random.default_rng(5)).grasps
    b = plan_grasps(mesh, 20, rng=np.random.default_rng(6)).grasps
    assert not np.allclose(a.contacts, b.contacts, **CLOSE)


def test_importing_gtp_first_keeps_numpy_off_its_avx512_loops():
    """numpy's AVX-512 float64 loops (power, arctan2, exp, log, ...) round otherwise than the loops of
    every other x86-64 machine; gtp, imported before numpy, turns them off so a mesh and seed give the
    same parts on any machine. A user's own NPY_DISABLE_CPU_FEATURES entries are kept."""
    import subprocess
    import sys

    code = (
        "import os, gtp, numpy\n"
        "from numpy.lib.introspect import opt_func_info\n"
        "print(os.environ['NPY_DISABLE_CPU_FEATURES'])\n"
        "print(opt_func_info(func_name='^power$', signature='float64')['power']['ddd']['current'])\n"
    )
    env = {"PATH": "/usr/bin:/bin", "NPY_DISABLE_CPU_FEATURES": "X86_V3"}
    out = subprocess.run([sys.executable, "-W", "error", "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    disabled, power_loop = out.stdout.split("\n")[:2]
    assert disabled.split() == ["X86_V3", "X86_V4", "AVX512_ICL", "AVX512_SPR"]
    assert "X86_V4" not in power_loop
