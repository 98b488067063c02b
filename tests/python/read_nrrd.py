"""Reads a sonodojo NRRD volume with pynrrd (an independent reader) and prints what it found as JSON:
the sizes, the space, each axis's spacing and direction, the origin, and how many voxels hold each
value. The Rust test that writes the volume compares these with what it wrote.

Usage: python read_nrrd.py VOLUME.nrrd
"""

import json
import sys

import nrrd
import numpy as np


def main() -> None:
    path = sys.argv[1]
    data, header = nrrd.read(path)
    directions = np.asarray(header["space directions"], dtype=float)
    values, counts = np.unique(data, return_counts=True)
    print(
        json.dumps(
            {
                "sizes": [int(s) for s in header["sizes"]],
                "shape": [int(s) for s in data.shape],
                "dtype": str(data.dtype),
                "space": header["space"],
                "directions_mm": directions.tolist(),
                "spacing_mm": np.linalg.norm(directions, axis=1).tolist(),
                "origin_mm": [float(v) for v in header["space origin"]],
                "counts": {str(int(v)): int(c) for v, c in zip(values, counts)},
                # Voxel (1, 2, 3) in the reader's (x fastest) index order.
                "value_at_1_2_3": int(data[1, 2, 3]),
            }
        )
    )


if __name__ == "__main__":
    main()
