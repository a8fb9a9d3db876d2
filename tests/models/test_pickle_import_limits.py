"""Sizes in a pickled whole model are checked against its storages before anything is made:
a few KB of pickle cannot make ``egagrasp convert`` allocate gigabytes, and a storage whose
element count disagrees with its bytes is refused as damaged.  Both torch formats."""

from __future__ import annotations

import collections
import contextlib
import io
import os
import pickle
import pickletools
import struct
import subprocess
import sys
import textwrap
import warnings
import zipfile
from pathlib import Path

import pytest
import torch
from authors_grconvnet import RELEASED, Released, build, registered, save_released
from torch import nn

from egagrasp.cli.main import main
from egagrasp.errors import CheckpointError
from egagrasp.models.pickle_import import RefusedPickle, read_pickled_model

FORMATS = pytest.mark.parametrize("legacy", [True, False], ids=["legacy", "zip"])
_TINY = Released("trained-models/tiny/epoch_01_iou_0.50", 4, 4, True)


def _authors_class() -> type:
    """A class pickled as the GR-ConvNet authors' model class."""
    return type("GenerativeResnet", (nn.Module,), {"__module__": "inference.models.grconvnet3",
                                                  "__qualname__": "GenerativeResnet"})


def _save(model: nn.Module, path, legacy: bool) -> None:
    with registered(model), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.save(model, path, _use_new_zipfile_serialization=not legacy)


def _broadcast_model(n: int = 20000) -> nn.Module:
    """``conv1.weight`` is an n×n stride-0 view of a one-element storage (4·n² bytes if
    expanded: 1.6 GB at n = 20000)."""
    model = _authors_class()()
    model.conv1 = nn.Conv2d(1, 1, 1, bias=False)
    model.conv1.weight = nn.Parameter(torch.ones(1).expand(n, n), requires_grad=False)
    return model


@FORMATS
def test_a_broadcast_view_is_refused_naming_the_tensor(legacy, tmp_path):
    path = tmp_path / "epoch_30_iou_0.97"
    model = _broadcast_model()
    assert model.conv1.weight.stride() == (0, 0)
    _save(model, path, legacy)
    # a ~3 KB file (the legacy one also holds the source code of the layer classes)
    assert path.stat().st_size < (200_000 if legacy else 4096)
    with pytest.raises(RefusedPickle) as info:
        read_pickled_model(path)
    text = str(info.value)
    assert "conv1.weight" in text and "20000×20000" in text and "broadcast" in text
    assert "400000000 elements over a storage of 1;" in text


_MEASURE = textwrap.dedent("""
    import resource, sys
    import torch  # imported before the baseline, with everything convert uses
    from egagrasp.cli.main import main
    import egagrasp.models.checkpoint, egagrasp.models.pickle_import

    def peak():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux

    warm, out, files = sys.argv[1], sys.argv[2], sys.argv[3:]
    assert main(["convert", warm, "--out", out]) == 0  # a benign file: every code path once
    for path in files:
        before = peak()
        rc = main(["convert", path, "--out", out + ".refused"])
        print("RESULT", rc, peak() - before, flush=True)
""")


def test_a_broadcast_view_does_not_allocate(tmp_path):
    """Peak RSS of a fresh process converting the 3 KB files (legacy and zip) grows by less
    than 200 MB; expanding the view would take 1.6 GB."""
    warm = tmp_path / _TINY.name
    save_released(build(_TINY), warm)
    files = []
    for legacy in (True, False):
        files.append(tmp_path / f"epoch_30_iou_0.97.{'legacy' if legacy else 'zip'}")
        _save(_broadcast_model(), files[-1], legacy)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", _MEASURE, str(warm), str(tmp_path / "o.pt"),
                           *map(str, files)], capture_output=True, text=True, timeout=300,
                          env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = [line.split()[1:] for line in proc.stdout.splitlines()
               if line.startswith("RESULT")]
    assert len(results) == 2, proc.stdout
    for (rc, grew), path in zip(results, files, strict=True):
        assert rc == "2", path
        assert int(grew) < 200 * 2**20, f"{path}: peak RSS grew by {int(grew) / 2**20:.0f} MB"
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 2, proc.stderr
    for line, path in zip(errors, files, strict=True):
        assert str(path) in line and "conv1.weight" in line and "broadcast" in line


@FORMATS
def test_tensors_sharing_one_storage_may_not_exceed_the_file(legacy, tmp_path):
    """Forty full-size views of one 64 KB storage: each alone fits, together they would be
    40× the storage in the file."""
    model = _authors_class()()
    base = torch.arange(16384, dtype=torch.float32)
    for i in range(40):
        model.register_buffer(f"b{i}", base.view(128, 128))
    path = tmp_path / "shared"
    _save(model, path, legacy)
    with pytest.raises(RefusedPickle, match=r"would take \d+ bytes, more than the 65536 bytes "
                       r"of storage in the file"):
        read_pickled_model(path)
    # one view of it is fine, and exact
    single = _authors_class()()
    single.register_buffer("b0", base.view(128, 128).t())
    _save(single, path, legacy)
    got = read_pickled_model(path).state_dict["b0"]
    assert torch.equal(got, base.view(128, 128).t())


