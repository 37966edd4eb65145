"""MobileNetV3-Small, built module for module as ``torchvision.models.mobilenet_v3_small``
builds it, so a torchvision checkpoint loads into it unchanged (torchvision itself cannot be
installed beside the pinned torch).

Layout (``features`` is an ``nn.Sequential``; each conv-BN-activation unit is an
``nn.Sequential`` of conv, BatchNorm and, where present, activation, so its parameters are
named ``<unit>.0.weight`` and ``<unit>.1.running_mean`` like torchvision's):

- ``features.0``: 3x3 stride-2 conv 3 -> 16, BN, Hardswish;
- ``features.1`` .. ``features.11``: inverted residual blocks (``_BLOCKS``), each a
  ``block`` sequence of [1x1 expand], depthwise kxk, [squeeze-excite], 1x1 project;
- ``features.12``: 1x1 conv 96 -> 576, BN, Hardswish;
- global average pool, then ``classifier``: Linear 576 -> 1024, Hardswish, Dropout,
  Linear 1024 -> num_classes.

All BatchNorms use eps=0.001 and momentum=0.01; the 1000-class model has 2,542,856
parameters. torchvision's ImageNet weights expect RGB in [0, 1] normalised by
``IMAGENET_MEAN`` and ``IMAGENET_STD``.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from functools import cache, partial
from pathlib import Path
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional

from benchmark.protocol import PredictorError

#: Width of ``features_vector``: the channels of the last conv unit (``features.12``).
FEATURES = 576
#: Per-channel RGB mean and standard deviation the torchvision ImageNet weights were trained with.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_STEM_CHANNELS = 16
_HIDDEN = 1024  # width of the classifier's hidden layer
_BatchNorm = partial(nn.BatchNorm2d, eps=0.001, momentum=0.01)


class _Block(NamedTuple):
    """One row of Table 2 of the MobileNetV3 paper (the 'small' network)."""

    in_channels: int
    kernel: int
    expanded: int
    out_channels: int
    squeeze_excite: bool
    hardswish: bool  # False: ReLU
    stride: int


_BLOCKS = (
    _Block(16, 3, 16, 16, True, False, 2),
    _Block(16, 3, 72, 24, False, False, 2),
    _Block(24, 3, 88, 24, False, False, 1),
    _Block(24, 5, 96, 40, True, True, 2),
    _Block(40, 5, 240, 40, True, True, 1),
    _Block(40, 5, 240, 40, True, True, 1),
    _Block(40, 5, 120, 48, True, True, 1),
    _Block(48, 5, 144, 48, True, True, 1),
    _Block(48, 5, 288, 96, True, True, 2),
    _Block(96, 5, 576, 96, True, True, 1),
    _Block(96, 5, 576, 96, True, True, 1),
)


class PretrainedWeightsError(PredictorError):
    """A weights file is unreadable or does not fit the MobileNetV3-Small it is loaded into."""


def _make_divisible(value: float, divisor: int = 8) -> int:
    """The multiple of ``divisor`` nearest to ``value``, at least ``divisor`` and never more
    than 10% below ``value`` (the rounding of the TensorFlow reference, which fixes the
    squeeze-excite widths and hence the checkpoint's shapes)."""
    rounded = max(divisor, int(value + divisor / 2) // divisor * divisor)
    if rounded < 0.9 * value:
        rounded += divisor
    return rounded


@cache
def _taps(size: int, kernel: int, stride: int, padding: int, out: int
          ) -> tuple[tuple[int, slice, slice], ...]:
    """Along one axis, for each kernel offset that meets the map: the offset, the output
    positions it contributes to, and the input positions it reads (same length)."""
    taps = []
    for offset in range(kernel):
        valid = [i for i in range(out) if 0 <= i * stride + offset - padding < size]
        if valid:
            first, last = valid[0], valid[-1]
            start = first * stride + offset - padding
            taps.append((offset, slice(first, last + 1),
                         slice(start, last * stride + offset - padding + 1, stride)))
    return tuple(taps)


class _SmallMapDepthwise(torch.autograd.Function):
    """Depthwise convolution whose weight gradient is summed tap by tap.

    The forward pass and the input gradient are torch's own. Without AVX-512, oneDNN's
    weight gradient of a depthwise convolution whose kernel overhangs the whole map
    (MobileNetV3's 5x5 kernels on the 3x3 and 2x2 maps of a small crop) is tens of times
    slower than its input gradient; one product and sum per kernel tap, forward included,
    is several times faster than it (``perf/bench_depthwise.py`` measures it)."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, stride: int, padding: int  # type: ignore[override]
                ) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding = stride, padding
        return functional.conv2d(x, weight, None, stride, padding, 1, x.shape[1])

    @staticmethod
    def backward(ctx, grad: Tensor):  # type: ignore[override]
        x, weight = ctx.saved_tensors
        stride, padding = ctx.stride, ctx.padding
        grad_input = grad_weight = None
        if ctx.needs_input_grad[0]:
            grad_input = torch.ops.aten.convolution_backward(
                grad, x, weight, None, [stride] * 2, [padding] * 2, [1, 1], False, [0, 0],
                x.shape[1], [True, False, False])[0]
        if ctx.needs_input_grad[1]:
            kernel = weight.shape[-1]
            grad_weight = torch.zeros_like(weight)
            rows = _taps(x.shape[-2], kernel, stride, padding, grad.shape[-2])
            columns = _taps(x.shape[-1], kernel, stride, padding, grad.shape[-1])
            for a, out_rows, in_rows in rows:
                for b, out_columns, in_columns in columns:
                    grad_weight[:, 0, a, b] = (grad[:, :, out_rows, out_columns]
                                               * x[:, :, in_rows, in_columns]).sum((0, 2, 3))
        return grad_input, grad_weight, None, None


class DepthwiseConv2d(nn.Conv2d):
    """``nn.Conv2d`` with ``groups`` equal to its channels (same parameters, names and
    forward values); while training on the CPU, where the kernel is larger than the map,
    its weight gradient comes from :class:`_SmallMapDepthwise`."""

    def forward(self, x: Tensor) -> Tensor:
        if (x.device.type == "cpu" and torch.is_grad_enabled() and self.weight.requires_grad
                and self.kernel_size[0] > min(x.shape[-2:])):
            return _SmallMapDepthwise.apply(x, self.weight, self.stride[0], self.padding[0])
        return super().forward(x)


class _ConvBNActivation(nn.Sequential):
    """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride): bias-free conv with 'same'
    padding, BatchNorm, then the activation if one is given."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel: int = 1,
        stride: int = 1,
        groups: int = 1,
        activation: type[nn.Module] | None = None,
    ) -> None:
        conv = DepthwiseConv2d if groups == in_channels == out_channels > 1 else nn.Conv2d
        layers: list[nn.Module] = [
            conv(in_channels, out_channels, kernel, stride, padding=(kernel - 1) // 2,
                 groups=groups, bias=False),
            _BatchNorm(out_channels),
        ]
        if activation is not None:
            layers.append(activation(inplace=True))
        super().__init__(*layers)


