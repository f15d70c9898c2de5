"""Crop box and voxel grid (paper Section II-B, Algorithm 1 l. 7): the first passes over a cloud.

Pure numpy/scipy: arrays in, arrays out. Every pass is vectorised (see `voxel_down_sample` for
the one-sort grid).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse


def crop(points: np.ndarray, box: tuple[float, float, float, float, float, float] | None) -> np.ndarray:
    """Boolean mask (N,) of points inside ``box = (xmin, ymin, zmin, xmax, ymax, zmax)`` (m); all if None."""
    if box is None:
        return np.ones(len(points), dtype=bool)
    keep = np.ones(len(points), dtype=bool)
    for k in range(3):  # per column: much faster than np.all(..., axis=1) on (N, 3)
        c = points[:, k]
        keep &= (c >= box[k]) & (c <= box[k + 3])
    return keep


def voxel_down_sample(points: np.ndarray, voxel: float, return_inverse: bool = False):
    """Centroid of the points in each occupied cubic cell of side ``voxel`` (m); (M, 3).
    With ``return_inverse``, also the cell (N,) of each input point (its row of the output).

    The grid is anchored at the origin of the frame (so that translating a cloud by whole cells
    gives the same cells). ``voxel <= 0`` returns the points unchanged. Cells come out in the
    order of their (x, y, z) cell index, and each centroid sums its points in input order.

    O(N log N) with one sort: the cell key and the point index are packed into one int64 and
    sorted (``np.sort``, several times faster than ``np.unique``'s argsort), and the centroids
    are one sparse-matrix product (scipy), ~10 ms for 307,200 points instead of ~27 ms.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if voxel <= 0 or n == 0:
        return (points, np.arange(n)) if return_inverse else points
    inv = 1.0 / voxel
    cols = []
    for k in range(3):  # few large temporaries: fresh pages from the OS cost as much as the arithmetic
        c = np.multiply(points[:, k], inv)
        cols.append(np.floor(c, out=c))
    lo = [float(c.min()) for c in cols]
    dims = [int(float(c.max()) - low) + 1 for c, low in zip(cols, lo)]
    n_bits = max(1, (n - 1).bit_length())
    total = dims[0] * dims[1] * dims[2]
    if total < 2**53:
        # key = ((x - x0) * ny + (y - y0)) * nz + (z - z0): integer-valued floats below 2**53, exact
        key_f = cols[0]
        key_f -= lo[0]
        key_f *= dims[1]
        key_f += cols[1]
        key_f -= lo[1]
        key_f *= dims[2]
        key_f += cols[2]
        key = np.subtract(key_f, lo[2], out=np.empty(n, dtype=np.int64), casting="unsafe")
        if total.bit_length() + n_bits <= 63:
            key <<= n_bits
            key |= np.arange(n, dtype=np.int64)
            key.sort()
            order = key & ((1 << n_bits) - 1)
            key >>= n_bits
        else:
            order = np.argsort(key, kind="stable")
            key = key[order]
        first = np.empty(n, dtype=bool)
        first[0] = True
        np.not_equal(key[1:], key[:-1], out=first[1:])
    else:  # a huge extent at a fine grid: sort the cell rows lexicographically
        order = np.lexsort((cols[2], cols[1], cols[0]))
        first = np.zeros(n, dtype=bool)
        first[0] = True
        for c in cols:
            cs = c[order]
            first[1:] |= cs[1:] != cs[:-1]
    # cell c holds points order[indptr[c]:indptr[c + 1]] (in input order): its sums are one sparse
    # (cells x points) 0/1 matrix product, added in the same order as a per-cell loop would
    indptr = np.append(np.flatnonzero(first), n)
    member = sparse.csr_matrix((np.ones(n), order, indptr), shape=(indptr.size - 1, n))
    out = member @ points
    out /= np.diff(indptr)[:, None]
    if return_inverse:
        cell_of = np.empty(n, dtype=np.int64)
        cell_of[order] = np.cumsum(first) - 1
        return out, cell_of
    return out
