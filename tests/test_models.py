"""The model zoo: registry, towers, the CNN-RNN (tiny variants, 64x64, CPU; never downloads weights)."""

from __future__ import annotations

from urllib.error import URLError

import pytest
import torch
import torchvision

import baselines
from baselines import cnn_rnn, towers
from benchmark.labels.directions import terminate
from benchmark.registry import create_model, example_batch, list_models, model_info
from benchmark.errors import UnknownModelError
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH, STOP

TINY = dict(hidden=32, fc_width=64)


@pytest.fixture(autouse=True)
def _no_downloads(offline):
    """Every test here runs offline, TORCH_HOME in tmp (the ``offline`` fixture of conftest.py)."""


def batch_for(name, batch_size=2, size=(64, 64)):
    return example_batch(name, generator=torch.Generator().manual_seed(0), batch_size=batch_size, size=size)


# ------------------------------------------------------------------------------------------------ registry


def test_paper_models_registered():
    assert {"alexnet", "alexnet_depth", "resnet", "resnet_depth"} <= set(list_models())
    assert list_models() == sorted(list_models())
    assert "alexnet" in list_models() and baselines.cnn_rnn.alexnet is cnn_rnn.alexnet


@pytest.mark.parametrize("name", list_models("network"))
def test_every_registered_model_shapes(name):
    torch.manual_seed(0)
    model = create_model(name, tiny=True).eval()
    batch = batch_for(name)
    info = model_info(name)
    assert batch["image"].shape[1] == info["input_contract"]["image_channels"]
    logits = model(batch)
    if hasattr(model, "decode_output"):  # its own output (the regression's velocities), decoded by the model
        assert logits.shape[:2] == (2, SEQUENCE_LENGTH) and logits.dtype == torch.float32
        assert torch.equal(model.decode_output(logits), model.predict(batch))
    else:
        assert logits.shape == (2, SEQUENCE_LENGTH, NUM_CLASSES) and logits.dtype == torch.float32
    features = model.forward_features(batch)
    assert features.ndim == 2 and features.shape[0] == 2
    labels = model.predict(batch)
    assert labels.shape == (2, SEQUENCE_LENGTH) and labels.dtype == torch.int64
    assert torch.equal(labels, terminate(labels))
    assert ((labels >= 0) & (labels < NUM_CLASSES)).all()
    assert isinstance(info["num_params"], int) and info["num_params"] > 0
    assert info["description"]


def test_backward_runs_and_logits_can_be_negative():
    torch.manual_seed(0)
    model = create_model("resnet", **TINY)
    logits = model(batch_for("resnet"))
    assert (logits < 0).any()  # g is linear on h: cross entropy sees signed logits
    loss = torch.nn.functional.cross_entropy(logits.reshape(-1, NUM_CLASSES), torch.zeros(12, dtype=torch.long))
    loss.backward()
    assert model.image_tower.first_conv.weight.grad is not None
    assert model.rnn_step.weight.grad is not None


def test_unknown_model_lists_known_names():
    with pytest.raises(UnknownModelError) as err:
        create_model("vgg_does_not_exist")
    assert isinstance(err.value, KeyError)
    message = str(err.value)
    assert "vgg_does_not_exist" in message
    assert ", ".join(sorted(list_models())) in message
    with pytest.raises(KeyError):
        model_info("nope")


def test_model_info_contract_and_param_count():
    info = model_info("alexnet_depth")
    contract = info["input_contract"]
    assert contract["inputs"] == ["rgb", "mask", "depth", "force_image"]
    assert contract["image_channels"] == 5 and contract["force_image_channels"] == 3
    assert model_info("resnet")["input_contract"]["image_channels"] == 4
    # two AlexNets without fc8 (2 x 57.0M) + the M filters (64 x 11 x 11)
    # + W0 (8192 x 1000) + W ((8192 + 1000) x 1000) + g (1000 x 18), with biases
    with torch.device("meta"):
        alexnet_fc7 = sum(p.numel() for p in torchvision.models.alexnet().parameters()) - (4096 * 1000 + 1000)
    d = 2 * 4096
    rnn = (d * 1000 + 1000) + ((d + 1000) * 1000 + 1000) + (1000 * 18 + 18)
    assert model_info("alexnet")["num_params"] == 2 * alexnet_fc7 + 64 * 11 * 11 + rnn
    assert model_info("alexnet")["num_params"] is model_info("alexnet")["num_params"]  # cached


def test_kwargs_reach_the_config():
    model = create_model("alexnet", hidden=32, fc_width=64, steps=4)
    assert model.config.hidden == 32 and model.rnn_step.weight.shape == (32, 128 + 32)
    assert model(batch_for("alexnet")).shape == (2, 4, NUM_CLASSES)


# ------------------------------------------------------------------------------------------------ the RNN


