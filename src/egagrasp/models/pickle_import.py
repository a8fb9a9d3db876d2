"""Read the weights out of a pickled whole-model file without running anything in it.

The GR-ConvNet authors distribute their trained models as ``torch.save(model)`` pickles of
``inference.models.grconvnet3.GenerativeResnet`` (and the GG-CNN authors some as pickles of
``models.ggcnn2.GGCNN2``).  Unpickling such a file normally imports their code and can run any
callable the file names.  :func:`read_pickled_model` instead uses a restricted unpickler whose
``find_class`` maps only a short, fixed list of names to inert stand-ins:

* the whole-model classes of :data:`KNOWN_MODELS` and the ``torch.nn`` layers they hold →
  empty classes that only record what the pickle stores in them (``__dict__``, so
  ``_parameters``, ``_buffers``, ``_modules`` and plain attributes);
* ``torch._utils._rebuild_tensor_v2`` / ``_rebuild_parameter`` and the ``torch.*Storage``
  classes → records of (storage, offset, size, stride); the bytes are read afterwards from the
  file's storage records, never through torch's unpickler;
* ``collections.OrderedDict`` and ``builtins.set`` (plain containers).

Any other name is refused before it is looked up, with a :class:`RefusedPickle` error that
names it (``module.qualname``); nothing is imported.  GR-ConvNet's residual block is accepted
under both of its paths: ``inference.models.grconvnet3.ResidualBlock`` (where it was when the
released ``trained-models/`` files were saved) and ``inference.models.grasp_model.ResidualBlock``
(where the authors' code has it now).

Both torch formats are read: the zip archive of torch ≥ 1.6 (``<name>/data.pkl`` +
``<name>/data/<key>``) and the legacy sequential format of the released files (magic number,
protocol, system info, the pickle, the list of storage keys, then per storage an 8-byte element
count and the raw elements).

Sizes are checked before anything is allocated: each storage's bytes must match the element
count its record declares (and, in a zip, all of them fit in the file on disk); each tensor's
furthest element (``offset + Σ (size-1)·stride``) must lie inside its storage and it may not
have more elements than the storage (a stride-0 broadcast view is refused, naming the tensor);
and all tensors together may not take more bytes than the file's storages hold.
"""

from __future__ import annotations

import _compat_pickle
import collections
import io
import os
import pickle
import pickletools
import struct
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from egagrasp.errors import CheckpointError

__all__ = ["KNOWN_MODELS", "PickledModel", "RefusedPickle", "read_pickled_model"]

#: whole-model classes (module.qualname) → the egagrasp model with their layout
KNOWN_MODELS: dict[str, str] = {
    "inference.models.grconvnet3.GenerativeResnet": "grconvnet",
    "models.ggcnn.GGCNN": "ggcnn",
    "models.ggcnn2.GGCNN2": "ggcnn2",
}
#: other classes of those repositories that their models hold: GR-ConvNet's residual block,
#: in grconvnet3.py when the released trained-models/ files were saved, in grasp_model.py since
_KNOWN_PARTS = {"inference.models.grconvnet3.ResidualBlock",
                "inference.models.grasp_model.ResidualBlock"}
#: torch.nn layers that the known models are built from
_TORCH_LAYERS = {
    "torch.nn.modules.conv": {"Conv2d", "ConvTranspose2d"},
    "torch.nn.modules.batchnorm": {"BatchNorm2d"},
    "torch.nn.modules.dropout": {"Dropout"},
    "torch.nn.modules.activation": {"ReLU"},
    "torch.nn.modules.pooling": {"MaxPool2d"},
    "torch.nn.modules.container": {"Sequential"},
    "torch.nn.modules.upsampling": {"UpsamplingBilinear2d", "Upsample"},
}
_STORAGE_DTYPES = {
    "FloatStorage": torch.float32, "DoubleStorage": torch.float64,
    "HalfStorage": torch.float16, "BFloat16Storage": torch.bfloat16,
    "LongStorage": torch.int64, "IntStorage": torch.int32, "ShortStorage": torch.int16,
    "CharStorage": torch.int8, "ByteStorage": torch.uint8, "BoolStorage": torch.bool,
}
_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
_LEGACY_PROTOCOL = 1001


class RefusedPickle(CheckpointError):
    """The pickle names something egagrasp does not read from a pickle; nothing was run."""

    def __init__(self, message: str, name: str | None = None):
        super().__init__(message)
        self.name = name


