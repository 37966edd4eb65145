"""MobileNetV3-Small against torchvision's mobilenet_v3_small: parameter count, every state
dict key and shape, forward shapes, and loading torchvision-style checkpoints."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from benchmark.errors import PedbenchError
from predictors.models.mobilenet import (
    FEATURES,
    DepthwiseConv2d,
    MobileNetV3Small,
    PretrainedWeightsError,
    load_torchvision_weights,
)

# torchvision's mobilenet_v3_small state dict, written out by hand from its definition
# (torchvision/models/mobilenetv3.py, torchvision/ops/misc.py) rather than from this
# implementation. One row per module: "conv" is a bias-free Conv2d (weight only), "se" a
# squeeze-excite Conv2d (weight and bias), "bn" a BatchNorm2d of C channels (weight, bias,
# running_mean, running_var, num_batches_tracked), "linear" a Linear (weight and bias).
# Squeeze widths are _make_divisible(expanded // 4, 8): 16->8, 96->24, 240->64, 120->32,
# 144->40, 288->72, 576->144.
_TORCHVISION_MODULES: list[tuple[str, str, tuple[int, ...]]] = [
    ("features.0.0", "conv", (16, 3, 3, 3)), ("features.0.1", "bn", (16,)),
    # block 1: 16 -> 16, no expansion (expanded == input), SE, stride 2
    ("features.1.block.0.0", "conv", (16, 1, 3, 3)), ("features.1.block.0.1", "bn", (16,)),
    ("features.1.block.1.fc1", "se", (8, 16, 1, 1)),
    ("features.1.block.1.fc2", "se", (16, 8, 1, 1)),
    ("features.1.block.2.0", "conv", (16, 16, 1, 1)), ("features.1.block.2.1", "bn", (16,)),
    # block 2: 16 -> 72 -> 24, k3, no SE
    ("features.2.block.0.0", "conv", (72, 16, 1, 1)), ("features.2.block.0.1", "bn", (72,)),
    ("features.2.block.1.0", "conv", (72, 1, 3, 3)), ("features.2.block.1.1", "bn", (72,)),
    ("features.2.block.2.0", "conv", (24, 72, 1, 1)), ("features.2.block.2.1", "bn", (24,)),
    # block 3: 24 -> 88 -> 24, k3, no SE
    ("features.3.block.0.0", "conv", (88, 24, 1, 1)), ("features.3.block.0.1", "bn", (88,)),
    ("features.3.block.1.0", "conv", (88, 1, 3, 3)), ("features.3.block.1.1", "bn", (88,)),
    ("features.3.block.2.0", "conv", (24, 88, 1, 1)), ("features.3.block.2.1", "bn", (24,)),
    # block 4: 24 -> 96 -> 40, k5, SE 24
    ("features.4.block.0.0", "conv", (96, 24, 1, 1)), ("features.4.block.0.1", "bn", (96,)),
    ("features.4.block.1.0", "conv", (96, 1, 5, 5)), ("features.4.block.1.1", "bn", (96,)),
    ("features.4.block.2.fc1", "se", (24, 96, 1, 1)),
    ("features.4.block.2.fc2", "se", (96, 24, 1, 1)),
    ("features.4.block.3.0", "conv", (40, 96, 1, 1)), ("features.4.block.3.1", "bn", (40,)),
    # blocks 5 and 6: 40 -> 240 -> 40, k5, SE 64
    *[row for i in (5, 6) for row in [
        (f"features.{i}.block.0.0", "conv", (240, 40, 1, 1)),
        (f"features.{i}.block.0.1", "bn", (240,)),
        (f"features.{i}.block.1.0", "conv", (240, 1, 5, 5)),
        (f"features.{i}.block.1.1", "bn", (240,)),
        (f"features.{i}.block.2.fc1", "se", (64, 240, 1, 1)),
        (f"features.{i}.block.2.fc2", "se", (240, 64, 1, 1)),
        (f"features.{i}.block.3.0", "conv", (40, 240, 1, 1)),
        (f"features.{i}.block.3.1", "bn", (40,)),
    ]],
    # block 7: 40 -> 120 -> 48, k5, SE 32
    ("features.7.block.0.0", "conv", (120, 40, 1, 1)), ("features.7.block.0.1", "bn", (120,)),
    ("features.7.block.1.0", "conv", (120, 1, 5, 5)), ("features.7.block.1.1", "bn", (120,)),
    ("features.7.block.2.fc1", "se", (32, 120, 1, 1)),
    ("features.7.block.2.fc2", "se", (120, 32, 1, 1)),
    ("features.7.block.3.0", "conv", (48, 120, 1, 1)), ("features.7.block.3.1", "bn", (48,)),
    # block 8: 48 -> 144 -> 48, k5, SE 40
    ("features.8.block.0.0", "conv", (144, 48, 1, 1)), ("features.8.block.0.1", "bn", (144,)),
    ("features.8.block.1.0", "conv", (144, 1, 5, 5)), ("features.8.block.1.1", "bn", (144,)),
    ("features.8.block.2.fc1", "se", (40, 144, 1, 1)),
    ("features.8.block.2.fc2", "se", (144, 40, 1, 1)),
    ("features.8.block.3.0", "conv", (48, 144, 1, 1)), ("features.8.block.3.1", "bn", (48,)),
    # block 9: 48 -> 288 -> 96, k5, SE 72, stride 2
    ("features.9.block.0.0", "conv", (288, 48, 1, 1)), ("features.9.block.0.1", "bn", (288,)),
    ("features.9.block.1.0", "conv", (288, 1, 5, 5)), ("features.9.block.1.1", "bn", (288,)),
    ("features.9.block.2.fc1", "se", (72, 288, 1, 1)),
    ("features.9.block.2.fc2", "se", (288, 72, 1, 1)),
    ("features.9.block.3.0", "conv", (96, 288, 1, 1)), ("features.9.block.3.1", "bn", (96,)),
    # blocks 10 and 11: 96 -> 576 -> 96, k5, SE 144
    *[row for i in (10, 11) for row in [
        (f"features.{i}.block.0.0", "conv", (576, 96, 1, 1)),
        (f"features.{i}.block.0.1", "bn", (576,)),
        (f"features.{i}.block.1.0", "conv", (576, 1, 5, 5)),
        (f"features.{i}.block.1.1", "bn", (576,)),
        (f"features.{i}.block.2.fc1", "se", (144, 576, 1, 1)),
        (f"features.{i}.block.2.fc2", "se", (576, 144, 1, 1)),
        (f"features.{i}.block.3.0", "conv", (96, 576, 1, 1)),
        (f"features.{i}.block.3.1", "bn", (96,)),
    ]],
    ("features.12.0", "conv", (576, 96, 1, 1)), ("features.12.1", "bn", (576,)),
    ("classifier.0", "linear", (1024, 576)),
    ("classifier.3", "linear", (1000, 1024)),
]
# 34 conv-BN units (1 + 2 + 2 * 3 + 8 * 3 + 1), 9 squeeze-excites, 2 Linear layers.
_TORCHVISION_KEYS = 34 * (1 + 5) + 9 * 2 * 2 + 2 * 2


def _expand(rows: list[tuple[str, str, tuple[int, ...]]]) -> dict[str, tuple[int, ...]]:
    shapes: dict[str, tuple[int, ...]] = {}
    for prefix, kind, shape in rows:
        if kind == "conv":
            shapes[f"{prefix}.weight"] = shape
        elif kind in ("se", "linear"):
            shapes[f"{prefix}.weight"] = shape
            shapes[f"{prefix}.bias"] = shape[:1]
        else:
            assert kind == "bn"
            for name in ("weight", "bias", "running_mean", "running_var"):
                shapes[f"{prefix}.{name}"] = shape
            shapes[f"{prefix}.num_batches_tracked"] = ()
    return shapes


def _model(seed: int, **kwargs: int | float | None) -> MobileNetV3Small:
    torch.manual_seed(seed)
    return MobileNetV3Small(**kwargs).eval()  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def images() -> torch.Tensor:
    return torch.rand(2, 3, 96, 96, generator=torch.Generator().manual_seed(0))


def test_parameter_count_is_torchvisions() -> None:
    model = MobileNetV3Small(num_classes=1000)
    assert sum(p.numel() for p in model.parameters()) == 2_542_856
    # Without the classifier: 576*1024 + 1024 + 1024*1000 + 1000 fewer.
    encoder = MobileNetV3Small(num_classes=None)
    assert sum(p.numel() for p in encoder.parameters()) == 2_542_856 - 1_615_848


def test_state_dict_keys_and_shapes_are_torchvisions() -> None:
    expected = _expand(_TORCHVISION_MODULES)
    assert len(expected) == _TORCHVISION_KEYS == 244
    state = MobileNetV3Small().state_dict()
    assert {k: tuple(v.shape) for k, v in state.items()} == expected
    assert list(state) == list(expected)  # same order too, as load_state_dict reports it
    encoder_keys = set(MobileNetV3Small(num_classes=None).state_dict())
    assert encoder_keys == {k for k in expected if not k.startswith("classifier.")}


def test_layers_and_initialisation_follow_torchvision() -> None:
    model = MobileNetV3Small()
    norms = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(norms) == 34
    assert all(m.eps == 0.001 and m.momentum == 0.01 for m in norms)
    assert all(bool((m.weight == 1).all() and (m.bias == 0).all()) for m in norms)
    assert sum(isinstance(m, torch.nn.Hardsigmoid) for m in model.modules()) == 9
    # Hardswish: stem, blocks 4-11 (two each), last conv, classifier; ReLU: blocks 1-3, SEs.
    assert sum(isinstance(m, torch.nn.Hardswish) for m in model.modules()) == 1 + 16 + 1 + 1
    assert sum(isinstance(m, torch.nn.ReLU) for m in model.modules()) == 1 + 2 + 2 + 9
    linear = model.classifier[0]
    assert isinstance(linear, torch.nn.Linear)
    assert abs(float(linear.weight.detach().std()) - 0.01) < 0.001
    assert float(linear.bias.detach().abs().max()) == 0.0
    head = model.features[12][0]
    assert isinstance(head, torch.nn.Conv2d)
    # kaiming normal, fan_out = 576 outputs * 1 * 1: std = sqrt(2 / 576).
    assert abs(float(head.weight.detach().std()) - (2 / 576) ** 0.5) < 0.005


def test_forward_shapes_finite_and_deterministic(images: torch.Tensor) -> None:
    model = _model(0)
    with torch.inference_mode():
        logits = model(images)
        again = model(images)
        features = model.features_vector(images)
    assert logits.shape == (2, 1000)
    assert bool(torch.isfinite(logits).all())
    assert torch.equal(logits, again)
    assert features.shape == (2, FEATURES) == (2, 576)
    assert bool(torch.isfinite(features).all())
    encoder = _model(0, num_classes=None)
    encoder.features.load_state_dict(model.features.state_dict())
    with torch.inference_mode():
        assert torch.equal(encoder(images), features)


def test_training_step_backpropagates(images: torch.Tensor) -> None:
    model = _model(0, num_classes=3).train()
    loss = model(images).logsumexp(1).mean()
    loss.backward()
    assert all(p.grad is not None and bool(torch.isfinite(p.grad).all())
               for p in model.parameters())



@pytest.mark.parametrize(("size", "kernel", "stride"),
                         [(2, 5, 1), (3, 5, 1), (3, 5, 2), (4, 5, 2), (1, 3, 1), (5, 3, 2)])
def test_depthwise_gradients_equal_torchs(size: int, kernel: int, stride: int) -> None:
    """Where the kernel overhangs the map, the weight gradient is summed tap by tap; the
    forward values and the input gradient are torch's own, the weight gradient agrees
    with torch's to rounding."""
    generator = torch.Generator().manual_seed(size * 10 + kernel + stride)
    x = torch.randn(6, 8, size, size, generator=generator).contiguous(
        memory_format=torch.channels_last)
    conv = DepthwiseConv2d(8, 8, kernel, stride, padding=(kernel - 1) // 2, groups=8,
                           bias=False)
    plain = torch.nn.Conv2d(8, 8, kernel, stride, padding=(kernel - 1) // 2, groups=8,
                            bias=False)
    plain.weight = torch.nn.Parameter(conv.weight.detach().clone())
    upstream = torch.randn(6, 8, *conv(x).shape[-2:], generator=generator)
    results = []
    for module in (conv, plain):
        inputs = x.clone().requires_grad_()
        out = module(inputs)
        (out * upstream).sum().backward()
        results.append((out.detach(), inputs.grad, module.weight.grad))
    (out, grad_x, grad_w), (out_ref, grad_x_ref, grad_w_ref) = results
    assert torch.equal(out, out_ref)
    assert torch.equal(grad_x, grad_x_ref)
    torch.testing.assert_close(grad_w, grad_w_ref, rtol=1e-5, atol=1e-5)
    assert float(grad_w.abs().sum()) > 0