def test_recurrent_matrix_starts_as_identity():
    model = create_model("alexnet", **TINY)
    d = model.feature_dim
    w = model.rnn_step.weight.detach()  # (hidden, D + hidden)
    assert torch.equal(w[:, d:], torch.eye(32))
    assert w[:, :d].std().item() == pytest.approx(model.config.input_init_std, rel=0.2)
    assert torch.equal(model.rnn_step.bias.detach(), torch.zeros(32))


def test_recurrence_shares_weights_and_feeds_hidden():
    """With zero I-weights, h_t = ReLU(h_{t-1}) = h_0 (identity), so every step emits the same logits."""
    model = create_model("alexnet", **TINY).eval()
    with torch.no_grad():
        model.rnn_step.weight[:, : model.feature_dim].zero_()
    logits = model(batch_for("alexnet"))
    assert torch.allclose(logits, logits[:, :1].expand_as(logits))


def test_greedy_decoding_stops_at_stop():
    model = create_model("resnet", **TINY).eval()
    forced = torch.full((2, SEQUENCE_LENGTH, NUM_CLASSES), -5.0)
    forced[:, :, 3] = 5.0  # direction 3 everywhere ...
    forced[0, 2, STOP] = 10.0  # ... but sample 0 says stop at step 2
    model.forward = lambda batch: forced  # the head's output, forced
    labels = model.predict(batch_for("resnet"))
    assert labels[0].tolist() == [3, 3, STOP, STOP, STOP, STOP]
    assert labels[1].tolist() == [3] * SEQUENCE_LENGTH


def test_terminate():
    labels = torch.tensor([[1, STOP, 2, 3, STOP, 4], [STOP, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5]])
    assert terminate(labels).tolist() == [
        [1, STOP, STOP, STOP, STOP, STOP], [STOP] * 6, [0, 1, 2, 3, 4, 5]
    ]


def test_force_pretrained_must_be_explicit_for_a_resnet_file(tmp_path):
    with pytest.raises(ValueError, match="force_pretrained"):
        config = cnn_rnn.CnnRnnConfig(image_tower="resnet18", pretrained=str(tmp_path / "r.pth"))
        config.resolved_force_pretrained()


# ------------------------------------------------------------------------------------------------ towers


@pytest.mark.parametrize("arch,in_channels,out_dim", [("alexnet", 4, 4096), ("resnet18", 5, 512)])
def test_tower_outputs_at_small_and_full_size(arch, in_channels, out_dim):
    tower = towers.ImageTower(arch, in_channels).eval()
    for size in (64, 227 if arch == "alexnet" else 224):
        with torch.no_grad():
            out = tower(torch.rand(1, in_channels, size, size))
        assert out.shape == (1, out_dim)
    if arch == "alexnet":
        assert (out >= 0).all()  # fc7 after its ReLU


def test_widened_conv_keeps_rgb_and_draws_extra_channels():
    torch.manual_seed(0)
    conv = torchvision.models.resnet18().conv1  # (64, 3, 7, 7)
    wide = towers.widen_conv(conv, 5)
    assert wide.weight.shape == (64, 5, 7, 7) and wide.stride == conv.stride and wide.padding == conv.padding
    assert torch.equal(wide.weight[:, :3], conv.weight)
    extra = wide.weight[:, 3:].detach()  # 64 * 2 * 49 = 6272 draws
    assert abs(extra.mean().item()) < 0.01 * 0.2
    assert extra.std().item() == pytest.approx(0.01, rel=0.2)


def test_extra_channel_init_in_the_image_tower():
    torch.manual_seed(0)
    tower = towers.ImageTower("alexnet", 5)
    w = tower.first_conv.weight.detach()  # (64, 5, 11, 11)
    assert w.shape == (64, 5, 11, 11)
    extra = w[:, 3:]
    assert abs(extra.mean().item()) < 0.002 and extra.std().item() == pytest.approx(0.01, rel=0.2)


def test_alexnet_from_scratch_keeps_the_activation_scale():
    # He init: each conv / fc + ReLU keeps E[x^2] in expectation, so fc7's mean square stays within a small
    # factor of the input's (torchvision's default init divides it by ~6 per layer: ~1e-5 after seven).
    torch.manual_seed(0)
    tower = towers.ImageTower("alexnet", 3, fc_width=512).eval()
    x = torch.randn(64, 3, 64, 64)
    with torch.no_grad():
        out = tower(x)
    ratio = out.pow(2).mean().item() / x.pow(2).mean().item()
    assert 0.05 < ratio < 20.0


def _fake_imagenet(arch):
    torch.manual_seed(123)
    return (torchvision.models.alexnet() if arch == "alexnet" else torchvision.models.resnet18()).state_dict()


