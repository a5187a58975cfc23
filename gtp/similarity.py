"""Part similarity: Monte-Carlo volume of the symmetric difference of normalised superquadrics.

Each part's pose is removed and its scales divided by its largest scale, so every solid fits the cube
[-1, 1]^3. One fixed set of points in that cube (the same for every part, on every machine) is tested
for inside/outside; a part's occupancy is stored as packed bits, and the distance between two parts is
the fraction of points inside exactly one of them: a Hamming distance, so ranking N stored parts is one
XOR-and-popcount scan.
"""

from __future__ import annotations

import numpy as np

from gtp import tol
from gtp.superquadric import Superquadric, inside_outside_local

N_POINTS = 4096
N_BYTES = N_POINTS // 8
_POINTS_SEED = 20240611


def _make_points() -> np.ndarray:
    # A fixed generator and seed: the same (N_POINTS, 3) points on every machine and every run.
    return np.random.Generator(np.random.PCG64(_POINTS_SEED)).uniform(-1.0, 1.0, size=(N_POINTS, 3))


OCCUPANCY_POINTS = _make_points()
OCCUPANCY_POINTS.setflags(write=False)


def normalised_axes(sq: Superquadric) -> tuple[np.ndarray, np.ndarray]:
    """(3,) float scales divided by the largest, and (3,) int cube axis for each part axis.

    The part's axes are laid along the cube's axes by decreasing scale; among equal scales the order
    is that of the canonical form, so relabelled descriptions of one solid give the same layout.
    """
    canon = sq.canonical()
    scale = canon.scale / canon.scale.max()
    order = np.argsort(-scale, kind="stable")  # order[j] = part axis laid along cube axis j
    cube_axis = np.empty(3, dtype=np.int64)
    cube_axis[order] = np.arange(3)
    return scale, cube_axis


def occupancy_bits(sq: Superquadric) -> np.ndarray:
    """(N_BYTES,) uint8 packed inside/outside bits of the normalised solid at OCCUPANCY_POINTS."""
    scale, cube_axis = normalised_axes(sq)
    local = OCCUPANCY_POINTS[:, cube_axis]  # (N_POINTS, 3) in the part's own axes
    inside = inside_outside_local(local, sq.shape, scale) < 1.0
    return np.packbits(inside)


def bits_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Fraction of the fixed points inside exactly one solid, for (..., N_BYTES) uint8 bit arrays."""
    return np.bitwise_count(np.bitwise_xor(a, b)).sum(axis=-1) / N_POINTS


def part_distance(a: Superquadric, b: Superquadric) -> float:
    """Volume-difference distance in [0, 1] between two parts, pose and size removed."""
    return float(bits_distance(occupancy_bits(a), occupancy_bits(b)))


# Rows scanned per block: the block's temporaries (SCAN_BLOCK x N_BYTES) stay in cache, where one
# XOR over the whole table would allocate (and stream through) two table-sized arrays.
SCAN_BLOCK = 4096
# From PREFILTER_MIN stored parts on, ranking first counts the differing bits of the first
# PREFIX_BYTES bytes only (a lower bound of the full count), and counts all bits only for the rows
# that lower bound cannot rule out: a quarter of the memory traffic, the same answer.
PREFILTER_MIN = 65_536
PREFIX_BYTES = 128
PREFILTER_PROBE = 256


def hamming_counts(query: np.ndarray, stored: np.ndarray) -> np.ndarray:
    """(N,) int64 differing bits between a (B,) uint8 query and each row of (N, B) uint8 stored.

    B % 64 == 0 (whole 8-byte words of popcounts); rows may be strided, as a prefix of a wider table.
    """
    q = query.view(np.uint64)  # 64 bits at a time
    table = stored.view(np.uint64)  # (N, B / 8)
    counts = np.empty(len(table), dtype=np.int64)
    block = np.empty((min(SCAN_BLOCK, len(table)), table.shape[1]), dtype=np.uint64)
    ones = np.empty(block.shape, dtype=np.uint8)
    for start in range(0, len(table), SCAN_BLOCK):
        rows = table[start : start + SCAN_BLOCK]
        out, bits = block[: len(rows)], ones[: len(rows)]
        np.bitwise_xor(rows, q, out=out)
        np.bitwise_count(out, out=bits)  # (b, B / 8) uint8, each <= 64
        counts[start : start + len(rows)] = _row_sums(bits)
    return counts


_EVEN_BYTES = np.uint64(0x00FF00FF00FF00FF)
_LANES = np.uint64(0x0001000100010001)


def _row_sums(small: np.ndarray) -> np.ndarray:
    """(b,) int64 row sums of (b, w) uint8 values <= 64, w % 8 == 0, w <= 1024, in 16-bit lanes.

    numpy's axis reduction pays per row; this adds whole columns of 8-byte words instead.
    """
    words = small.view(np.uint64)  # (b, w / 8), 8 byte lanes each
    lanes = (words & _EVEN_BYTES) + ((words >> np.uint64(8)) & _EVEN_BYTES)  # 4 lanes of 16 bits, <= 128
    total = lanes[:, 0].copy()
    for j in range(1, lanes.shape[1]):
        total += lanes[:, j]
    return ((total * _LANES) >> np.uint64(48)).astype(np.int64)  # the top lane holds the 4 lanes' sum


def rank_parts(
    query_bits: np.ndarray, stored_bits: np.ndarray, top_k: int, exclude: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(t,) int indices of the t = min(top_k, N - excluded) nearest stored parts and (t,) float distances.

    query_bits  : (N_BYTES,) uint8
    stored_bits : (N, N_BYTES) uint8, scanned in place (never copied)
    exclude     : optional (N,) bool rows never returned (e.g. the parts of left-out objects)
    Ties are broken by index, so the ranking is deterministic.
    """
    query = np.ascontiguousarray(query_bits, dtype=np.uint8)
    stored = np.ascontiguousarray(stored_bits, dtype=np.uint8)
    if stored.ndim != 2 or stored.shape[1] != N_BYTES or query.shape != (N_BYTES,):
        raise ValueError(
            f"expected query (N_BYTES,) and stored (N, N_BYTES) with N_BYTES={N_BYTES}, "
            f"got {query.shape} and {stored.shape}"
        )
    n = len(stored)
    excluded = np.zeros(n, dtype=bool) if exclude is None else np.asarray(exclude, dtype=bool)
    t = min(int(top_k), n - int(np.count_nonzero(excluded)))
    if t <= 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    rows = _rows_in_reach(query, stored, t, excluded)
    counts = hamming_counts(query, stored if rows is None else stored[rows])
    rows = np.arange(n) if rows is None else rows
    counts[excluded[rows]] = N_POINTS + 1  # beyond any real distance
    if t < len(rows):
        candidates = np.argpartition(counts, t - 1)[:t]
        # Include every row tied with the t-th count so tie-breaking by index is exact.
        candidates = np.flatnonzero(counts <= counts[candidates].max())
    else:
        candidates = np.arange(len(rows))
    chosen = candidates[np.lexsort((rows[candidates], counts[candidates]))[:t]]
    return rows[chosen].astype(np.int64), counts[chosen] / N_POINTS