# ------------------------------------------------------------------ hand-made storage records


class _Storage:
    def __init__(self, key: str, numel: int):
        self.key, self.numel = key, numel


class _Tensor:
    """Pickles as torch does a tensor: ``_rebuild_tensor_v2(storage, offset, size, stride,
    requires_grad, backward_hooks)``, with any offset/size/stride."""

    def __init__(self, storage: _Storage, offset: int, size: tuple, stride: tuple):
        self.args = (storage, offset, size, stride, False, collections.OrderedDict())

    def __reduce__(self):
        return (torch._utils._rebuild_tensor_v2, self.args)


class _Model:
    """Pickles as ``inference.models.grconvnet3.GenerativeResnet`` holding ``buffers``."""

    def __init__(self, buffers: dict):
        self._parameters = collections.OrderedDict()
        self._buffers = collections.OrderedDict(buffers)
        self._modules = collections.OrderedDict()
        self.training = False


class _Pickler(pickle.Pickler):
    def __init__(self, file, legacy: bool):
        super().__init__(file, protocol=2)
        self.legacy = legacy

    def persistent_id(self, obj):
        if isinstance(obj, _Storage):
            record = ("storage", torch.FloatStorage, obj.key, "cpu", obj.numel)
            return record + (None,) if self.legacy else record
        return None


def _write(path: Path, obj, storages: dict[str, torch.Tensor], legacy: bool) -> None:
    """``obj`` written in torch's own layout of either format (checked below against
    ``torch.load``), the storages' float32 data given separately."""
    cls = None
    if isinstance(obj, _Model):
        cls = type("GenerativeResnet", (_Model,), {"__module__": "inference.models.grconvnet3",
                                                  "__qualname__": "GenerativeResnet"})
        obj.__class__ = cls
    buf = io.BytesIO()
    with contextlib.nullcontext() if cls is None else _registered_class(cls):
        _Pickler(buf, legacy).dump(obj)
    if legacy:
        with open(path, "wb") as f:
            for header in (0x1950A86A20F9469CFC6C, 1001,
                           {"protocol_version": 1001, "little_endian": True,
                            "type_sizes": {"short": 2, "int": 4, "long": 4}}):
                pickle.dump(header, f, protocol=2)
            f.write(buf.getvalue())
            pickle.dump(list(storages), f, protocol=2)
            for data in storages.values():
                f.write(struct.pack("<q", data.numel()) + data.numpy().tobytes())
    else:
        with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
            zf.writestr("archive/data.pkl", buf.getvalue())
            zf.writestr("archive/byteorder", "little")
            for key, data in storages.items():
                zf.writestr(f"archive/data/{key}", data.numpy().tobytes())
            zf.writestr("archive/version", "3\n")


class _registered_class:
    def __init__(self, cls):
        import types

        self.fakes = {n: types.ModuleType(n) for n in ("inference", "inference.models",
                                                        "inference.models.grconvnet3")}
        self.fakes["inference.models.grconvnet3"].GenerativeResnet = cls

    def __enter__(self):
        sys.modules.update(self.fakes)

    def __exit__(self, *exc):
        for n in self.fakes:
            sys.modules.pop(n, None)


@FORMATS
def test_the_hand_made_files_are_torch_files(legacy, tmp_path):
    """The writer above makes what torch reads: a plain dict of two views of one storage."""
    st = _Storage("0", 6)
    data = torch.arange(6, dtype=torch.float32) * 1.5
    path = tmp_path / "plain.pt"
    _write(path, {"a": _Tensor(st, 1, (2, 2), (1, 2)), "b": _Tensor(st, 0, (6,), (1,))},
           {"0": data}, legacy)
    loaded = torch.load(path, weights_only=True)
    assert torch.equal(loaded["a"], torch.tensor([[1.5, 4.5], [3.0, 6.0]]))
    assert torch.equal(loaded["b"], data)


@FORMATS
@pytest.mark.parametrize("offset, size, stride, reach", [
    (2, (3,), (1,), 4),        # runs off the end
    (0, (2, 2), (1, 3), 4),    # its strides reach past the end
    (5, (0,), (1,), None),     # empty: no element to reach, accepted
    (0, (2, 2), (1, 2), None), # a transposed view inside the storage, accepted
])
def test_a_view_must_lie_inside_its_storage(legacy, offset, size, stride, reach, tmp_path):
    path = tmp_path / "view.pt"
    data = torch.arange(4, dtype=torch.float32) + 10
    _write(path, _Model({"w": _Tensor(_Storage("0", 4), offset, size, stride)}), {"0": data},
           legacy)
    if reach is None:
        got = read_pickled_model(path).state_dict["w"]
        assert torch.equal(got, data.as_strided(size, stride, offset))
        return
    with pytest.raises(RefusedPickle, match=rf"tensor w \(.*\) reaches element {reach} of "
                       r"storage 0, which has 4"):
        read_pickled_model(path)