def test_depthwise_layers_are_depthwise_conv2d() -> None:
    """Every depthwise conv is a DepthwiseConv2d (an nn.Conv2d: names and shapes as
    torchvision's), and no other conv is."""
    model = MobileNetV3Small()
    convs = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    depthwise = [m for m in convs if isinstance(m, DepthwiseConv2d)]
    assert len(depthwise) == 11
    assert all(m.groups == m.in_channels == m.out_channels > 1 for m in depthwise)
    assert all(m.groups == 1 for m in convs if not isinstance(m, DepthwiseConv2d))


def test_load_round_trip(tmp_path: Path, images: torch.Tensor) -> None:
    source = _model(1)
    # Non-trivial BN statistics, so that the buffers matter to the comparison.
    source.train()
    with torch.no_grad():
        source(images)
    source.eval()
    path = tmp_path / "mobilenet_v3_small.pth"
    torch.save(source.state_dict(), path)
    target = _model(2)
    with torch.inference_mode():
        assert not torch.allclose(target(images), source(images))
        assert load_torchvision_weights(target, path) is target
        assert torch.equal(target(images), source(images))
    assert all(torch.equal(v, target.state_dict()[k]) for k, v in source.state_dict().items())


def test_load_without_classifier(tmp_path: Path, images: torch.Tensor) -> None:
    source = _model(1)
    path = tmp_path / "features_only.pth"
    torch.save({k: v for k, v in source.state_dict().items()
                if not k.startswith("classifier.")}, path)
    target = _model(2, num_classes=7)
    classifier_before = {k: v.clone() for k, v in target.classifier.state_dict().items()}
    load_torchvision_weights(target, path, include_classifier=False)
    with torch.inference_mode():
        assert torch.equal(target.features_vector(images), source.features_vector(images))
    assert all(torch.equal(v, target.classifier.state_dict()[k])
               for k, v in classifier_before.items())
    # A full checkpoint into an encoder: the file's classifier is skipped.
    full = tmp_path / "full.pth"
    torch.save(source.state_dict(), full)
    encoder = load_torchvision_weights(_model(3, num_classes=None), full,
                                       include_classifier=False)
    with torch.inference_mode():
        assert torch.equal(encoder(images), source.features_vector(images))


