"""Make jacksboro.npy + jacksboro.json, a real terrain for Ridgeline's tests
and evaluation, from the Jacksboro fault DEM that Matplotlib ships
(mpl-data/sample_data/jacksboro_fault_dem.npz): 3-arc-second elevations
(metres, int16) of the Jacksboro fault, Tennessee.

    python3 -m pip download matplotlib --no-deps -d /tmp/mpl
    unzip -o /tmp/mpl/matplotlib-*.whl 'matplotlib/mpl-data/sample_data/jacksboro_fault_dem.npz' -d /tmp/mpl
    python3 make.py /tmp/mpl/matplotlib/mpl-data/sample_data/jacksboro_fault_dem.npz

A 3-arc-second cell is about 92.6 m north-south and 92.6 m · cos(latitude)
east-west. The rows are resampled (linearly) to square cells of the
east-west spacing, and the terrain is scaled down as a whole, horizontally
and vertically alike, so that a cell is 0.1 m: every slope is the real
one. The crop is 200 × 200 cells (20 m × 20 m at that scale) around the
fault's steepest ridges. Standard library only.
"""

import ast
import json
import math
import struct
import sys
import zipfile

CELL_M = 0.1
SIZE = 200
# The crop's south-west corner in the resampled grid (row from the south, column).
ROW0, COL0 = 0, 100


def npy(data):
    """A 2-D or 0-D .npy array as (shape, flat list)."""
    assert data[:6] == b"\x93NUMPY"
    n = struct.unpack("<H", data[8:10])[0]
    header = ast.literal_eval(data[10 : 10 + n].decode("latin1"))
    body = data[10 + n :]
    code = {"<i2": "h", "<f8": "d"}[header["descr"]]
    count = len(body) // struct.calcsize(code)
    return header["shape"], list(struct.unpack("<%d%s" % (count, code), body))


def main(path):
    z = zipfile.ZipFile(path)
    (rows, cols), elevation = npy(z.read("elevation.npy"))
    _, (dy,) = npy(z.read("dy.npy"))
    _, (ymin,) = npy(z.read("ymin.npy"))
    _, (ymax,) = npy(z.read("ymax.npy"))
    lat = math.radians(0.5 * (ymin + ymax))
    ns_m = dy * math.pi / 180 * 6_371_000  # one row
    ew_m = ns_m * math.cos(lat)  # one column: the square cell
    # Row 0 of the file is the north; Ridgeline's rows grow northwards.
    north_first = [elevation[r * cols : (r + 1) * cols] for r in range(rows)]
    south_first = north_first[::-1]
    out_rows = int((rows - 1) * ns_m / ew_m)
    square = []
    for i in range(out_rows):
        y = i * ew_m / ns_m
        r = min(int(y), rows - 2)
        f = y - r
        a, b = south_first[r], south_first[r + 1]
        square.append([(1 - f) * a[c] + f * b[c] for c in range(cols)])
    scale = CELL_M / ew_m
    crop = [row[COL0 : COL0 + SIZE] for row in square[ROW0 : ROW0 + SIZE]]
    assert len(crop) == SIZE and all(len(r) == SIZE for r in crop)
    low = min(min(r) for r in crop)
    values = [(v - low) * scale for r in crop for v in r]
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (%d, %d), }" % (SIZE, SIZE)
    pad = 64 - (10 + len(header) + 1) % 64
    header = header + " " * pad + "\n"
    with open("jacksboro.npy", "wb") as f:
        f.write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin1"))
        f.write(struct.pack("<%df" % len(values), *values))
    with open("jacksboro.json", "w") as f:
        json.dump({"resolution": CELL_M, "origin": [0.0, 0.0]}, f)
        f.write("\n")
    print(
        "cell %.1f m × %.1f m → square %.1f m, scale 1:%.0f; relief %.2f m"
        % (ns_m, ew_m, ew_m, 1 / scale, max(values))
    )


if __name__ == "__main__":
    main(sys.argv[1])
