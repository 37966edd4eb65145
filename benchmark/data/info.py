"""`pedbench info`: what a dataset holds and how it was built, from its manifest."""

from __future__ import annotations

import json

from tabulate import tabulate

from benchmark.data.format import SKIPPED_IMAGES, SPLITS, Dataset
from benchmark.data.sets import MOTION_CHANGES


def describe(dataset: Dataset) -> str:
    m = dataset.manifest
    counts = m["counts"]
    rows = [[split, counts.get(split, 0)] for split in SPLITS]
    rows.append([f"test: {MOTION_CHANGES}", counts.get(MOTION_CHANGES, 0)])
    changes = m.get("subsets", {}).get(MOTION_CHANGES, {})
    lines = [
        f"dataset   {dataset.name}",
        f"path      {dataset.path}",
        f"fingerprint {dataset.fingerprint}",
        f"sampling  {m['rate_hz']:g} Hz, {m['history_steps']} history steps, "
        f"{m['future_steps']} future steps; horizons "
        + ", ".join(f"{h:g} s" for h in dataset.horizons_s),
        f"inputs    {', '.join(sorted(dataset.available_inputs()))}"
        + (f" (crops {m['crop_size']}x{m['crop_size']}, {counts.get('crops', 0)} stored)"
           if m["crop_size"] else ""),
        "",
        tabulate(rows, ["split", "instances"]),
        "",
        f"motion changes: {changes.get('changes', '?')} instances with CV ADE >= "
        f"{changes.get('cv_ade_threshold_m', '?')} m plus as many drawn at random "
        f"(seed {changes.get('seed', '?')})",
    ]
    other = {k: v for k, v in counts.items() if k not in (*SPLITS, MOTION_CHANGES, "crops")}
    if other:
        lines += ["", "other counts: " + json.dumps(other, sort_keys=True)]
    skipped = dataset.skipped_images()
    if skipped:
        lines += ["", f"skipped images: {len(skipped)}, each named with its reason in "
                      f"{dataset.path / SKIPPED_IMAGES}"]
    lines += ["", "source:  " + json.dumps(m["source"], sort_keys=True),
              "builder: " + json.dumps(m["builder"], sort_keys=True)]
    return "\n".join(lines)


def skipped_images_note(dataset: Dataset, first: int = 5) -> str | None:
    """A few lines for the end of a build: how many source images were skipped, where they
    are listed, and the first ``first`` of them (None when none was skipped)."""
    skipped = dataset.skipped_images()
    if not skipped:
        return None
    lines = [f"pedbench: {len(skipped)} camera image(s) could not be used and were skipped; "
             f"all are listed in {dataset.path / SKIPPED_IMAGES}:"]
    lines += [f"  {file} ({reason})" for file, reason in skipped[:first]]
    if len(skipped) > first:
        lines.append(f"  ... and {len(skipped) - first} more")
    return "\n".join(lines)