@pytest.mark.parametrize("arch", ["resnet18"])  # AlexNet's 244 MB file would be slow; see the imagenet test
def test_local_state_dict_loads_and_rgb_filters_survive_widening(arch, tmp_path):
    state = _fake_imagenet(arch)
    path = tmp_path / f"{arch}.pth"
    torch.save(state, path)
    tower = towers.ImageTower(arch, 4, pretrained=str(path))
    first = "features.0.weight" if arch == "alexnet" else "conv1.weight"
    assert torch.equal(tower.first_conv.weight[:, :3], state[first])  # RGB filters kept after widening
    own = tower.net.state_dict()
    for key, value in state.items():
        if key != first and not key.startswith(("classifier.6.", "fc.")):
            assert torch.equal(own[key], value), key


def test_state_dict_without_final_layer_is_accepted(tmp_path):
    state = {k: v for k, v in _fake_imagenet("resnet18").items() if not k.startswith("fc.")}
    torch.save({"state_dict": state}, tmp_path / "r.ckpt")  # wrapped in a checkpoint dict too
    tower = towers.ImageTower("resnet18", 4, pretrained=str(tmp_path / "r.ckpt"))
    assert torch.equal(tower.net.layer1[0].conv1.weight, state["layer1.0.conv1.weight"])


def test_missing_or_bad_state_dict_names_the_file(tmp_path):
    missing = tmp_path / "nowhere" / "alexnet.pth"
    with pytest.raises(towers.PretrainedWeightsError, match="alexnet.pth"):
        towers.ImageTower("alexnet", 4, pretrained=str(missing))
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(towers.PretrainedWeightsError, match="garbage.pth"):
        towers.ImageTower("alexnet", 4, pretrained=str(garbage))
    wrong = tmp_path / "resnet_as_alexnet.pth"
    resnet_like = {k: v for k, v in _fake_imagenet("resnet18").items() if k.startswith("layer1.0.")}
    torch.save(resnet_like, wrong)
    with pytest.raises(towers.PretrainedWeightsError, match="resnet_as_alexnet.pth.*missing keys"):
        towers.ImageTower("alexnet", 4, pretrained=str(wrong))


def test_imagenet_offline_says_how_to_pass_a_local_file():
    with pytest.raises(towers.PretrainedWeightsError) as err:
        create_model("alexnet", pretrained="imagenet")
    message = str(err.value)
    assert "--pretrained PATH" in message and "state dict" in message and "torchvision" in message
    assert isinstance(err.value.__cause__, URLError)


@pytest.mark.parametrize("arch", ["alexnet", "resnet18"])
def test_imagenet_weights_api_is_used(arch, monkeypatch):
    """A simulated download: the weights API's state dict lands in the tower, RGB filters kept."""
    state = _fake_imagenet(arch)
    urls = []

    def fake_download(url, *args, **kwargs):
        urls.append(url)
        return state

    monkeypatch.setattr(torchvision.models._api, "load_state_dict_from_url", fake_download)
    tower = towers.ImageTower(arch, 5, pretrained="imagenet")
    weights = torchvision.models.AlexNet_Weights if arch == "alexnet" else torchvision.models.ResNet18_Weights
    assert urls == [weights.IMAGENET1K_V1.url]
    first = "features.0.weight" if arch == "alexnet" else "conv1.weight"
    assert torch.equal(tower.first_conv.weight[:, :3], state[first])
    assert tower.first_conv.weight.shape[1] == 5
    if arch == "alexnet":
        assert torch.equal(tower.net.classifier[4].weight, state["classifier.4.weight"])  # fc7 kept


# ------------------------------------------------------------------------------------------------ image dropout


def test_image_dropout_zeroes_whole_rows_in_training_only():
    """Modality dropout: p = 1 in training makes I's image part zero (the prediction ignores the image);
    in eval mode the model is the same function as at p = 0."""
    torch.manual_seed(0)
    dropped = create_model("resnet", image_dropout=1.0, **TINY)
    plain = create_model("resnet", **TINY)
    batch = batch_for("resnet")
    other = dict(batch, image=torch.rand_like(batch["image"]))  # a different image, the same force
    dropped.train()
    feats = dropped.forward_features(batch)
    n_image = dropped.image_tower.out_dim
    assert torch.count_nonzero(feats[:, :n_image]) == 0 and torch.count_nonzero(feats[:, n_image:]) > 0
    plain.load_state_dict(dropped.state_dict())  # the same weights and BatchNorm statistics
    dropped.eval(), plain.eval()
    with torch.no_grad():
        assert torch.equal(dropped(batch), plain(batch))
        assert not torch.equal(dropped(batch), dropped(other))  # at test time the image counts


def test_image_dropout_rate_is_validated():
    with pytest.raises(ValueError, match="image_dropout"):
        create_model("alexnet", image_dropout=1.5, **TINY)