@dataclass
class PickledModel:
    """What a pickled whole model holds: its class name and its weights."""

    class_name: str                       # module.qualname of the pickled model
    model: str | None                     # egagrasp architecture of that class (KNOWN_MODELS)
    state_dict: dict[str, torch.Tensor]   # names as the model's own state_dict() gives them
    attributes: dict[str, Any] = field(default_factory=dict)  # plain attributes of the model


# ------------------------------------------------------------------ inert stand-ins


class _StandIn:
    """Base of the stand-in classes: records the pickled state, does nothing else."""

    _qualname = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # never runs the real __init__
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slot state)
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict):
            raise RefusedPickle(f"unexpected state of {self._qualname}: {type(state).__name__}")
        self.__dict__.update(state)


class _StorageType:
    def __init__(self, name: str, dtype: torch.dtype):
        self.name, self.dtype = name, dtype


@dataclass
class _Storage:
    key: str
    dtype: torch.dtype
    numel: int
    offset: int = 0   # elements into the root storage (legacy views)


@dataclass
class _TensorRef:
    storage: _Storage
    offset: int
    size: tuple
    stride: tuple


def _rebuild_tensor(storage: Any, storage_offset: Any, size: Any, stride: Any, *rest: Any):
    if not isinstance(storage, _Storage):
        raise RefusedPickle("a tensor in the pickle does not point to a storage record")
    if not (isinstance(storage_offset, int) and isinstance(size, tuple)
            and isinstance(stride, tuple) and len(size) == len(stride)
            and all(isinstance(v, int) and v >= 0 for v in (*size, *stride))):
        raise RefusedPickle("a tensor in the pickle has a malformed size or stride")
    return _TensorRef(storage, storage_offset, size, stride)


def _rebuild_parameter(data: Any, *rest: Any):
    if not isinstance(data, _TensorRef):
        raise RefusedPickle("a parameter in the pickle holds no tensor")
    return data


_FUNCTIONS = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set,
}


