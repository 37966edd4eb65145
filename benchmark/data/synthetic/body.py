"""An articulated pedestrian: COCO-17 joints in 3-D from a few body-state variables.

Proportions are fractions of standing height ``H`` (rough adult anthropometry). Legs and arms
move in the sagittal plane: hip flexion swings the thigh forward, knee flexion bends the
shank back. The gait is a phase-driven cycle whose amplitude grows with walking speed; the
motion-initiation cue adds a lateral weight shift, a forward lean and a lifted first step.
The lowest ankle is kept on the ground, which also gives the walking bob.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from benchmark.protocol import NDArrayF64

JOINT_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip

ANKLE_Z = 0.04
THIGH = 0.245
SHANK = 0.25
HIP_HALF = 0.09
SHOULDER_HALF = 0.13
TORSO = 0.285  # pelvis to shoulder line
UPPER_ARM = 0.186
FOREARM = 0.16
# Head points relative to the pelvis before the lean: (forward, left, up).
_HEAD = np.array(
    [[0.06, 0.0, 0.39], [0.05, 0.03, 0.41], [0.05, -0.03, 0.41], [0.0, 0.07, 0.40],
     [0.0, -0.07, 0.40]]
)  # fmt: skip

HIP_SWING_RAD = 0.40
KNEE_LAG_RAD = 0.5
ARM_SWING_RAD = 0.35
LIFT_HIP_RAD = 0.5
LIFT_KNEE_RAD = 1.0
SHIFT_FRACTION = 0.035
#: Toe ahead of the ankle, in heights (a foot of ~0.15 H with the ankle above its back end).
FOOT_FORWARD = 0.11
#: Box size as fractions of height: width, length, height (nuScenes order w, l, h).
BOX_FRACTIONS = (0.38, 0.46, 1.0)


@dataclass(frozen=True)
class BodyState:
    """Body variables, each an array of one common shape (...,).

    ``xy`` (..., 2) ground point under the centre of mass, metres; ``heading`` radians;
    ``height`` metres; ``phase`` gait phase, radians (left leg forward at π/2); ``amplitude``
    gait amplitude in [0, 1]; ``lean`` forward torso lean, radians; ``lift`` first-step lift
    of the left leg in [0, 1]; ``shift`` weight shift onto the right leg in [0, 1];
    ``sway`` idle lateral sway of the pelvis, metres.
    """

    xy: NDArrayF64
    heading: NDArrayF64
    height: NDArrayF64
    phase: NDArrayF64
    amplitude: NDArrayF64
    lean: NDArrayF64
    lift: NDArrayF64
    shift: NDArrayF64
    sway: NDArrayF64


def _leg(hip_flex: NDArrayF64, knee_flex: NDArrayF64) -> tuple[NDArrayF64, NDArrayF64, NDArrayF64]:
    """Knee and ankle (forward, down) offsets from the hip, in heights; and leg drop."""
    knee_f, knee_d = THIGH * np.sin(hip_flex), THIGH * np.cos(hip_flex)
    shank = hip_flex - knee_flex
    ankle_f = knee_f + SHANK * np.sin(shank)
    ankle_d = knee_d + SHANK * np.cos(shank)
    return np.stack([knee_f, knee_d], -1), np.stack([ankle_f, ankle_d], -1), ankle_d


def local_joints(s: BodyState) -> NDArrayF64:
    """(..., 17, 3) joints in the body frame (forward, left, up), in units of height."""
    a, phase = s.amplitude, s.phase
    hip_l = a * HIP_SWING_RAD * np.sin(phase) + LIFT_HIP_RAD * s.lift
    hip_r = a * HIP_SWING_RAD * np.sin(phase + np.pi)
    # Knee flexion peaks in mid swing, a little after the thigh passes the vertical.
    knee_l = (a * (0.08 + 0.85 * np.maximum(0.0, np.cos(phase - KNEE_LAG_RAD)))
              + LIFT_KNEE_RAD * s.lift)
    knee_r = a * (0.08 + 0.85 * np.maximum(0.0, np.cos(phase + np.pi - KNEE_LAG_RAD)))
    kl, al, drop_l = _leg(hip_l, knee_l)
    kr, ar, drop_r = _leg(hip_r, knee_r)
    pelvis_up = ANKLE_Z + np.maximum(drop_l, drop_r)
    pelvis_left = -SHIFT_FRACTION * s.shift + s.sway / s.height

    shape = a.shape
    joints = np.zeros((*shape, 17, 3))
    for idx, side, knee, ankle in ((11, 1.0, kl, al), (12, -1.0, kr, ar)):
        joints[..., idx, :] = np.stack(
            [np.zeros(shape), pelvis_left + side * HIP_HALF, pelvis_up], -1
        )
        # Feet stay planted under the hips; a pelvis shift tilts the legs instead.
        joints[..., idx + 2, :] = np.stack(
            [knee[..., 0], 0.5 * pelvis_left + side * HIP_HALF, pelvis_up - knee[..., 1]], -1
        )
        joints[..., idx + 4, :] = np.stack(
            [ankle[..., 0], side * HIP_HALF * np.ones(shape), pelvis_up - ankle[..., 1]], -1
        )

    upper = np.zeros((*shape, 7, 3))
    upper[..., :5, :] = _HEAD
    upper[..., 5, :] = (0.0, SHOULDER_HALF, TORSO)
    upper[..., 6, :] = (0.0, -SHOULDER_HALF, TORSO)
    cos_l, sin_l = np.cos(s.lean)[..., None], np.sin(s.lean)[..., None]
    fwd = upper[..., 0] * cos_l + upper[..., 2] * sin_l
    up = upper[..., 2] * cos_l - upper[..., 0] * sin_l
    joints[..., :7, 0] = fwd
    joints[..., :7, 1] = upper[..., 1] + pelvis_left[..., None]
    joints[..., :7, 2] = up + pelvis_up[..., None]

    elbow_bend = 0.2 + 0.3 * a
    for idx, swing in ((5, -a * ARM_SWING_RAD * np.sin(phase)),
                       (6, -a * ARM_SWING_RAD * np.sin(phase + np.pi))):
        shoulder = joints[..., idx, :]
        outward = 0.02 if idx == 5 else -0.02
        elbow = shoulder + np.stack(
            [UPPER_ARM * np.sin(swing), np.full(shape, outward), -UPPER_ARM * np.cos(swing)], -1
        )
        fore = swing + elbow_bend
        wrist = elbow + np.stack(
            [FOREARM * np.sin(fore), np.zeros(shape), -FOREARM * np.cos(fore)], -1
        )
        joints[..., idx + 2, :] = elbow
        joints[..., idx + 4, :] = wrist
    return joints


def world_body(s: BodyState) -> tuple[NDArrayF64, NDArrayF64]:
    """(..., 17, 3) joints and (..., 2, 3) toes of the left and right foot, world frame,
    metres. A toe is :data:`FOOT_FORWARD` heights ahead of its ankle, at the ankle's height;
    toes are no COCO joints, but the renderer draws the feet with them, so the pixels show
    which way a body faces."""
    local = local_joints(s)
    toes = local[..., [15, 16], :].copy()
    toes[..., 0] += FOOT_FORWARD
    return _to_world(s, local), _to_world(s, toes)


def _to_world(s: BodyState, local: NDArrayF64) -> NDArrayF64:
    """(..., J, 3) body-frame points in heights -> world frame, metres."""
    local = local * s.height[..., None, None]
    c, sn = np.cos(s.heading)[..., None], np.sin(s.heading)[..., None]
    x = s.xy[..., 0:1] + c * local[..., 0] - sn * local[..., 1]
    y = s.xy[..., 1:2] + sn * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1)


def box_size(height: float) -> tuple[float, float, float]:
    """Annotation box [w, l, h], metres, that contains the rendered body of this height."""
    return tuple(round(f * height, 3) for f in BOX_FRACTIONS)