def test_load_tolerates_missing_batch_counters(tmp_path: Path) -> None:
    path = tmp_path / "old.pth"
    torch.save({k: v for k, v in _model(1).state_dict().items()
                if not k.endswith("num_batches_tracked")}, path)
    load_torchvision_weights(_model(2), path)


@pytest.mark.parametrize(
    ("edit", "include_classifier", "words"),
    [
        (lambda s: s.__setitem__("features.4.block.2.fc1.weight", torch.zeros(16, 96, 1, 1)),
         True, ["'features.4.block.2.fc1.weight'", "(16, 96, 1, 1)", "(24, 96, 1, 1)"]),
        (lambda s: s.pop("features.12.1.running_var"), True,
         ["'features.12.1.running_var'", "missing"]),
        (lambda s: s.__setitem__("features.13.0.weight", torch.zeros(1)), True,
         ["'features.13.0.weight'", "unexpected"]),
        (lambda s: s.pop("classifier.3.bias"), True, ["'classifier.3.bias'", "missing"]),
        (lambda s: s.__setitem__("classifier.3.weight", torch.zeros(10, 1024)), True,
         ["'classifier.3.weight'", "(10, 1024)"]),
    ],
    ids=["wrong-shape", "missing", "unexpected", "missing-classifier", "other-classes"],
)
def test_misfit_names_file_and_key(
    tmp_path: Path,
    edit: object,
    include_classifier: bool,
    words: list[str],
) -> None:
    state = dict(_model(1).state_dict())
    edit(state)  # type: ignore[operator]
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    model = _model(2)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(PretrainedWeightsError) as caught:
        load_torchvision_weights(model, path, include_classifier=include_classifier)
    message = str(caught.value)
    assert isinstance(caught.value, PedbenchError)
    assert str(path) in message and message.count(".") >= 1 and "\n" not in message
    for word in words:
        assert word in message
    # Nothing was loaded from a file that does not fit.
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in before.items())


def test_classifier_misfit_suggests_skipping_it(tmp_path: Path) -> None:
    path = tmp_path / "full.pth"
    torch.save(_model(1).state_dict(), path)
    with pytest.raises(PretrainedWeightsError, match="include_classifier=False"):
        load_torchvision_weights(_model(2, num_classes=None), path)
    ten = _model(2, num_classes=10)
    with pytest.raises(PretrainedWeightsError, match=r"classifier\.3\.weight"):
        load_torchvision_weights(ten, path)
    load_torchvision_weights(ten, path, include_classifier=False)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(PretrainedWeightsError, match="absent.pth"):
        load_torchvision_weights(_model(1), tmp_path / "absent.pth")
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(PretrainedWeightsError, match="garbage.pth"):
        load_torchvision_weights(_model(1), garbage)
    wrapped = tmp_path / "wrapped.pth"
    torch.save([torch.zeros(1)], wrapped)
    with pytest.raises(PretrainedWeightsError, match="not a state dict"):
        load_torchvision_weights(_model(1), wrapped)
