"""Writing a complete synthetic dataroot, resumably and atomically.

Work happens in a hidden sibling ``.<name>.partial``: each finished scene leaves its records
in ``.scenes/<index>.json`` (written last, by rename) next to its images, so an interrupted
run resumes scene by scene. When every scene is done the tables are assembled, the version
folder is written, and the folder is renamed to its final name; until then nothing under the
final name looks complete. Scenes are independent, so any worker count gives the same bytes.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from benchmark.data.synthetic import street
from benchmark.data.synthetic.config import DEFAULT_CONFIG, SynthConfig, SynthConfigError
from benchmark.data.synthetic.names import scene_names
from benchmark.data.synthetic.rig import camera_rig
from benchmark.data.synthetic.scene import SceneOutput, generate_scene
from benchmark.data.synthetic.tables import (
    LOCATION,
    TABLES,
    dumps_table,
    make_token,
    static_tables,
)
from benchmark.errors import DatasetError
from benchmark.fileio import write_bytes_atomic, write_json_atomic, write_text_atomic

CONFIG_FILE = "synthetic_config.json"
JOINTS_FILE = "pedbench_joints.parquet"
BEHAVIOUR_FILE = "pedbench_behaviour.json"
_SCENES_DIR = ".scenes"
_SCENE_TABLES = ("log", "scene", "sample", "sample_data", "ego_pose", "calibrated_sensor",
                 "sample_annotation", "instance")


def _joints_table(columns: dict[str, list]) -> pa.Table:
    """Joints as a Parquet table: ids as strings, joints as 17 x [x_px, y_px, visible]."""
    joints = np.asarray(columns["joints"], dtype=np.float32).reshape(-1, 17 * 3)
    flat = pa.array(joints.reshape(-1), type=pa.float32())
    nested = pa.FixedSizeListArray.from_arrays(pa.FixedSizeListArray.from_arrays(flat, 3), 17)
    return pa.table({
        "token": pa.array(columns["token"], type=pa.string()),
        "sample_data_token": pa.array(columns["sample_data_token"], type=pa.string()),
        "instance_token": pa.array(columns["instance_token"], type=pa.string()),
        "joints": nested,
    })


def _scene_files(partial: Path, index: int) -> tuple[Path, Path]:
    folder = partial / _SCENES_DIR
    return folder / f"{index:04d}.json", folder / f"{index:04d}.joints.parquet"


def _run_scene(config: SynthConfig, index: int, name: str, partial: Path) -> int:
    """Worker entry point: render one scene into ``partial`` and store its records."""
    cv2.setNumThreads(1)  # scenes are the unit of parallelism
    output: SceneOutput = generate_scene(config, index, name, partial,
                                         street.make_scenery(config.seed))
    records_path, joints_path = _scene_files(partial, index)
    joints_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = joints_path.with_name(f".{joints_path.name}.tmp")
    pq.write_table(_joints_table(output.joints), tmp)
    os.replace(tmp, joints_path)
    payload = {"tables": output.tables, "behaviour": output.behaviour}
    write_text_atomic(records_path, json.dumps(payload))
    return index


def _prepare_partial(partial: Path, config: SynthConfig) -> None:
    """Reuse a partial folder left by the same config; start afresh otherwise."""
    marker = partial / CONFIG_FILE
    if partial.exists():
        try:
            same = json.loads(marker.read_text()) == config.to_dict()
        except (OSError, ValueError):
            same = False
        if not same:
            shutil.rmtree(partial)
    if not partial.exists():
        partial.mkdir(parents=True)
        write_json_atomic(marker, config.to_dict())


def _assemble(partial: Path, config: SynthConfig, names: list[tuple[str, str]]) -> None:
    """Merge the scenes' records into the 13 tables and the extras, in scene order."""
    cameras = camera_rig(config.image_width, config.image_height)
    tables: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}
    tables.update(static_tables(cameras))
    behaviour: list[dict[str, Any]] = []
    joint_tables = []
    for index in range(len(names)):
        records_path, joints_path = _scene_files(partial, index)
        payload = json.loads(records_path.read_text())
        for name in _SCENE_TABLES:
            tables[name] += payload["tables"][name]
        behaviour += payload["behaviour"]
        joint_tables.append(pq.read_table(joints_path))
    map_token = make_token(config.seed, "map", LOCATION)
    map_file = f"maps/{map_token}.png"
    write_bytes_atomic(partial / map_file, street.encode_png(street.map_mask()))
    tables["map"] = [{"token": map_token, "category": "semantic_prior", "filename": map_file,
                      "log_tokens": [log["token"] for log in tables["log"]]}]
    version_dir = partial / config.version
    version_dir.mkdir(exist_ok=True)
    for name in TABLES:
        write_text_atomic(version_dir / f"{name}.json", dumps_table(tables[name]))
    write_text_atomic(version_dir / BEHAVIOUR_FILE, dumps_table(behaviour))
    tmp = version_dir / f".{JOINTS_FILE}.tmp"
    pq.write_table(pa.concat_tables(joint_tables), tmp)
    os.replace(tmp, version_dir / JOINTS_FILE)
    write_json_atomic(version_dir / CONFIG_FILE, config.to_dict())