def test_a_storage_record_larger_than_the_archive_is_refused_unread(tmp_path):
    """A zip whose records declare more bytes than the whole file holds (say, a deflated entry
    that would inflate to 100 MB) is refused from the directory, before decompressing."""
    path = tmp_path / "bomb.pt"
    numel = 25_000_000
    _write(path, _Model({"w": _Tensor(_Storage("0", numel), 0, (numel,), (1,))}),
           {"0": torch.zeros(1)}, legacy=False)
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for n, b in entries.items():
            if n == "archive/data/0":
                with zf.open(n, "w", force_zip64=True) as f:  # deflated zeros: ~100 KB
                    chunk = bytes(2**20)
                    for _ in range(numel * 4 // len(chunk)):
                        f.write(chunk)
                    f.write(bytes(numel * 4 % len(chunk)))
                continue
            zf.writestr(n, b)
    assert zipfile.ZipFile(path).getinfo("archive/data/0").compress_type == zipfile.ZIP_DEFLATED
    with pytest.raises(RefusedPickle, match=r"storages declare 100000000 bytes, more than the "
                       r"whole file \(\d+ bytes\)"):
        read_pickled_model(path)


# ------------------------------------------------------------------ damaged storages


def _storage_headers(path: Path) -> int:
    """Offset of the first storage's 8-byte element count in a legacy file (after its five
    pickles: magic, protocol, system info, the model, the storage keys)."""
    f = io.BytesIO(path.read_bytes())
    for _ in range(5):
        for _op in pickletools.genops(f):
            pass
    return f.tell()


@pytest.mark.parametrize("delta", [1, -1, 10**12], ids=["one-more", "one-fewer", "huge"])
def test_a_legacy_count_that_disagrees_with_its_record_is_refused(delta, tmp_path, capsys):
    """cornell ch16 ``epoch_30_iou_0.97`` with the first storage's element count edited."""
    src = tmp_path / "epoch_30_iou_0.97"
    save_released(build(RELEASED["cornell-ch16"]), src)
    data = bytearray(src.read_bytes())
    at = _storage_headers(src)
    (count,) = struct.unpack_from("<q", data, at)
    struct.pack_into("<q", data, at, count + delta)
    src.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as info:
        read_pickled_model(src)
    assert (f"storage {_first_key(src)} says it holds {count + delta} elements, but the "
            f"pickle declares {count}") in str(info.value)
    assert not isinstance(info.value, RefusedPickle)  # damaged, not hostile
    assert main(["convert", str(src), "--out", str(tmp_path / "o.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(src) in err and "download or copy it again" in err
    assert not (tmp_path / "o.pt").exists()


def _first_key(path: Path) -> str:
    f = io.BytesIO(path.read_bytes())
    for _ in range(4):
        for _op in pickletools.genops(f):
            pass
    return str(pickle.load(f)[0])


def test_a_legacy_storage_cut_short_is_refused(tmp_path):
    src = tmp_path / "epoch_30_iou_0.97"
    save_released(build(RELEASED["cornell-ch16"]), src)
    data = src.read_bytes()
    at = _storage_headers(src)
    # the first storage's count, then 100 bytes: inside the first storage or, when that one
    # is smaller (torch orders storages by key, a memory address: it varies from run to
    # run), inside a later one
    src.write_bytes(data[: at + 8 + 100])
    with pytest.raises(CheckpointError, match=r"epoch_30_iou_0\.97 is truncated(: storage "
                       r"\d+ needs \d+ bytes, \d+ are left| \(storage \d+ is missing\))"):
        read_pickled_model(src)


@pytest.mark.parametrize("cut", [4, -4], ids=["shorter", "longer"])
def test_a_zip_storage_whose_size_disagrees_with_its_record_is_refused(cut, tmp_path):
    src = tmp_path / "epoch_30_iou_0.97"
    save_released(build(_TINY), src, legacy=False)
    with zipfile.ZipFile(src) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    victim = next(n for n in entries if "/data/" in n)
    want = len(entries[victim])
    entries[victim] = entries[victim][:-cut] if cut > 0 else entries[victim] + bytes(-cut)
    with zipfile.ZipFile(src, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)
    key = victim.rsplit("/", 1)[-1]
    with pytest.raises(CheckpointError, match=rf"storage {key} has {want - cut} bytes in the "
                       rf"archive, but the pickle declares \d+ elements \({want} bytes\)"):
        read_pickled_model(src)
