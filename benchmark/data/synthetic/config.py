"""The synthetic world's knobs: one frozen config, validated on construction, recorded in the
dataroot (``<version>/synthetic_config.json``) so a built dataset can name its source."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from benchmark.data.synthetic.names import official_scene_names, val_scene_count
from benchmark.errors import PedbenchError

BEHAVIOURS = ("standing", "walking", "turning", "stopping", "crossing", "initiation",
              "stop_and_go")
GENERATOR_VERSION = 4


class SynthConfigError(PedbenchError):
    """A synthetic-world option is out of range; the message names the option."""


@dataclass(frozen=True)
class SynthConfig:
    """Every knob of the generator. Defaults are the embedded benchmark dataset's, except
    ``test_scenes``, which only :data:`DEFAULT_CONFIG` sets, so ``SynthConfig(scenes=2)`` is a
    two-scene world.

    Scene counts: ``scenes`` counts the scenes drawn one test scene in four (from two on, the
    test ones borrow official val names; the others are train/val). ``test_scenes`` (None:
    that one in four) is the number of test scenes in all; the ones it adds come after the
    ``scenes`` ones, generated with the same knobs (behaviour mix, pedestrians per scene, ...).
    ``scenes`` does not count the added ones because a scene's seed derives from its index and
    the spacing of the test scenes from ``scenes``: so a command or recorded config that names
    ``scenes`` alone means one world whatever the default, and adding test scenes leaves the
    train/val scenes' names, seeds and content as they were. The default world is 20 scenes
    (15 train/val, 5 test) and 14 added test scenes: 34 scenes, 19 of them test.

    Annotation knobs (DESIGN §5.4): ``position_noise_m`` (std of Gaussian noise added to each
    annotated centre, x and y), ``keyframe_hz`` and ``smoothing_s`` (width of a centred moving
    average applied to the true centre before annotations are sampled; 0 disables it, > 0
    reproduces the nuScenes artefact of trajectories moving before the body does).
    """

    scenes: int = 20
    test_scenes: int | None = None
    seed: int = 0
    image_width: int = 640
    image_height: int = 360
    camera_hz: float = 12.0
    keyframe_hz: float = 2.0
    scene_duration_s: float = 20.0
    smoothing_s: float = 0.0
    cue_lead_s: float = 0.5
    position_noise_m: float = 0.03
    pedestrians_per_scene: int = 40
    child_fraction: float = 0.1
    behaviour_weights: tuple[tuple[str, float], ...] = (
        ("standing", 0.06),
        ("walking", 0.07),
        ("turning", 0.07),
        ("stopping", 0.06),
        ("crossing", 0.09),
        ("initiation", 0.20),
        ("stop_and_go", 0.45),
    )
    annotation_range_m: float = 40.0
    render_range_m: float = 70.0
    ego_max_speed_mps: float = 8.0
    jpeg_quality: int = 88
    version: str = "v1.0-trainval"

    def __post_init__(self) -> None:
        _check_counts(self)
        _check_rates(self)
        _check_behaviours(self.behaviour_weights)
        if not self.version or "/" in self.version or self.version.startswith("."):
            raise SynthConfigError(f"version must be a plain folder name, got {self.version!r}")

    def to_dict(self) -> dict[str, Any]:
        """All knobs as JSON-ready values, plus the generator version."""
        payload = dataclasses.asdict(self)
        payload["behaviour_weights"] = [list(pair) for pair in self.behaviour_weights]
        payload["generator_version"] = GENERATOR_VERSION
        return payload

    @classmethod
    def from_dict(cls, payload: dict[str, Any]) -> SynthConfig:
        """The inverse of :meth:`to_dict` (unknown keys are refused)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in payload.items() if k != "generator_version"}
        unknown = sorted(set(values) - fields)
        if unknown:
            raise SynthConfigError(f"unknown synthetic config keys {unknown}")
        if "behaviour_weights" in values:
            values["behaviour_weights"] = tuple(
                (str(name), float(w)) for name, w in values["behaviour_weights"]
            )
        return cls(**values)

    def with_options(self, **changes: Any) -> SynthConfig:
        """A copy with some knobs changed (validated again). A new ``scenes`` without a
        ``test_scenes`` returns to one test scene in four: the default's test-scene count is
        chosen for its 20 scenes, and ``DEFAULT_CONFIG.with_options(scenes=2)`` is small."""
        if changes.get("scenes", self.scenes) != self.scenes and "test_scenes" not in changes:
            changes["test_scenes"] = None
        return dataclasses.replace(self, **changes)


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise SynthConfigError(message)


