"""The hand's sweep grid is built once and kept on disk: a later process reads it instead of building it
again (seconds for the presets), reads exactly what was built, and rebuilds a damaged or stale file."""

from __future__ import annotations

import numpy as np
import pytest

from gtp import sweep
from gtp.gripper import Gripper
from gtp.hand import box_hand

SMALL = Gripper(
    name="cache-test",
    max_opening=0.04,
    finger_thickness=0.01,
    finger_width=0.015,
    finger_z=(0.03, 0.06),
    palm_min=(-0.035, -0.015, 0.0),
    palm_max=(0.035, 0.015, 0.03),
    centre_depth=0.05,
)


def same(a: sweep.SweepGrid, b: sweep.SweepGrid) -> bool:
    arrays = ("qs", "low", "first", "last", "centre", "coarse_first", "coarse_last")
    hulls = all(
        np.array_equal(x, y)
        for gx, gy in zip(a.hulls, b.hulls, strict=True)
        for x, y in zip(gx, gy, strict=True)
    )
    return (
        all(np.array_equal(getattr(a, k), getattr(b, k)) for k in arrays) and a.radius == b.radius and hulls
    )


def test_a_built_grid_is_kept_and_read_back_bit_for_bit(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GTP_GRID_CACHE", str(tmp_path))
    hand = box_hand(SMALL)
    sweep.sweep_grid.cache_clear()
    built = sweep.sweep_grid(hand)
    files = list(tmp_path.glob("sweep-grid-*.npz"))
    assert len(files) == 1
    sweep.sweep_grid.cache_clear()  # as a new process would
    read = sweep.sweep_grid(hand)
    assert read is not built and same(read, built)
    # another hand gets a file of its own
    sweep.sweep_grid(box_hand(SMALL.with_opening(0.03)))
    assert len(list(tmp_path.glob("sweep-grid-*.npz"))) == 2
    # a damaged file is built again and replaced
    files[0].write_bytes(b"not a grid")
    sweep.sweep_grid.cache_clear()
    again = sweep.sweep_grid(hand)
    assert same(again, built) and files[0].stat().st_size > 1000
    sweep.sweep_grid.cache_clear()


def test_no_cache_folder_builds_every_time(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GTP_GRID_CACHE", "")
    assert sweep.grid_cache_dir() is None
    sweep.sweep_grid.cache_clear()
    assert sweep.sweep_grid(box_hand(SMALL)).first.shape[0] == 5
    sweep.sweep_grid.cache_clear()