def check_target(out: Path, config: SynthConfig) -> bool:
    """True if ``out`` already holds this very dataroot; raise if it holds anything else."""
    if not out.exists():
        return False
    marker = out / config.version / CONFIG_FILE
    if marker.is_file():
        try:
            existing = json.loads(marker.read_text())
        except ValueError:
            existing = None
        if existing == config.to_dict():
            return True
        raise DatasetError(
            f"{out} already holds a synthetic dataroot generated with other options (or by "
            "another generator version); remove it or choose another output folder"
        )
    if not out.is_dir() or any(out.iterdir()):
        raise DatasetError(
            f"{out} exists and is not an empty folder; remove it or choose another output folder"
        )
    return False


def written_files(dataroot: Path, version: str) -> list[str]:
    """The files (relative POSIX paths) :func:`generate` writes in ``dataroot``, read from the
    dataroot's layout: the tables and extras of ``<version>/`` and every image its
    ``sample_data`` and ``map`` tables name (a missing or unreadable table names none). Any
    other file there was not written by pedbench."""
    files = [f"{version}/{name}" for name in (*(f"{table}.json" for table in TABLES),
                                              BEHAVIOUR_FILE, JOINTS_FILE, CONFIG_FILE)]
    for table in ("sample_data", "map"):
        try:
            rows = json.loads((Path(dataroot) / version / f"{table}.json").read_text("utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(rows, list):
            files += [row["filename"] for row in rows
                      if isinstance(row, dict) and isinstance(row.get("filename"), str)]
    return files


def _render_scenes(partial: Path, config: SynthConfig, names: list[tuple[str, str]],
                   workers: int, progress: bool) -> None:
    todo = [i for i in range(len(names)) if not _scene_files(partial, i)[0].is_file()]
    bar = tqdm(total=len(names), initial=len(names) - len(todo), unit="scene",
               desc="synthetic scenes", disable=not progress)
    with bar:
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                _run_scene(config, i, names[i][0], partial)
                bar.update(1)
            return
        # spawn: workers start clean whatever the parent holds (threads, torch, OpenCV).
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=context) as pool:
            futures = [pool.submit(_run_scene, config, i, names[i][0], partial) for i in todo]
            for future in futures:
                future.result()
                bar.update(1)


def generate(
    out: Path, config: SynthConfig = DEFAULT_CONFIG, *, workers: int = 1, progress: bool = True
) -> Path:
    """Write the synthetic world of ``config`` as a nuScenes-format dataroot at ``out``.

    The result holds ``<version>/`` (the 13 tables, ``synthetic_config.json``,
    ``pedbench_behaviour.json``, ``pedbench_joints.parquet``), ``samples/``, ``sweeps/`` and
    ``maps/``. If ``out`` already holds the dataroot of the same config it is returned as is;
    an interrupted run resumes from its finished scenes. Returns ``out``.
    """
    out = Path(out).expanduser()
    if check_target(out, config):
        return out
    if workers < 1:
        raise SynthConfigError(f"workers must be at least 1, got {workers}")
    partial = out.with_name(f".{out.name}.partial")
    _prepare_partial(partial, config)
    names = scene_names(config.scenes, config.seed, config.test_scenes)
    _render_scenes(partial, config, names, workers, progress)
    _assemble(partial, config, names)
    shutil.rmtree(partial / _SCENES_DIR)
    (partial / CONFIG_FILE).unlink()
    if out.exists():
        out.rmdir()  # an empty folder, checked above
    os.replace(partial, out)
    return out