def _allowed_module_class(module: str, name: str) -> bool:
    full = f"{module}.{name}"
    return full in KNOWN_MODELS or full in _KNOWN_PARTS or name in _TORCH_LAYERS.get(module, ())


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only the names above; storages come back as :class:`_Storage` records."""

    def __init__(self, file: io.BufferedIOBase, legacy: bool):
        super().__init__(file)
        self._legacy = legacy
        self._classes: dict[str, type] = {}
        self.storages: dict[str, _Storage] = {}

    def find_class(self, module: str, name: str) -> Any:
        # Python 2 names (protocol < 3 pickles say __builtin__.set) → their Python 3 names,
        # as pickle itself maps them; no lookup happens here, only renaming
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        if (module, name) in _FUNCTIONS:
            return _FUNCTIONS[(module, name)]
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name, _STORAGE_DTYPES[name])
        if _allowed_module_class(module, name):
            full = f"{module}.{name}"
            if full not in self._classes:
                self._classes[full] = type(name, (_StandIn,), {"_qualname": full})
            return self._classes[full]
        raise RefusedPickle(f"it references {module}.{name}", name=f"{module}.{name}")

    def persistent_load(self, pid: Any) -> Any:
        if not isinstance(pid, tuple) or not pid:
            raise RefusedPickle("it holds a malformed persistent id")
        kind = pid[0].decode("ascii") if isinstance(pid[0], bytes) else pid[0]
        if kind == "module" and self._legacy and len(pid) == 4:
            # legacy files store each module class as ('module', class, source file, source);
            # the class was resolved (or refused) by find_class, the source is ignored
            if not (isinstance(pid[1], type) and issubclass(pid[1], _StandIn)):
                raise RefusedPickle("it holds a module reference that is not a known class")
            return pid[1]
        if kind != "storage":
            raise RefusedPickle(f"it holds a persistent id of kind {kind!r}")
        # ('storage', storage type, key, location, element count[, view]): the zip format has
        # no view; the legacy one has it (None, or (view key, offset, size) in torch < 1.6)
        if len(pid) == 6 and self._legacy:
            storage_type, key, _location, numel, view = pid[1:]
        elif len(pid) == 5:
            storage_type, key, _location, numel = pid[1:]
            view = None
        else:
            raise RefusedPickle("it holds a malformed storage record")
        if not isinstance(storage_type, _StorageType):
            raise RefusedPickle("it holds a storage of an unknown type")
        if not (isinstance(numel, int) and numel >= 0 and isinstance(key, (str, bytes, int))):
            raise RefusedPickle("it holds a malformed storage record")
        key = key.decode("ascii", "replace") if isinstance(key, bytes) else str(key)
        root = self.storages.setdefault(key, _Storage(key, storage_type.dtype, numel))
        if root.numel != numel or root.dtype != storage_type.dtype:
            raise RefusedPickle(f"it declares storage {key} twice, with different sizes or types")
        if view is None:
            return root
        if not (isinstance(view, tuple) and len(view) == 3):
            raise RefusedPickle(f"it holds a malformed view of storage {key}")
        _view_key, offset, size = view
        if not (isinstance(offset, int) and isinstance(size, int) and offset >= 0 and size >= 0
                and offset + size <= root.numel):
            raise RefusedPickle(f"it holds a view outside storage {key}")
        return _Storage(key, root.dtype, size, offset)


# ------------------------------------------------------------------ reading the file


def _element_size(dtype: torch.dtype) -> int:
    return torch.empty((), dtype=dtype).element_size()


#: opcodes that resolve objects without find_class (the copyreg extension cache)
_BYPASS_OPCODES = {"EXT1", "EXT2", "EXT4"}


def _check_opcodes(stream: io.BufferedIOBase) -> None:
    """Scan one pickle (up to its STOP) without running it; the stream is rewound."""
    start = stream.tell()
    try:
        for op, _arg, _pos in pickletools.genops(stream):
            if op.name in _BYPASS_OPCODES:
                raise RefusedPickle(f"it uses the {op.name} opcode (objects from the copyreg "
                                    "extension registry)")
    except RefusedPickle:
        raise
    except (ValueError, EOFError, struct.error, UnicodeDecodeError) as exc:
        raise RefusedPickle(f"its pickle is malformed ({type(exc).__name__}: {exc})") from exc
    finally:
        stream.seek(start)


def _unpickle(data: bytes | io.BufferedIOBase, legacy: bool) -> tuple[Any, dict[str, _Storage]]:
    stream = io.BytesIO(data) if isinstance(data, bytes) else data
    _check_opcodes(stream)
    unpickler = _RestrictedUnpickler(stream, legacy)
    try:
        result = unpickler.load()
    except RefusedPickle:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
            IndexError, KeyError, struct.error) as exc:
        raise RefusedPickle(f"its pickle is malformed ({type(exc).__name__}: {exc})") from exc
    return result, unpickler.storages


def _read_zip(path: Path) -> tuple[Any, dict[str, bytes], dict[str, _Storage], bool]:
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        pkl = [n for n in names if n.count("/") == 1 and n.endswith("/data.pkl")]
        if len(pkl) != 1:
            raise CheckpointError(f"{path}: a zip archive without one <name>/data.pkl: it is not "
                                  "a PyTorch file")
        prefix = pkl[0][: -len("data.pkl")]
        big_endian = (f"{prefix}byteorder" in names
                      and zf.read(f"{prefix}byteorder").strip() == b"big")
        result, storages = _unpickle(zf.read(pkl[0]), legacy=False)
        # sizes first, from the archive's directory: nothing is decompressed that the pickle's
        # records and the file on disk do not account for (torch stores storages uncompressed)
        on_disk = os.path.getsize(path)
        total = 0
        for key, st in storages.items():
            entry = f"{prefix}data/{key}"
            if entry not in names:
                raise CheckpointError(f"{path}: storage {key} is missing from the archive: the "
                                      "file is damaged; download or copy it again")
            have, want = zf.getinfo(entry).file_size, st.numel * _element_size(st.dtype)
            if have != want:
                raise CheckpointError(
                    f"{path}: storage {key} has {have} bytes in the archive, but the pickle "
                    f"declares {st.numel} elements ({want} bytes): the file is damaged or was "
                    "edited; download or copy it again")
            total += have
        if total > on_disk:
            raise RefusedPickle(f"its storages declare {total} bytes, more than the whole file "
                                f"({on_disk} bytes)")
        raw = {key: zf.read(f"{prefix}data/{key}") for key in storages}
    return result, raw, storages, big_endian


def _read_legacy(path: Path) -> tuple[Any, dict[str, bytes], dict[str, _Storage], bool]:
    """torch's pre-1.6 format: four pickles (magic number, protocol version, system info, the
    object), a pickled list of storage keys, then per key an 8-byte element count and the raw
    elements."""
    with open(path, "rb") as f:
        header = [_unpickle(f, legacy=True)[0] for _ in range(3)]
        magic, protocol, sys_info = header
        if magic != _LEGACY_MAGIC or protocol != _LEGACY_PROTOCOL:
            raise CheckpointError(f"{path} is a pickle but not a PyTorch file (no torch magic "
                                  "number)")
        little = not isinstance(sys_info, dict) or sys_info.get("little_endian", True)
        result, storages = _unpickle(f, legacy=True)
        keys, _ = _unpickle(f, legacy=True)
        if not isinstance(keys, list) or not all(isinstance(k, (str, int)) for k in keys):
            raise RefusedPickle("its storage key list is malformed")
        keys = [str(k) for k in keys]
        if len(set(keys)) != len(keys):
            raise RefusedPickle("its storage key list names a storage twice")
        size = os.fstat(f.fileno()).st_size
        raw = {}
        for key in keys:
            if key not in storages:
                raise RefusedPickle(f"it lists storage {key} that no tensor uses")
            st = storages[key]
            head = f.read(8)
            if len(head) != 8:
                raise CheckpointError(f"{path} is truncated (storage {key} is missing); "
                                      "download or copy it again")
            numel = struct.unpack("<q" if little else ">q", head)[0]
            if numel != st.numel:  # before reading: the record, not this count, is trusted
                raise CheckpointError(
                    f"{path}: storage {key} says it holds {numel} elements, but the pickle "
                    f"declares {st.numel}: the file is damaged or was edited; download or copy "
                    "it again")
            nbytes = numel * _element_size(st.dtype)
            left = size - f.tell()
            if nbytes > left:  # never allocate what the file cannot hold
                raise CheckpointError(f"{path} is truncated: storage {key} needs {nbytes} bytes, "
                                      f"{left} are left; download or copy it again")
            raw[key] = f.read(nbytes)
    return result, raw, storages, not little


def _numel(size: tuple) -> int:
    n = 1
    for v in size:
        n *= v
    return n


def _check_tensor(ref: Any, name: str) -> int:
    """Validate ``ref`` against its storage record, without touching any data; returns the
    number of elements the tensor has.

    The view must lie inside its storage (offset, and the furthest element ``offset +
    Σ (size-1)·stride``), and it may not have more elements than the storage: a stride-0 or
    otherwise overlapping view would make a few bytes of file into any amount of memory.
    """
    # checked here, not only when the pickle made it: a BUILD opcode can rewrite the attributes
    # of any object the unpickler made
    if not isinstance(ref, _TensorRef):
        raise RefusedPickle(f"{name} is not a tensor")
    st = ref.storage
    if not (isinstance(st, _Storage) and isinstance(st.dtype, torch.dtype)
            and isinstance(st.key, str)
            and all(type(v) is int and v >= 0 for v in (st.offset, st.numel, ref.offset))
            and isinstance(ref.size, tuple) and isinstance(ref.stride, tuple)
            and len(ref.size) == len(ref.stride)
            and all(type(v) is int and v >= 0 for v in (*ref.size, *ref.stride))):
        raise RefusedPickle(f"tensor {name} is malformed")
    shape = "×".join(map(str, ref.size)) or "scalar"
    numel = _numel(ref.size)
    if numel == 0:
        return 0
    extent = ref.offset + sum((n - 1) * s for n, s in zip(ref.size, ref.stride, strict=True))
    if extent >= st.numel:
        raise RefusedPickle(f"tensor {name} ({shape}, strides {ref.stride}, offset "
                            f"{ref.offset}) reaches element {extent} of storage {st.key}, "
                            f"which has {st.numel}")
    if numel > st.numel:
        raise RefusedPickle(f"tensor {name} ({shape}, strides {ref.stride}) is a broadcast or "
                            f"overlapping view: {numel} elements over a storage of {st.numel}; "
                            "torch.save of a model's weights never writes that")
    return numel


def _collect(module: _StandIn, prefix: str = "") -> list[tuple[str, Any]]:
    """(name, tensor record) of ``module`` in ``nn.Module.state_dict`` order (own parameters,
    own persistent buffers, then each child's)."""
    out: list[tuple[str, Any]] = []
    state = module.__dict__
    skip = state.get("_non_persistent_buffers_set") or ()
    if not isinstance(skip, (set, frozenset, list, tuple)):
        raise RefusedPickle(f"{prefix or 'the model'}: _non_persistent_buffers_set is not a set")
    for group in ("_parameters", "_buffers"):
        tensors = state.get(group) or {}
        if not isinstance(tensors, dict):
            raise RefusedPickle(f"{group} of {type(module)._qualname} is not a dict")
        for name, ref in tensors.items():
            if ref is None or (group == "_buffers" and name in skip):
                continue
            if not isinstance(ref, _TensorRef):
                raise RefusedPickle(f"{prefix}{name} of {type(module)._qualname} is not a "
                                    "tensor")
            out.append((f"{prefix}{name}", ref))
    children = state.get("_modules") or {}
    if not isinstance(children, dict):
        raise RefusedPickle(f"_modules of {type(module)._qualname} is not a dict")
    for name, child in children.items():
        if child is None:
            continue
        if not isinstance(child, _StandIn):
            raise RefusedPickle(f"submodule {prefix}{name} is not a module")
        out.extend(_collect(child, f"{prefix}{name}."))
    return out


def _state_dict(module: _StandIn, raw: dict[str, bytes], big_endian: bool,
                path: Path) -> dict[str, torch.Tensor]:
    """The model's tensors, every size checked before any is made (:func:`_check_tensor`), and
    all of them together no larger than the storages the file holds."""
    entries = _collect(module)
    budget = sum(len(b) for b in raw.values())
    need, seen = 0, set()
    for name, ref in entries:
        n = _check_tensor(ref, name)
        st = ref.storage
        have = len(raw.get(st.key, b""))
        end = (st.offset + st.numel) * _element_size(st.dtype)
        if have < end:
            raise CheckpointError(f"{path} is truncated: tensor {name} needs {end} bytes of "
                                  f"storage {st.key}, the file has {have}; download or copy "
                                  "it again")
        if id(ref) not in seen:  # a tensor the pickle shares is made once
            seen.add(id(ref))
            need += n * _element_size(st.dtype)
        if need > budget:
            raise RefusedPickle(f"its tensors (up to {name}) would take {need} bytes, more than "
                                f"the {budget} bytes of storage in the file: tensors that share "
                                "or repeat storage")
    flats: dict[str, torch.Tensor] = {}
    made: dict[int, torch.Tensor] = {}
    out: dict[str, torch.Tensor] = {}
    for name, ref in entries:
        if id(ref) in made:
            out[name] = made[id(ref)]
            continue
        st = ref.storage
        if st.key not in flats:  # each storage once, its whole length
            data = raw.get(st.key, b"")
            flat = torch.frombuffer(bytearray(data), dtype=st.dtype) if data else \
                torch.empty(0, dtype=st.dtype)
            if big_endian and flat.element_size() > 1:
                flat = torch.from_numpy(flat.numpy().byteswap())
            flats[st.key] = flat
        view = flats[st.key][st.offset: st.offset + st.numel]
        out[name] = made[id(ref)] = view.as_strided(ref.size, ref.stride, ref.offset).clone()
    return out


def _find_model(result: Any) -> _StandIn | None:
    if isinstance(result, _StandIn):
        return result
    if isinstance(result, dict):  # e.g. {"model": <pickled model>, "epoch": 30}
        found = [v for v in result.values() if isinstance(v, _StandIn)]
        if len(found) == 1:
            return found[0]
    return None


def _plain_attributes(module: _StandIn) -> dict[str, Any]:
    out = {}
    for k, v in module.__dict__.items():
        if not k.startswith("_") and k != "training" and isinstance(v, (bool, int, float, str)):
            out[k] = v
    for child in (module.__dict__.get("_modules") or {}).values():
        if isinstance(child, _StandIn) and type(child)._qualname.endswith(".Dropout"):
            p = child.__dict__.get("p")
            if isinstance(p, float):
                out.setdefault("dropout_p", p)
    return out


def read_pickled_model(path: str | os.PathLike) -> PickledModel:
    """Extract the state dict of a pickled whole model at ``path`` without executing it.

    Raises :class:`RefusedPickle` (naming the class) when the pickle references anything but
    the known model classes, their ``torch.nn`` layers and tensor storage, and
    :class:`~egagrasp.errors.CheckpointError` when the file is damaged.
    """
    path = Path(path)
    if zipfile.is_zipfile(path):
        result, raw, storages, big_endian = _read_zip(path)
    else:
        result, raw, storages, big_endian = _read_legacy(path)
    model = _find_model(result)
    if model is None:
        raise RefusedPickle(f"it holds a {type(result).__name__}, not a pickled model")
    name = type(model)._qualname  # the class's, which the instance state cannot override
    if name not in KNOWN_MODELS:  # e.g. a bare torch.nn.Sequential
        raise RefusedPickle(f"it holds a pickled {name}, not one of the known whole models",
                            name=name)
    try:
        sd = _state_dict(model, raw, big_endian, path)
    except CheckpointError:
        raise
    except (TypeError, ValueError, RuntimeError, AttributeError, OverflowError) as exc:
        raise RefusedPickle(f"its model is malformed ({type(exc).__name__}: {exc})") from exc
    return PickledModel(class_name=name, model=KNOWN_MODELS.get(name), state_dict=sd,
                        attributes=_plain_attributes(model))