def _check_counts(c: SynthConfig) -> None:
    limit = sum(len(names) for names in official_scene_names().values())
    _require(
        isinstance(c.scenes, int) and 1 <= c.scenes <= limit,
        f"scenes must be an integer from 1 to {limit} (the official nuScenes train + val scene "
        f"names it borrows), got {c.scenes!r}",
    )
    if c.test_scenes is not None:
        official = official_scene_names()
        own = val_scene_count(c.scenes, len(official["val"]), len(official["train"]))
        _require(
            isinstance(c.test_scenes, int) and own <= c.test_scenes <= len(official["val"]),
            f"test_scenes must be an integer from {own} (the test scenes of a {c.scenes}-scene "
            f"world) to {len(official['val'])} (the official nuScenes val scene names), "
            f"got {c.test_scenes!r}",
        )
    _require(
        isinstance(c.seed, int) and c.seed >= 0, f"seed must be an integer >= 0, got {c.seed!r}"
    )
    for name in ("image_width", "image_height"):
        value = getattr(c, name)
        _require(
            isinstance(value, int) and 32 <= value <= 4096,
            f"{name} must be an integer from 32 to 4096 pixels, got {value!r}",
        )
    _require(
        isinstance(c.pedestrians_per_scene, int) and 1 <= c.pedestrians_per_scene <= 200,
        f"pedestrians_per_scene must be an integer from 1 to 200, got {c.pedestrians_per_scene!r}",
    )
    _require(
        0.0 <= c.child_fraction <= 1.0, f"child_fraction must be in [0, 1], got {c.child_fraction}"
    )
    _require(
        isinstance(c.jpeg_quality, int) and 1 <= c.jpeg_quality <= 100,
        f"jpeg_quality must be an integer from 1 to 100, got {c.jpeg_quality!r}",
    )


def _check_rates(c: SynthConfig) -> None:
    _require(0.0 < c.camera_hz <= 60.0, f"camera_hz must be in (0, 60], got {c.camera_hz}")
    _require(
        0.0 < c.keyframe_hz <= c.camera_hz / 2,
        f"keyframe_hz must be in (0, camera_hz / 2 = {c.camera_hz / 2}], got {c.keyframe_hz}",
    )
    _require(
        2.0 / c.keyframe_hz <= c.scene_duration_s <= 120.0,
        f"scene_duration_s must be from two keyframe periods ({2.0 / c.keyframe_hz} s) to 120 s, "
        f"got {c.scene_duration_s}",
    )
    _require(
        0.0 <= c.smoothing_s <= c.scene_duration_s / 2,
        f"smoothing_s must be from 0 to half a scene ({c.scene_duration_s / 2} s), "
        f"got {c.smoothing_s}",
    )
    _require(0.0 <= c.cue_lead_s <= 3.0, f"cue_lead_s must be from 0 to 3 s, got {c.cue_lead_s}")
    _require(
        0.0 <= c.position_noise_m <= 2.0,
        f"position_noise_m must be from 0 to 2 m, got {c.position_noise_m}",
    )
    _require(
        5.0 <= c.annotation_range_m <= c.render_range_m <= 200.0,
        "annotation_range_m and render_range_m must satisfy 5 <= annotation_range_m <= "
        f"render_range_m <= 200, got {c.annotation_range_m} and {c.render_range_m}",
    )
    _require(
        0.0 <= c.ego_max_speed_mps <= 20.0,
        f"ego_max_speed_mps must be from 0 to 20 m/s, got {c.ego_max_speed_mps}",
    )


def _check_behaviours(weights: tuple[tuple[str, float], ...]) -> None:
    names = [name for name, _ in weights]
    unknown = sorted(set(names) - set(BEHAVIOURS))
    _require(not unknown, f"behaviour_weights names unknown behaviours {unknown}; "
             f"known: {', '.join(BEHAVIOURS)}")
    _require(len(set(names)) == len(names), "behaviour_weights names a behaviour twice")
    _require(
        all(w >= 0 for _, w in weights) and sum(w for _, w in weights) > 0,
        "behaviour_weights must be non-negative with a positive sum",
    )


#: Test scenes of the default world. A test scene has 39 test pedestrians and 24 in
#: ``initiation`` (means of seven; sd 1 and 2), so 19 give about 740 and 450: enough people
#: for pedestrian-level intervals (>= 600 and >= 400), with the initiation bound 4 sd clear.
DEFAULT_TEST_SCENES = 19
DEFAULT_CONFIG = SynthConfig(test_scenes=DEFAULT_TEST_SCENES)
