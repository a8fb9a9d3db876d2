"""What a plain state dict tells is inferred (width, input channels, GG-CNN2 layout), so
``--model NAME`` alone opens it; old GG-CNN2 checkpoints rebuild with the layout they were
trained with."""

from __future__ import annotations

import pytest
import torch

from egagrasp import models
from egagrasp.models.hub import open_weights
from egagrasp.models.state_dicts import guess_architecture, infer_options

CHANNELS = {1: "d", 3: "rgb", 4: "drgb"}


@pytest.mark.parametrize("in_channels", [1, 3, 4])
@pytest.mark.parametrize(("model", "options"), [
    ("grconvnet", {"channels": 16}), ("grconvnet", {"channels": 8}), ("ggcnn", {}),
    ("ggcnn2", {}), ("ggcnn2", {"upsample": "transpose"}),
])
def test_model_name_alone_opens_any_published_variant(model, options, in_channels, tmp_path):
    ref = models.build(model, in_channels=in_channels, **options)
    path = tmp_path / "published.pt"
    torch.save(ref.state_dict(), path)
    net = open_weights(path, model=model)
    assert net.model_config["in_channels"] == in_channels
    for k, v in options.items():
        assert net.model_config["options"][k] == v
    assert net.preprocessing.channels == CHANNELS[in_channels]
    assert net.meta["inferred"]["in_channels"] == in_channels
    sd = net.state_dict()
    assert all(torch.equal(sd[k], v) for k, v in ref.state_dict().items())


def test_infer_options_reads_the_tensors():
    sd = models.build("grconvnet", in_channels=1, channels=16).state_dict()
    assert infer_options("grconvnet", sd) == {"in_channels": 1, "channels": 16}
    sd = models.build("ggcnn2", in_channels=4, filter_sizes=(8, 16, 24, 12),
                      l3_k_size=3).state_dict()
    assert infer_options("ggcnn2", sd) == {"in_channels": 4, "upsample": "bilinear",
                                           "filter_sizes": [8, 16, 24, 12], "l3_k_size": 3}
    sd = models.build("ggcnn2", upsample="transpose").state_dict()
    assert infer_options("ggcnn2", sd)["upsample"] == "transpose"
    sd = models.build("unet", base_channels=8).state_dict()
    assert infer_options("unet", sd) == {"in_channels": 4, "base_channels": 8}


def test_open_model_says_what_it_inferred(tmp_path):
    path = tmp_path / "grconvnet16.pt"
    torch.save(models.build("grconvnet", channels=16).state_dict(), path)
    lines = []
    net = models.open_model(path, model="grconvnet", log=lines.append)
    assert net.model_config["options"]["channels"] == 16
    assert lines == [f"egagrasp: {path}: grconvnet state dict; inferred from its weights: "
                     "in_channels=4 (RGB-D), channels=16"]
    lines.clear()
    models.open_model(path, model="grconvnet", log=lines.append, channels=16, in_channels=4)
    assert lines == [f"egagrasp: {path}: grconvnet state dict"]  # nothing left to infer


def test_guess_architecture_by_key_names():
    for name in ("grconvnet", "ggcnn", "ggcnn2", "se-resunet"):
        assert guess_architecture(models.build(name).state_dict()) == [name]
    assert guess_architecture(models.build("ggcnn2", upsample="transpose").state_dict()) == [
        "ggcnn2"]
    assert guess_architecture({"fc.weight": torch.zeros(2, 2)}) == []


# ------------------------------------------------------------------ GG-CNN2 layouts in configs


def test_ggcnn2_config_records_its_layout(tmp_path):
    net = models.build("ggcnn2", in_channels=4)
    assert net.model_config["options"] == {"upsample": "bilinear"}
    back = models.load(models.save(net, tmp_path / "new.pt"))
    assert back.model_config["options"]["upsample"] == "bilinear"


def test_old_ggcnn2_checkpoint_rebuilds_with_the_transposed_layout(tmp_path):
    """Checkpoints written before the layout option (e.g. the model card's ggcnn2 run) have
    ``options: {}`` and transposed-conv weights: they load as trained."""
    trained = models.build("ggcnn2", in_channels=4, upsample="transpose")
    path = models.save(trained, tmp_path / "best.pt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["model"]["options"] = {}  # what an older egagrasp wrote
    torch.save(ckpt, path)
    back = models.load(path)
    assert back.model_config["options"]["upsample"] == "transpose"
    assert "features.14.weight" in back.state_dict()
    x = torch.randn(1, 4, 32, 32)
    trained.eval()
    with torch.no_grad():
        torch.testing.assert_close(tuple(back(x)), tuple(trained(x)))
