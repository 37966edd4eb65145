"""Median width of the 95 % intervals of `pedbench compare A dipa` for A = app_pose and
app_net: over instances and over pedestrians on an OLD records folder, and over pedestrians
on a NEW one, taken over the cells both folders hold.

    python studies/interval_widths/widths.py OLD NEW
"""
import argparse
import json
import subprocess

import numpy as np


def cells(results, a, resample):
    out = subprocess.run(["pedbench", "--no-progress", "compare", "--predictor", a, "--predictor",
                          "dipa", "--results", results, "--resample", resample, "--json"],
                         capture_output=True, text=True, check=True).stdout
    return {(d["subset"], d["metric"], d["horizon"]): d for d in json.loads(out)}


parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("old", help="records folder of the earlier split (current format)")
parser.add_argument("new", help="records folder of the current split")
args = parser.parse_args()
old, new = args.old, args.new
for a in ("app_pose", "app_net"):
    iid = cells(old, a, "instances")
    ped_old = cells(old, a, "pedestrians")
    ped_new = cells(new, a, "pedestrians")
    common = sorted(set(iid) & set(ped_new))
    w = {name: np.array([c[k]["ci95"][1] - c[k]["ci95"][0] for k in common])
         for name, c in (("iid_old", iid), ("ped_old", ped_old), ("ped_new", ped_new))}
    verdicts = {name: sum(c[k]["verdict"] in ("a", "b") for k in common)
                for name, c in (("iid_old", iid), ("ped_old", ped_old), ("ped_new", ped_new))}
    ratio_old, ratio_new = w["ped_old"] / w["iid_old"], w["ped_new"] / w["iid_old"]
    print(f"{a} - dipa, {len(common)} cells: median width iid(old) "
          f"{np.median(w['iid_old']):.4f}, pedestrians(old) {np.median(w['ped_old']):.4f}, "
          f"pedestrians(new) {np.median(w['ped_new']):.4f}; ratio ped(old)/iid(old) median "
          f"{np.median(ratio_old):.2f} [{ratio_old.min():.2f}, {ratio_old.max():.2f}], "
          f"ped(new)/iid(old) median {np.median(ratio_new):.2f}; cells with a verdict "
          f"{verdicts}")
