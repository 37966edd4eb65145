"""How closely two result folders' per-instance values agree, predictor by predictor: the
largest absolute difference and how many values differ at all (for two builds of one world).

    python studies/record_agreement/record_agreement.py OLD_DIR NEW_DIR --predictors cv,da
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="folder of <predictor>.instances.npz")
    parser.add_argument("b", type=Path, help="folder of <predictor>.instances.npz")
    parser.add_argument("--predictors", default="cv,da")
    args = parser.parse_args()
    for name in args.predictors.split(","):
        with np.load(args.a / f"{name}.instances.npz") as a, \
                np.load(args.b / f"{name}.instances.npz") as b:
            if set(a.files) != set(b.files):
                raise SystemExit(f"{name}: the two files hold different arrays")
            floats = [k for k in a.files if a[k].dtype.kind == "f"]
            ids_equal = all(np.array_equal(a[k], b[k]) for k in a.files if k not in floats)
            worst = max(float(np.abs(a[k] - b[k]).max()) for k in floats)
            differ = sum(int((a[k] != b[k]).sum()) for k in floats)
            total = sum(a[k].size for k in floats)
            print(f"{name}: max |difference| {worst:.2g}, {differ} of {total} values differ, "
                  f"ids equal: {ids_equal}")


if __name__ == "__main__":
    main()
