"""The import graph of egagrasp.models (issue 25): no circle, the registry a leaf, the file
format and the hub one-way, and each architecture carrying its published-weight knowledge.

Imports are parsed with ``ast`` by :func:`tests/test_layers.imports_of`: at a module's top,
inside functions and under ``TYPE_CHECKING`` alike."""

from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path

import pytest

import egagrasp.models
from egagrasp import models
from egagrasp.models import registry
from egagrasp.models.state_dicts import reference_preprocessing

PACKAGE = Path(egagrasp.models.__file__).parent
PREFIX = "egagrasp.models"


def _layers_module():
    spec = importlib.util.spec_from_file_location(
        "_egagrasp_test_layers", Path(__file__).resolve().parents[1] / "test_layers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def graph() -> dict[str, set[str]]:
    """module → the egagrasp.models modules it imports."""
    layers = _layers_module()
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name, _ = layers._module_name(path)
        out[name] = {t for t, _ in layers.imports_of(path)
                     if t.startswith(PREFIX + ".") and t != name}
    return out


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``edges`` as a path (first node repeated at the end), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        state[node] = 2
        path.pop()
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_check_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_models_has_no_import_cycle():
    cycle = _cycle(graph())
    assert cycle is None, " → ".join(cycle)


def test_the_registry_is_a_leaf():
    """The registry imports no model module (only the record type, for type checkers); the
    architectures register themselves and the package imports them to fill it."""
    edges = graph()
    assert edges[f"{PREFIX}.registry"] <= {f"{PREFIX}.pretrained"}
    assert edges[f"{PREFIX}.pretrained"] == set()
    assert {f"{PREFIX}.eganet", f"{PREFIX}.baselines"} <= edges[PREFIX]


def test_checkpoint_and_hub_go_one_way():
    """The hub (where weights come from) uses the file format; the format knows no hub."""
    edges = graph()
    assert f"{PREFIX}.hub" not in edges[f"{PREFIX}.checkpoint"]
    for module in ("state_dicts", "weights_file", "pickle_import", "registry"):
        assert f"{PREFIX}.hub" not in edges[f"{PREFIX}.{module}"], module
        assert f"{PREFIX}.checkpoint" not in edges[f"{PREFIX}.{module}"], module


@pytest.mark.parametrize("name", models.available())
def test_each_architecture_carries_its_published_weights(name):
    """Key-based inference and reference preprocessing sit in the module of the model."""
    cfg = registry.published(name)
    assert cfg is not None, f"{name} registers no PublishedWeights"
    module = inspect.getmodule(registry._REGISTRY[name])
    if cfg.infer is not None:
        assert inspect.getmodule(cfg.infer) is module
    sd = models.build(name, in_channels=1).state_dict()
    assert tuple(sd[cfg.first_conv].shape[1:2]) == (1,)


@pytest.mark.parametrize("name", models.available())
def test_reference_preprocessing_is_the_authors(name):
    """GG-CNN's pipeline for the GG-CNNs, GR-ConvNet's (width / 112) for all the others."""
    prep = reference_preprocessing(name, 1)
    ggcnn = name.startswith("ggcnn")
    assert (prep.input_size, prep.crop, prep.channels) == (224, "gt", "d")
    assert prep.width_scale == (150.0 if ggcnn else 112.0)
    assert reference_preprocessing(name, 4).channels == "drgb"
