"""Every damaged or wrong weights file gives one short line that names the file and the fix,
never torch's advice to retry with weights_only=False, never a dump of the key list."""

from __future__ import annotations

import os

import pytest
import torch

from egagrasp import models
from egagrasp.errors import CheckpointError
from egagrasp.models.checkpoint import read
from egagrasp.models.hub import open_weights

TORCH_ADVICE = ("weights_only", "Weights only", "arbitrary code")


def _checkpoint_bytes(tmp_path) -> bytes:
    path = tmp_path / "full.pt"
    models.save(models.build("ggcnn2", in_channels=1), path)
    return path.read_bytes()


def _legacy_bytes(tmp_path) -> bytes:
    path = tmp_path / "legacy.pt"
    torch.save(models.build("ggcnn2", in_channels=1).state_dict(), path,
               _use_new_zipfile_serialization=False)
    return path.read_bytes()


class _Payload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _write(case: str, path, tmp_path) -> str:
    """Write a corrupted file of kind ``case``; return a phrase its error must contain."""
    if case == "empty":
        path.write_bytes(b"")
        return "file is empty (0 bytes): a partial download or an interrupted copy"
    if case == "truncated-zip":
        data = _checkpoint_bytes(tmp_path)
        path.write_bytes(data[: len(data) // 2])
        return "is truncated or damaged: a zip archive"
    if case == "truncated-legacy":
        data = _legacy_bytes(tmp_path)
        path.write_bytes(data[: len(data) // 3])
        return "is truncated: its data ends early"
    if case == "random":
        path.write_bytes(bytes(range(7, 256)) * 8)
        return "is not a PyTorch file: neither a zip archive nor a pickle"
    if case == "text":
        path.write_text("epoch 19 iou 0.98\nthese are not weights\n")
        return "is a text file, not a PyTorch checkpoint"
    if case == "git-lfs":
        path.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:0123\nsize 7\n")
        return "git lfs pull"
    if case == "html":
        path.write_text("<!DOCTYPE html><html><body>Sign in to download</body></html>")
        return "an HTML page"
    if case == "onnx":  # the first bytes of an exported ONNX file (ir_version, producer_name)
        path.write_bytes(b"\x08\x07\x12\x07pytorch\x1a\x052.13.0:\x8f\x01" + bytes(300))
        return "looks like an ONNX model, not a PyTorch file: name it *.onnx"
    if case == "malicious":
        torch.save({"w": torch.zeros(1), "x": _Payload(tmp_path / "marker")}, path)
        return "is not a plain state dict and is refused: it references posix.system"
    if case == "whole-model":
        torch.save(torch.nn.Sequential(torch.nn.Conv2d(1, 2, 3)), path)
        return "is refused: it holds a pickled torch.nn.modules.container.Sequential"
    if case == "not-a-state-dict":
        torch.save([torch.zeros(2), torch.ones(2)], path)
        return "holds neither an egagrasp checkpoint nor a plain state dict (a list)"
    if case == "other-architecture":
        torch.save(models.build("grconvnet", channels=16).state_dict(), path)
        return "not a ggcnn2 state dict: this looks like a GR-ConvNet state dict (115 keys); " \
               "pass --model grconvnet"
    raise AssertionError(case)


CASES = ["empty", "truncated-zip", "truncated-legacy", "random", "text", "git-lfs", "html",
         "onnx", "malicious", "whole-model", "not-a-state-dict", "other-architecture"]


@pytest.mark.parametrize("case", CASES)
def test_each_damaged_file_is_one_clear_line(case, tmp_path):
    path = tmp_path / f"weights-{CASES.index(case)}.pt"  # the case's name is not in the path
    phrase = _write(case, path, tmp_path)
    with pytest.raises(CheckpointError) as info:
        open_weights(path, model="ggcnn2")
    text = str(info.value)
    assert phrase in text
    assert str(path) in text  # names the file
    assert "\n" not in text and len(text) < 600
    assert not any(a in text for a in TORCH_ADVICE)
    assert not (tmp_path / "marker").exists()


@pytest.mark.parametrize("case", ["empty", "truncated-zip", "random", "text", "malicious"])
def test_checkpoint_reader_gives_the_same_messages(case, tmp_path):
    path = tmp_path / "last.pt"
    phrase = _write(case, path, tmp_path)
    for reader in (read, models.load):
        with pytest.raises(CheckpointError, match="last.pt") as info:
            reader(path)
        assert phrase in str(info.value)
        assert not any(a in str(info.value) for a in TORCH_ADVICE)


def test_text_file_no_longer_says_101(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("everything is fine\n")
    with pytest.raises(CheckpointError) as info:
        models.load(path)
    msg = str(info.value).replace(str(path), "FILE")  # the tmp path may hold "101" itself
    assert "101" not in msg and "'everything is fine'" in msg


def test_plain_state_dict_without_model_says_which_model(tmp_path):
    path = tmp_path / "sd.pt"
    torch.save(models.build("ggcnn", in_channels=1).state_dict(), path)
    with pytest.raises(CheckpointError) as info:
        open_weights(path)
    assert "say which architecture it is with --model" in str(info.value)
    assert "GG-CNN state dict (20 keys); pass --model ggcnn" in str(info.value)


def test_key_lists_are_capped(tmp_path):
    """Half the keys renamed: the message counts them and shows at most three names."""
    sd = models.build("grconvnet", channels=8).state_dict()
    renamed = {(f"module.{k}" if i % 2 else k): v for i, (k, v) in enumerate(sd.items())}
    path = tmp_path / "renamed.pt"
    torch.save(renamed, path)
    with pytest.raises(CheckpointError) as info:
        open_weights(path, model="grconvnet")
    text = str(info.value)
    assert "57 of the 115 tensors it needs are missing" in text
    assert "and 54 more" in text
    assert text.count("module.") <= 3


def test_unknown_architecture_is_said_briefly(tmp_path):
    path = tmp_path / "resnet.pt"
    torch.save({f"layer{i}.weight": torch.zeros(4, 4, 3, 3) for i in range(40)}, path)
    with pytest.raises(CheckpointError) as info:
        open_weights(path)
    assert "match no architecture egagrasp knows" in str(info.value)
    assert "and 37 more" in str(info.value)


def test_wrong_width_option_names_what_the_file_says(tmp_path):
    path = tmp_path / "g16.pt"
    torch.save(models.build("grconvnet", channels=16).state_dict(), path)
    with pytest.raises(CheckpointError) as info:
        open_weights(path, model="grconvnet", channels=32)
    text = str(info.value)
    assert "the file says in_channels=4 (RGB-D), channels=16" in text
    assert "conv1.weight is (16, 4, 9, 9) in the file, (32, 4, 9, 9) in the model" in text


def test_checkpoint_with_contradicting_options_is_refused(tmp_path):
    path = models.save(models.build("grconvnet", channels=8), tmp_path / "c.pt")
    assert open_weights(path, model="grconvnet", channels=8).model_config["options"] == {
        "channels": 8}
    with pytest.raises(CheckpointError, match="contradict"):
        open_weights(path, channels=16)
    with pytest.raises(CheckpointError, match="rebuilds itself"):
        open_weights(path, model="ggcnn2")
