"""Part similarity: ranking 100,000 stored parts by Hamming distance of occupancy bits, and bit cost.

2,000 random superquadrics get real occupancy bits (gtp.similarity.occupancy_bits); they are tiled to
--stored rows, each copy after the first with a few random bits flipped, so the rows are distinct.
rank_parts(query_bits, stored_bits, top_k=3) is timed --repeat times on fresh queries (target <= 50 ms
median for 100,000 rows); occupancy_bits is timed per part. The ranking is checked against a plain
bits_distance scan.

    .venv/bin/python bench/bench_similarity.py [--stored 100000] [--repeat 20]
"""

from __future__ import annotations

import statistics
import time

import _common  # noqa: F401  (first: it imports gtp before numpy)
import numpy as np
from _common import header, load_line, parser, table, verdict
from scipy.spatial.transform import Rotation

from gtp.similarity import N_BYTES, N_POINTS, bits_distance, occupancy_bits, rank_parts
from gtp.superquadric import Superquadric

SEED = 20240603
N_REAL = 2000
FLIPS = 8  # bits flipped per tiled copy


def random_superquadric(rng: np.random.Generator) -> Superquadric:
    return Superquadric(
        shape=rng.uniform(0.1, 1.0, size=2),
        scale=rng.uniform(0.01, 0.15, size=3),
        rotation=Rotation.random(random_state=rng).as_matrix(),
        translation=rng.uniform(-0.5, 0.5, size=3),
    )


def stored_rows(real: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    reps = -(-n // len(real))
    stored = np.tile(real, (reps, 1))[:n].copy()
    copies = np.arange(len(real), n)
    flat = stored.reshape(-1)
    bits = rng.integers(0, N_POINTS, size=(len(copies), FLIPS))
    byte = copies[:, None] * N_BYTES + bits // 8
    mask = (1 << (7 - bits % 8)).astype(np.uint8)
    np.bitwise_xor.at(flat, byte.ravel(), mask.ravel())
    return stored


def main() -> int:
    p = parser(__doc__)
    p.add_argument("--stored", type=int, default=100_000)
    p.add_argument("--repeat", type=int, default=20)
    args = p.parse_args()
    header(f"similarity: rank_parts top 3 of {args.stored:,} stored parts, {N_POINTS} bits each")
    rng = np.random.default_rng(SEED)

    parts = [random_superquadric(rng) for _ in range(N_REAL)]
    occupancy_bits(parts[0])  # warm-up
    per_part = []
    real = np.empty((N_REAL, N_BYTES), dtype=np.uint8)
    for i, sq in enumerate(parts):
        start = time.perf_counter()
        real[i] = occupancy_bits(sq)
        per_part.append(time.perf_counter() - start)
    stored = stored_rows(real, args.stored, rng)
    distinct = len(np.unique(stored, axis=0))

    queries = [occupancy_bits(random_superquadric(rng)) for _ in range(args.repeat)]
    rank_parts(queries[0], stored, top_k=3)  # warm-up
    times, mismatches = [], 0
    for query in queries:
        start = time.perf_counter()
        index, dist = rank_parts(query, stored, top_k=3)
        times.append(time.perf_counter() - start)
        check = bits_distance(stored, query)
        expected = np.lexsort((np.arange(len(check)), check))[:3]
        mismatches += int(not (np.array_equal(index, expected) and np.allclose(dist, check[expected])))

    med = statistics.median(times)
    print()
    table(
        [
            [
                "rank_parts, top 3",
                f"{args.stored:,}",
                f"{med * 1e3:.2f}",
                f"{min(times) * 1e3:.2f}",
                f"{max(times) * 1e3:.2f}",
                str(args.repeat),
            ],
            [
                "occupancy_bits, one part",
                "1",
                f"{statistics.median(per_part) * 1e3:.3f}",
                f"{min(per_part) * 1e3:.3f}",
                f"{max(per_part) * 1e3:.3f}",
                str(N_REAL),
            ],
        ],
        ["operation", "rows", "ms median", "ms min", "ms max", "runs"],
    )
    print()
    print(
        f"stored rows: {args.stored:,} ({distinct:,} distinct; {stored.nbytes / 2**20:.1f} MiB); "
        f"rankings differing from a plain scan: {mismatches} of {args.repeat}"
    )
    print(
        f"target: rank {args.stored:,} parts median {med * 1e3:.2f} ms <= 50 ms "
        f"{verdict(med, 0.05, at_most=True)}"
    )
    print(load_line("load at end"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
