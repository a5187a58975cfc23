"""Fingerprint of transfer output: a hash that changes when any transferred number changes.

A speed change that is meant to leave the algorithm alone must leave this hash alone. It loads the demo
catalog into a fresh SQLite file, transfers three meshes of examples/meshes with both methods (each with
its own object excluded: none of them is in the catalog), and hashes at full precision each answer's
segmentation labels, match scores, contacts, poses, robust qualities, predicted successes, fidelities and
counts.

    .venv/bin/python bench/fingerprint.py            # one line per transfer, then the overall hash
    .venv/bin/python bench/fingerprint.py --save before.npz      # also keep every hashed array
    .venv/bin/python bench/fingerprint.py --compare before.npz   # and say how far each one moved

--compare is for a change that is exact in its arithmetic but not in its rounding (a compiled loop
in place of numpy calls): it prints, per transfer, whether the discrete outputs (labels, matched part
ids, source grasp ids, origins, counts) are equal and the largest difference of each float array.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import parser, skip

# Hashes recorded before the meshes moved into the repository came from wt_nut_screwdriver, objsim_mug
# and objsim_waterbottle; compare a hash only with one taken by the same version of this list.
MESHES = ("wt_nut_screwdriver.ply", "gz_coke_can.ply", "wt_rubber_mallet.ply")


DISCRETE = ("labels", "matched_parts", "source_grasp_id", "origin", "counts")


def _arrays(outcome) -> dict[str, np.ndarray]:  # outcome: gtp.outcome.TransferOutcome
    """Every hashed output of one transfer, by name."""
    matches = [m for ms in outcome.matches for m in ms]
    counts = (outcome.attempted, outcome.valid, outcome.faithful, outcome.collision_rejected)
    return {
        "labels": np.asarray(outcome.segmentation.face_labels),
        "matched_parts": np.array([m.part_id for m in matches]),
        "match_scores": np.array([(m.distance, m.size_ratio) for m in matches], dtype=float),
        "contacts": outcome.grasps.contacts, "quality": outcome.grasps.quality, "pose": outcome.pose,
        "robust_quality": outcome.robust_quality,
        "predicted_success": outcome.predicted_success, "turn_deg": outcome.turn_deg,
        "shift_m": outcome.shift_m, "source_grasp_id": outcome.source_grasp_id, "origin": outcome.origin,
        "counts": np.array([*counts, outcome.jaw_rejected]),
    }  # fmt: skip


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name, array in arrays.items():
        h.update(name.encode())
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()[:16]


def _moved(now: dict[str, np.ndarray], before: np.lib.npyio.NpzFile, key: str) -> str:
    """One line: discrete outputs equal or not, and the largest change of each float output."""
    notes = []
    for name, array in now.items():
        old = before[f"{key}/{name}"]
        if array.shape != old.shape:
            notes.append(f"{name} shape {old.shape} -> {array.shape}")
        elif name in DISCRETE:
            if not np.array_equal(array, old):
                notes.append(f"{name} DIFFER")
        elif array.size:
            notes.append(f"{name} {np.nanmax(np.abs(array.astype(float) - old.astype(float))):.1e}")
    discrete_equal = not any("DIFFER" in n or "shape" in n for n in notes)
    return f"discrete {'equal' if discrete_equal else 'DIFFER'}; max change " + ", ".join(notes)


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--save", default=None, help="write every hashed array to this .npz")
    p.add_argument("--compare", default=None, help="an .npz of --save to compare against")
    args = p.parse_args()
    paths = [args.meshes / name for name in MESHES]
    if not all(p.exists() for p in paths):
        skip("the fingerprint meshes", args.meshes)
        return 0

    from gtp.pipeline import TransferRequest
    from service.app.transfers import transfer_mesh
    from service.app.usecases import Service, load_demo, read_mesh
    from service.settings import Settings
    from service.store.migrate import upgrade

    overall = hashlib.sha256()
    saved: dict[str, np.ndarray] = {}
    before = np.load(args.compare) if args.compare else None
    with tempfile.TemporaryDirectory() as folder:
        url = f"sqlite:///{folder}/fingerprint.db"
        upgrade(url)
        service = Service.from_settings(Settings(database_url=url))
        load_demo(service)
        for path in paths:
            mesh = read_mesh(service, path.read_bytes(), "ply").mesh
            for method in ("gtp", "paper"):
                arrays = _arrays(transfer_mesh(service, mesh, TransferRequest(method=method)))
                digest = _digest(arrays)
                overall.update(digest.encode())
                key = f"{path.stem}/{method}"
                saved.update({f"{key}/{name}": array for name, array in arrays.items()})
                moved = "" if before is None else " | " + _moved(arrays, before, key)
                print(f"{path.stem:>22} {method:>5}: {digest}{moved}")
        service.close()
    if args.save:
        np.savez(args.save, **saved)
    print(f"fingerprint {overall.hexdigest()[:16]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