def _rows_in_reach(query: np.ndarray, stored: np.ndarray, t: int, excluded: np.ndarray) -> np.ndarray | None:
    """(r,) int rows that can be among the t nearest, from the bits' prefix; None: count every row.

    The count over the prefix never exceeds the full count. The t-th smallest full count among the
    PREFILTER_PROBE rows nearest by prefix bounds the true t-th from above, so a row whose prefix count
    alone is above it cannot be among the t nearest, nor tie with the t-th.
    """
    n = len(stored)
    if n < PREFILTER_MIN:
        return None
    partial = hamming_counts(query[:PREFIX_BYTES], stored[:, :PREFIX_BYTES])
    partial[excluded] = N_POINTS + 1
    m = min(n, max(PREFILTER_PROBE, 4 * t))
    probe = np.argpartition(partial, m - 1)[:m]
    probe = probe[~excluded[probe]]
    if len(probe) < t:
        return None
    bound = np.partition(hamming_counts(query, stored[probe]), t - 1)[t - 1]
    rows = np.flatnonzero(partial <= bound)
    return None if len(rows) > n // 4 else rows


def primitive_kind(sq: Superquadric) -> str:
    """A coarse name for the solid's kind: proportions and cross-section, e.g. 'rod-cylinder'.

    Proportions from the normalised scales s1 >= s2 >= s3: 'rod' when s2 < 0.5, 'plate' when
    s3 < 0.5 s2, else 'blob'. Section from the exponents: 'box' (both < 0.5), 'cylinder' (one < 0.5),
    'ellipsoid' (neither).
    """
    s = np.sort(sq.scale)[::-1] / sq.scale.max()
    proportion = "rod" if s[1] < 0.5 else ("plate" if s[2] < 0.5 * s[1] else "blob")
    square = int(sq.shape[0] < 0.5) + int(sq.shape[1] < 0.5)
    return f"{proportion}-{('ellipsoid', 'cylinder', 'box')[square]}"


# ---- descriptors beside the occupancy bits: a surface histogram, proportions and size --------------
D2_BINS = 16
_D2_PAIRS = 3000
_D2_SEED = 20240612


def shape_distribution(points: np.ndarray) -> np.ndarray:
    """(D2_BINS,) float histogram (sums to 1) of distances between surface points, over their maximum.

    The D2 shape distribution: blind to pose and size, and it sees the part's actual surface (a hollow
    shell, a bent handle) where its superquadric cannot. Pairs come from a fixed generator, so the same
    points give the same histogram on every machine.
    points : (n, 3) float surface samples of one part
    """
    points = np.asanyarray(points, dtype=np.float64)
    n = len(points)
    if n < 2:
        return np.full(D2_BINS, 1.0 / D2_BINS)
    pairs = np.random.Generator(np.random.PCG64(_D2_SEED)).integers(0, n, size=(_D2_PAIRS, 2))
    distance = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    top = distance.max()
    if top <= 0:
        return np.full(D2_BINS, 1.0 / D2_BINS)
    counts = np.bincount(
        np.minimum((distance / top * D2_BINS).astype(np.int64), D2_BINS - 1), minlength=D2_BINS
    )
    return counts / counts.sum()


def proportions(sq: Superquadric) -> np.ndarray:
    """(2,) float log ratios of the sorted scales, log(s2 / s1) and log(s3 / s2): rod, plate or blob."""
    s = np.sort(sq.scale)[::-1]
    return np.log(np.maximum(s[1:], tol.TINY) / np.maximum(s[:-1], tol.TINY))


def part_size(sq: Superquadric) -> float:
    """A part's size: the cube root of its superquadric's volume."""
    return float(sq.volume ** (1.0 / 3.0))
