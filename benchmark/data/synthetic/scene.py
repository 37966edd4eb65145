"""One synthetic scene, end to end: motion, annotations, table records and images.

A scene depends only on (config, scene index, scene name): every random draw comes from a
SeedSequence of (seed, index), split into independent streams for timing, the ego drive,
pedestrians, annotation noise and lighting. So scenes can be generated in any order, in any
process, and give the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from benchmark.data.synthetic import annotations as ann
from benchmark.data.synthetic.body import world_body
from benchmark.data.synthetic.config import SynthConfig
from benchmark.data.synthetic.ego import GRID_DT_S, EgoPath, make_ego_path
from benchmark.data.synthetic.pedestrians import Look, Pedestrian, make_pedestrians
from benchmark.data.synthetic.quantum import quantise_m, quantise_quaternion
from benchmark.data.synthetic.render import (
    Figure,
    background,
    draw_figure,
    draw_scenery,
    figures_in_view,
    toe_pixels,
)
from benchmark.data.synthetic.rig import Camera, camera_rig, image_view, yaw_quaternion
from benchmark.data.synthetic.street import Scenery
from benchmark.data.synthetic.tables import (
    LOCATION,
    VEHICLE,
    date_captured,
    link,
    logfile_name,
    make_token,
    scene_start_us,
    sensor_token,
)
from benchmark.data.synthetic.timeline import Timeline, make_timeline
from benchmark.protocol import NDArrayF64

GRID_MARGIN_S = 1.5


@dataclass
class SceneOutput:
    """What a scene contributes: table records by table name, true joints and behaviours."""

    tables: dict[str, list[dict[str, Any]]]
    joints: dict[str, list]  # columns: token, sample_data_token, instance_token, joints
    behaviour: list[dict[str, Any]]


@dataclass(frozen=True)
class _Scene:
    config: SynthConfig
    index: int
    name: str
    start_us: int

    @property
    def logfile(self) -> str:
        return logfile_name(self.index)

    def token(self, *parts: object) -> str:
        return make_token(self.config.seed, self.name, *parts)

    def seconds(self, timestamps_us: NDArray[np.int64]) -> NDArrayF64:
        return (np.asarray(timestamps_us) - self.start_us) / 1e6


def _to_us(scene: _Scene, seconds: NDArrayF64) -> NDArray[np.int64]:
    return scene.start_us + np.round(np.asarray(seconds) * 1e6).astype(np.int64)


def _tinted(look: Look, tint: NDArrayF64) -> Look:
    def t(c: tuple[int, int, int]) -> tuple[int, int, int]:
        return tuple(int(v) for v in np.clip(np.asarray(c) * tint, 0, 255))

    return Look(t(look.shirt), t(look.trousers), t(look.skin), t(look.hair), look.long_sleeves)


def _log_and_scene(scene: _Scene, samples: list[dict], description: str) -> dict[str, list]:
    log = {"token": scene.token("log"), "logfile": scene.logfile, "vehicle": VEHICLE,
           "date_captured": date_captured(scene.index), "location": LOCATION}
    record = {"token": scene.token("scene"), "log_token": log["token"],
              "nbr_samples": len(samples), "first_sample_token": samples[0]["token"],
              "last_sample_token": samples[-1]["token"], "name": scene.name,
              "description": description}
    return {"log": [log], "scene": [record]}


def _calibrations(scene: _Scene, cameras: tuple[Camera, ...]) -> list[dict]:
    return [
        {"token": scene.token("calibrated_sensor", c.channel),
         "sensor_token": sensor_token(c.channel),
         "translation": [float(v) for v in quantise_m(c.translation)],
         "rotation": quantise_quaternion(c.rotation),
         "camera_intrinsic": c.intrinsic.tolist()}
        for c in cameras
    ]


def _samples(scene: _Scene, sample_us: NDArray[np.int64]) -> list[dict]:
    records = [{"token": scene.token("sample", j), "timestamp": int(ts),
                "scene_token": scene.token("scene")} for j, ts in enumerate(sample_us)]
    link(records)
    return records



@dataclass(frozen=True)
class _Cast:
    """The pedestrians as drawn: tinted looks and their instance tokens."""

    peds: list[Pedestrian]
    looks: list[Look]
    instance_tokens: list[str]


def _render_channel(
    scene: _Scene, camera: Camera, times_us: NDArray[np.int64], ego: EgoPath, cast: _Cast,
    scenery: Scenery, tint: NDArrayF64, folders: list[str], sd_tokens: list[str], root: Path,
) -> dict[str, list]:
    """Draw and write every image of one channel; returns its true-joint rows."""
    cfg = scene.config
    times = scene.seconds(times_us)
    ego_xy, ego_yaw = ego.at(times)
    world = np.zeros((len(cast.peds), len(times), 17, 3))
    world_toes = np.zeros((len(cast.peds), len(times), 2, 3))
    for i, ped in enumerate(cast.peds):
        world[i], world_toes[i] = world_body(ped.state_at(times))
    base = background(cfg.image_width, cfg.image_height, camera.cy_px, tint)
    rows: dict[str, list] = {"token": [], "sample_data_token": [], "instance_token": [],
                             "joints": []}
    quality = [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality]
    for n in range(len(times)):
        view = image_view(camera, ego_xy[n], float(ego_yaw[n]))
        image = base.copy()
        draw_scenery(image, view, scenery, tint)
        camera_joints = view.to_camera(world[:, n])
        for p, pixels, inside in figures_in_view(view, camera_joints, cfg.image_width,
                                                 cfg.image_height, cfg.render_range_m):
            figure = Figure(camera_joints[p], pixels, cast.peds[p].height, cast.looks[p],
                            toe_pixels(view, world_toes[p, n]))
            draw_figure(image, figure, camera.focal_px, camera.translation[2])
            rows["token"].append(scene.token("joints", sd_tokens[n], p))
            rows["sample_data_token"].append(sd_tokens[n])
            rows["instance_token"].append(cast.instance_tokens[p])
            rows["joints"].append(np.concatenate([pixels, inside[:, None]], axis=1))
        ok, data = cv2.imencode(".jpg", image, quality)
        if not ok:
            raise RuntimeError(f"OpenCV failed to encode {folders[n]}")
        path = root / folders[n]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data.tobytes())
    return rows


def _channel_records(
    scene: _Scene, camera: Camera, times_us: NDArray[np.int64], keyframes: NDArray[np.int64],
    samples: list[dict], ego: EgoPath,
) -> tuple[list[dict], list[dict]]:
    """sample_data and ego_pose records of one channel (one ego pose per image)."""
    cfg = scene.config
    ego_xy, ego_yaw = ego.at(scene.seconds(times_us))
    next_sample = np.searchsorted(keyframes, np.arange(len(times_us)))
    is_key = np.zeros(len(times_us), dtype=bool)
    is_key[keyframes] = True
    data, poses = [], []
    for n, ts in enumerate(times_us):
        folder = "samples" if is_key[n] else "sweeps"
        pose = {"token": scene.token("ego_pose", camera.channel, n), "timestamp": int(ts),
                "rotation": quantise_quaternion(yaw_quaternion(float(ego_yaw[n]))),
                "translation": [float(ego_xy[n, 0]), float(ego_xy[n, 1]), 0.0]}
        poses.append(pose)
        data.append({
            "token": scene.token("sample_data", camera.channel, n),
            "sample_token": samples[next_sample[n]]["token"],
            "ego_pose_token": pose["token"],
            "calibrated_sensor_token": scene.token("calibrated_sensor", camera.channel),
            "timestamp": int(ts),
            "fileformat": "jpg",
            "is_key_frame": bool(is_key[n]),
            "height": cfg.image_height,
            "width": cfg.image_width,
            "filename": f"{folder}/{camera.channel}/{scene.logfile}__{camera.channel}__{ts}.jpg",
        })
    link(data)
    return data, poses


def _behaviour_record(scene: _Scene, ped: Pedestrian, instance_token: str) -> dict[str, Any]:
    events = {k: int(_to_us(scene, v)) for k, v in sorted(ped.events.items())}
    return {
        "token": scene.token("behaviour", ped.index),
        "instance_token": instance_token,
        "behaviour": ped.behaviour,
        "child": ped.child,
        "height_m": round(ped.height, 4),
        "cue_timestamp": events.get("cue"),
        "onset_timestamp": events.get("onset"),
        "events": events,
        "initiations": [{"cue_timestamp": int(_to_us(scene, cue)),
                         "onset_timestamp": int(_to_us(scene, onset))}
                        for cue, onset in ped.initiations],
    }


def _annotate_all(scene: _Scene, peds: list[Pedestrian], samples: list[dict],
                  sample_t: NDArrayF64, ego: EgoPath, rng: np.random.Generator) -> dict:
    ego_at_samples = ego.at(sample_t)[0]
    sample_tokens = [s["token"] for s in samples]
    out: dict[str, list] = {"sample_annotation": [], "instance": [], "behaviour": [],
                            "instance_tokens": []}
    for ped in peds:
        track = ann.annotate(ped, sample_t, ego_at_samples, scene.config, rng)
        token = scene.token("instance", ped.index)
        records = ann.annotation_records(ped, track, token, sample_tokens, sample_t,
                                         ego_at_samples, (scene.config.seed, scene.name))
        out["sample_annotation"] += records
        out["instance"].append(ann.instance_record(ped, token, records))
        out["behaviour"].append(_behaviour_record(scene, ped, token))
        out["instance_tokens"].append(token)
    return out


def _description(peds: list[Pedestrian], ego: EgoPath) -> str:
    heading = "eastbound" if np.cos(ego.yaw[0]) > 0 else "westbound"
    counts = {}
    for p in peds:
        counts[p.behaviour] = counts.get(p.behaviour, 0) + 1
    summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    return f"synthetic street, ego {heading}, {len(peds)} pedestrians ({summary})"


@dataclass(frozen=True)
class SceneMotion:
    """Everything of a scene that precedes rendering: its timing, ego drive and pedestrians
    (true motion), and the two random streams still to be used (annotation noise, light)."""

    scene: _Scene
    cameras: tuple[Camera, ...]
    timeline: Timeline
    sample_us: NDArray[np.int64]
    sample_t: NDArrayF64
    ego: EgoPath
    peds: list[Pedestrian]
    r_noise: np.random.Generator
    r_light: np.random.Generator


def scene_motion(config: SynthConfig, index: int, name: str) -> SceneMotion:
    """The true motion of scene ``index`` (named ``name``): cheap, no image is drawn."""
    scene = _Scene(config, index, name, scene_start_us(index))
    streams = np.random.SeedSequence([config.seed, 1, index]).spawn(5)
    r_time, r_ego, r_peds, r_noise, r_light = (np.random.default_rng(s) for s in streams)
    cameras = camera_rig(config.image_width, config.image_height)
    timeline = make_timeline(cameras, config.scene_duration_s, config.camera_hz,
                             config.keyframe_hz, r_time)
    sample_us = _to_us(scene, timeline.sample_times)
    sample_t = scene.seconds(sample_us)
    steps = int(round((config.scene_duration_s + 2 * GRID_MARGIN_S) / GRID_DT_S)) + 1
    grid = -GRID_MARGIN_S + GRID_DT_S * np.arange(steps)
    ego = make_ego_path(float(grid[0]), float(grid[-1]), config.ego_max_speed_mps, r_ego)
    peds = make_pedestrians(config, grid, ego, sample_t, r_peds)
    return SceneMotion(scene, cameras, timeline, sample_us, sample_t, ego, peds, r_noise,
                       r_light)


def scene_annotations(config: SynthConfig, index: int, name: str) -> dict[str, list]:
    """The ``sample_annotation`` and ``instance`` records of scene ``index``, exactly as
    :func:`generate_scene` writes them, without rendering: annotation variants of one
    rendered world (other smoothing, other noise) need only these."""
    motion = scene_motion(config, index, name)
    samples = _samples(motion.scene, motion.sample_us)
    annotated = _annotate_all(motion.scene, motion.peds, samples, motion.sample_t, motion.ego,
                              motion.r_noise)
    return {"sample_annotation": annotated["sample_annotation"],
            "instance": annotated["instance"]}


def generate_scene(
    config: SynthConfig, index: int, name: str, root: Path, scenery: Scenery
) -> SceneOutput:
    """Render scene ``index`` (named ``name``) into ``root`` and return its records."""
    motion = scene_motion(config, index, name)
    scene, cameras, timeline, ego, peds = (motion.scene, motion.cameras, motion.timeline,
                                           motion.ego, motion.peds)
    samples = _samples(scene, motion.sample_us)
    annotated = _annotate_all(scene, peds, samples, motion.sample_t, ego, motion.r_noise)
    r_light = motion.r_light
    tint = r_light.uniform(0.8, 1.1) * r_light.uniform(0.95, 1.05, size=3)
    cast = _Cast(peds, [_tinted(p.look, tint) for p in peds], annotated["instance_tokens"])
    tables = {"sample": samples, "sample_annotation": annotated["sample_annotation"],
              "instance": annotated["instance"], "calibrated_sensor": _calibrations(scene, cameras),
              "sample_data": [], "ego_pose": [],
              **_log_and_scene(scene, samples, _description(peds, ego))}
    joints: dict[str, list] = {"token": [], "sample_data_token": [], "instance_token": [],
                               "joints": []}
    for camera in cameras:
        channel = timeline.channels[camera.channel]
        times_us = _to_us(scene, channel.times)
        data, poses = _channel_records(scene, camera, times_us, channel.keyframe_of_sample,
                                       samples, ego)
        tables["sample_data"] += data
        tables["ego_pose"] += poses
        rows = _render_channel(scene, camera, times_us, ego, cast, scenery, tint,
                               [d["filename"] for d in data], [d["token"] for d in data], root)
        for key in joints:
            joints[key] += rows[key]
    return SceneOutput(tables, joints, annotated["behaviour"])
