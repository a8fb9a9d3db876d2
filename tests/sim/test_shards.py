"""Shards of one generation run: the job-array script, the manifest, and the merged dataset
read as one (it must equal one run of the same scenes)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.data import FolderDataset  # noqa: E402
from egagrasp.errors import DatasetError  # noqa: E402
from egagrasp.sim.generate import GenerateConfig, generate  # noqa: E402
from egagrasp.sim.shards import write_manifest  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "sim-array.sh"
OPTIONS = ["--scenes", "4", "--seed", "21", "--candidates", "6", "--size", "128"]
CONFIG = GenerateConfig(scenes=4, seed=21, candidates=6, size=128)


def _task(out: Path, env: dict) -> subprocess.CompletedProcess:
    """One array task, with the index and count set as the scheduler sets them."""
    egagrasp = f"{sys.executable} -m egagrasp"
    full = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "SHARD"))}
    return subprocess.run(["bash", str(SCRIPT), str(out), *OPTIONS], capture_output=True,
                          text=True, env={**full, "EGAGRASP": egagrasp, "WORKERS": "1", **env},
                          timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("shards")
    one = base / "one"
    generate(one, CONFIG, progress=False)
    array = base / "array"
    for i in (0, 1):  # two tasks of a SLURM array --array=0-1
        res = _task(array, {"SLURM_ARRAY_TASK_ID": str(i), "SLURM_ARRAY_TASK_COUNT": "2",
                            "SLURM_ARRAY_TASK_MIN": "0"})
        assert res.returncode == 0, res.stderr
    return one, array


def test_array_tasks_write_their_shards(runs):
    _, array = runs
    for i in (0, 1):
        folder = array / f"shard-{i}"
        record = json.loads((folder / "shards" / f"{i}-of-2.json").read_text())
        assert record["shard"] == [i, 2] and record["scenes"] == 4
        indices = sorted(json.loads(p.read_text())["stats"]["index"]
                         for p in folder.rglob("*_scene.json"))
        assert indices == [i, i + 2]  # every second scene, from the task's index
        assert f"shard {i}/2" in (folder / "generate.log").read_text()


def test_merged_shards_equal_one_run(runs, tmp_path):
    one, array = runs
    manifest = tmp_path / "data" / "manifest.json"
    doc = write_manifest(sorted(array.glob("shard-*")), manifest)
    assert doc["complete"] and doc["scenes"] == 4 and doc["missing_shards"] == []
    assert [s["done"] for s in doc["shards"]] == [2, 2]
    single = FolderDataset(one, cache=False)
    merged = FolderDataset(manifest, depth="stereo", cache=False)
    merged_perfect = FolderDataset(manifest, cache=False)
    assert merged.item_ids == single.item_ids == merged_perfect.item_ids
    assert merged.object_ids == single.object_ids
    assert doc["totals"]["labelled"] == len(single)
    assert doc["totals"]["grasps"] == sum(len(it.grasps) for it in single.items)
    for a, b in zip(single.items, merged_perfect.items, strict=True):
        assert np.array_equal(a.grasps, b.grasps)
        for name in (a.rgb, a.depth, a.mask):  # the same bytes, scene for scene
            other = b.label.with_name(name.name)
            assert name.read_bytes() == other.read_bytes(), name.name
    # the merged dataset reads the stereo depth of the shards' folders
    assert all(it.depth.name.endswith("_stereo_depth.png") for it in merged.items)


def test_manifest_refuses_shards_that_do_not_belong_together(runs, tmp_path):
    one, array = runs
    shards = sorted(array.glob("shard-*"))
    with pytest.raises(ValueError, match="shard 0/2 .* a shard of 1|one way"):
        write_manifest([one, shards[1]], tmp_path / "m.json")  # a whole run + a shard
    other = tmp_path / "other-seed"
    generate(other, GenerateConfig(scenes=4, seed=22, candidates=6, size=128), shard="1/2",
             progress=False)
    with pytest.raises(ValueError, match="other settings .*seed"):
        write_manifest([shards[0], other], tmp_path / "m.json")
    twice = tmp_path / "copy"
    shutil.copytree(shards[0], twice)
    with pytest.raises(ValueError, match="shard 0/2 is in two folders"):
        write_manifest([shards[0], twice], tmp_path / "m.json")
    with pytest.raises(ValueError, match="not a folder written by egagrasp sim generate"):
        write_manifest([tmp_path], tmp_path / "m.json")
    # one shard only: written, but says what is missing
    doc = write_manifest([shards[0]], tmp_path / "half.json")
    assert not doc["complete"] and doc["missing_shards"] == ["1/2"]


def test_manifest_errors_name_the_file(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(DatasetError, match="not a dataset manifest"):
        FolderDataset(bad, cache=False)
    bad.write_text(json.dumps({"format": "egagrasp-sim-manifest", "roots": ["nowhere"]}))
    with pytest.raises(DatasetError, match="'nowhere' is not a folder"):
        FolderDataset(bad, cache=False)


def test_array_script_refuses_a_task_without_an_index(tmp_path):
    res = _task(tmp_path / "out", {})
    assert res.returncode == 2 and "no shard index/count" in res.stderr
    res = _task(tmp_path / "out", {"SHARD_INDEX": "2", "SHARDS": "2"})
    assert res.returncode == 2 and "not 0 <= index < count" in res.stderr
    # a Kubernetes Indexed Job: JOB_COMPLETION_INDEX with the count in SHARDS
    res = _task(tmp_path / "k8s", {"JOB_COMPLETION_INDEX": "5", "SHARDS": "2"})
    assert res.returncode == 2 and "index 5 of 2" in res.stderr