class SqueezeExcitation(nn.Module):
    """(B, C, H, W) -> (B, C, H, W): rescales each channel by a hard-sigmoid gate computed
    from the channel means through two 1x1 convs (C -> squeeze -> C, ReLU between)."""

    def __init__(self, channels: int, squeeze_channels: int) -> None:
        super().__init__()
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc1 = nn.Conv2d(channels, squeeze_channels, 1)
        self.fc2 = nn.Conv2d(squeeze_channels, channels, 1)
        self.activation = nn.ReLU()
        self.scale_activation = nn.Hardsigmoid()

    def forward(self, x: Tensor) -> Tensor:
        """(B, C, H, W) -> (B, C, H, W)."""
        scale = self.scale_activation(self.fc2(self.activation(self.fc1(self.avgpool(x)))))
        return scale * x


class InvertedResidual(nn.Module):
    """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride): [1x1 expand], depthwise conv,
    [squeeze-excite], linear 1x1 project; the input is added back when the shapes agree."""

    def __init__(self, spec: _Block) -> None:
        super().__init__()
        activation: type[nn.Module] = nn.Hardswish if spec.hardswish else nn.ReLU
        layers: list[nn.Module] = []
        if spec.expanded != spec.in_channels:
            layers.append(_ConvBNActivation(spec.in_channels, spec.expanded,
                                            activation=activation))
        layers.append(_ConvBNActivation(spec.expanded, spec.expanded, spec.kernel, spec.stride,
                                        groups=spec.expanded, activation=activation))
        if spec.squeeze_excite:
            layers.append(SqueezeExcitation(spec.expanded,
                                            _make_divisible(spec.expanded // 4)))
        layers.append(_ConvBNActivation(spec.expanded, spec.out_channels))
        self.block = nn.Sequential(*layers)
        self.use_res_connect = spec.stride == 1 and spec.in_channels == spec.out_channels

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        out = self.block(x)
        return out + x if self.use_res_connect else out


class MobileNetV3Small(nn.Module):
    """(B, 3, H, W) RGB images -> (B, num_classes) logits; torchvision's mobilenet_v3_small.

    Args:
        num_classes: outputs of the last Linear layer; ``None`` builds no classifier at all
            (``classifier`` is empty, ``forward`` equals ``features_vector`` and the state
            dict has no ``classifier.*`` keys), for use as an image encoder.
        dropout: dropout probability before the last Linear layer (training mode only).

    The input is downsampled 32 times (any H, W >= 1 work; 96x96 gives a 3x3 final map).
    """

    def __init__(self, num_classes: int | None = 1000, dropout: float = 0.2) -> None:
        super().__init__()
        last = _BLOCKS[-1].out_channels
        self.features = nn.Sequential(
            _ConvBNActivation(3, _STEM_CHANNELS, 3, stride=2, activation=nn.Hardswish),
            *(InvertedResidual(spec) for spec in _BLOCKS),
            _ConvBNActivation(last, FEATURES, activation=nn.Hardswish),
        )
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.classifier = nn.Sequential()
        if num_classes is not None:
            self.classifier = nn.Sequential(
                nn.Linear(FEATURES, _HIDDEN),
                nn.Hardswish(inplace=True),
                nn.Dropout(p=dropout, inplace=True),
                nn.Linear(_HIDDEN, num_classes),
            )
        self.num_classes = num_classes
        self._init_weights()

    def _init_weights(self) -> None:
        # torchvision's initialisation, so that training from scratch behaves as theirs.
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out")
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
            elif isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, 0.0, 0.01)
                nn.init.zeros_(module.bias)

    def features_vector(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) -> (B, FEATURES): the globally average-pooled last feature map,
        before the classifier."""
        return torch.flatten(self.avgpool(self.features(x)), 1)

    def forward(self, x: Tensor) -> Tensor:
        """(B, 3, H, W) -> (B, num_classes) logits, or (B, FEATURES) without a classifier."""
        return self.classifier(self.features_vector(x))


def _is_classifier_key(key: str) -> bool:
    return key.startswith("classifier.")


def _first_misfit(
    state: Mapping[str, object], expected: Mapping[str, Tensor], include_classifier: bool
) -> str | None:
    """The end of a sentence describing the first key of ``state`` that does not fit
    ``expected``, or None when every key fits."""
    for key, target in expected.items():
        if key not in state:
            # BatchNorm's own loader fills in a missing step counter, which some torchvision
            # checkpoints lack; it never changes an output.
            if key.endswith(".num_batches_tracked"):
                continue
            missing = sum(k not in state for k in expected
                          if not k.endswith(".num_batches_tracked"))
            return f"key {key!r} is missing ({missing} expected keys are missing in all)"
        value = state[key]
        if not isinstance(value, Tensor):
            return f"key {key!r} holds a {type(value).__name__}, not a tensor"
        if value.shape != target.shape:
            return (f"key {key!r} has shape {tuple(value.shape)} in the file but "
                    f"{tuple(target.shape)} in the model")
    for key in state:
        if key in expected or (not include_classifier and _is_classifier_key(key)):
            continue
        hint = ""
        if _is_classifier_key(key):
            hint = " (pass include_classifier=False to skip the classifier)"
        return f"key {key!r} is unexpected{hint}"
    return None


def load_torchvision_weights(
    model: MobileNetV3Small, path: str | Path, include_classifier: bool = True
) -> MobileNetV3Small:
    """Loads a local torchvision mobilenet_v3_small state dict (a ``torch.save`` file, such
    as ``mobilenet_v3_small-047dcff4.pth``) into ``model`` and returns ``model``.

    With ``include_classifier=False`` the file's ``classifier.*`` keys, if any, are ignored
    and the model's classifier keeps its values, so an encoder (``num_classes=None``) or a
    model with another number of classes takes the ImageNet features. Every other key must
    be in the file with the model's shape; nothing is downloaded.

    Raises:
        PretrainedWeightsError: the file is unreadable, not a state dict, or a key is
            missing, unexpected or of the wrong shape.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError) as exc:
        raise PretrainedWeightsError(
            f"Cannot read pretrained weights {str(path)!r}: {exc}") from exc
    if not isinstance(state, Mapping) or not all(isinstance(k, str) for k in state):
        raise PretrainedWeightsError(
            f"Pretrained weights {str(path)!r} hold a {type(state).__name__}, not a state dict "
            "(a mapping from parameter names to tensors as torchvision saves it).")
    expected = {k: v for k, v in model.state_dict().items()
                if include_classifier or not _is_classifier_key(k)}
    misfit = _first_misfit(state, expected, include_classifier)
    if misfit is not None:
        raise PretrainedWeightsError(
            f"Pretrained weights {str(path)!r} do not fit MobileNetV3-Small: {misfit}.")
    result = model.load_state_dict({k: state[k] for k in expected if k in state}, strict=False)
    # Checked above, so only the skipped classifier can be left out.
    assert not result.unexpected_keys
    assert all(_is_classifier_key(k) for k in result.missing_keys), result.missing_keys
    return model
