"""``egagrasp bench generate``: labelled images per minute of ``sim generate``, today's
labelling against the first generator's (every candidate simulated from a restored world
with its visual shapes), on the same scenes in the same run, and what the pre-check did;
with ``views`` > 1 a third run of the same scenes renders each from that many cameras
(``sim generate --views``), and the bench checks that its first views are the files of the
one-view run, byte for byte.

Both paths write the same files (16-bit PNG depth); the bench checks that they wrote the
same labels and that every candidate the pre-check refused was a ``collision_on_approach``
of the full trial — the pre-check's guarantee, measured on every candidate of the run.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections import Counter
from pathlib import Path

from egagrasp.bench.report import describe_machine


def _scene_stats(root: Path) -> dict[int, dict]:
    out = {}
    for p in root.rglob("*_scene.json"):
        st = json.loads(p.read_text())["stats"]
        out[int(st["index"])] = st
    return out


def _bytes_per_labelled(root: Path) -> tuple[float, float]:
    """(bytes on disk per labelled image, what two float32 TIFFs would have taken)."""
    from egagrasp.data.io import image_shape

    total, tiff, labelled = 0, 0, 0
    for label in root.rglob("*_grasps.txt"):
        labelled += 1
        prefix = label.name[: -len("_grasps.txt")]
        for f in label.parent.glob(f"{prefix}_*"):
            total += f.stat().st_size
        h, w = image_shape(label.with_name(f"{prefix}_RGB.png"))
        depth_png = sum(label.with_name(f"{prefix}_{k}_depth.png").stat().st_size
                        for k in ("perfect", "stereo"))
        tiff += 2 * (h * w * 4 + 200) - depth_png  # the TIFFs instead of the PNGs
    if not labelled:
        return 0.0, 0.0
    return total / labelled, (total + tiff) / labelled


def _same_first_views(one: Path, many: Path) -> tuple[int, int]:
    """(files of the one-view run, of which byte-identical in the many-view run); the
    records that name the settings and the views (``generate.json``, ``_scene.json``) are
    left out."""
    files = [f for f in one.rglob("*") if f.is_file() and f.name != "generate.json"
             and not f.name.endswith("_scene.json")]
    same = sum((many / f.relative_to(one)).is_file()
               and (many / f.relative_to(one)).read_bytes() == f.read_bytes() for f in files)
    return len(files), same


def bench_generate(scenes: int = 40, workers: int = 2, layout: str = "isolated",
                   seed: int = 1234, candidates: int = 48, domain: str = "random",
                   progress: bool = False, views: int = 5) -> tuple[dict, str]:
    """Generate the same ``scenes`` twice (the first generator's labelling, then today's)
    and, with ``views`` > 1 and the random domain, a third time with ``views`` images per
    scene, with ``workers`` processes; returns (figures, markdown)."""
    from dataclasses import replace

    from egagrasp.sim.generate import GenerateConfig, generate

    config = GenerateConfig(scenes=scenes, layout=layout, seed=seed, candidates=candidates,
                            domain=domain)
    views = views if domain == "random" else 1
    rows: dict = {"machine": describe_machine(), "scenes": scenes, "workers": workers,
                  "layout": layout, "domain": domain, "candidates": candidates, "seed": seed,
                  "views": views}
    plan = [("reference", False, 1), ("today", True, 1)] + \
        ([("views", True, views)] if views > 1 else [])
    with tempfile.TemporaryDirectory(prefix="egagrasp-bench-generate-") as tmp:
        runs = {}
        for name, precheck, n_views in plan:
            root = Path(tmp) / name
            t = time.perf_counter()
            s = generate(root, replace(config, views=n_views), workers=workers,
                         progress=progress, precheck=precheck)
            wall = time.perf_counter() - t
            stats = _scene_stats(root)
            runs[name] = (s, stats)
            per_scene = {k: sum(st[k] for st in stats.values()) / max(len(stats), 1)
                         for k in ("s_build_render", "s_label", "s_total", "cpu_s")}
            cpu = sum(st["cpu_s"] for st in stats.values())
            rows[name] = {"labelled": s.labelled, "grasps": s.grasps, "seconds": round(wall, 2),
                          "labels": sum(st.get("labels", st["grasps"]) for st in stats.values()),
                          "labelled_images_per_minute": round(60 * s.labelled / wall, 1),
                          # what `workers` idle cores would do: CPU time is what another
                          # job on the machine does not change
                          "cpu_s": round(cpu, 2),
                          "labelled_images_per_cpu_minute": round(60 * s.labelled / cpu, 1),
                          "s_per_scene": {k: round(v, 3) for k, v in per_scene.items()},
                          "outcomes": dict(s.outcomes)}
            if name == "today":
                per, as_tiff = _bytes_per_labelled(root)
                rows["bytes_per_labelled_image"] = round(per)
                rows["bytes_per_labelled_image_with_float_tiff"] = round(as_tiff)
            if name == "views":
                n_files, n_same = _same_first_views(Path(tmp) / "today", root)
                rows["first_views"] = {"files": n_files, "byte_identical": n_same}
                rows["bytes_per_labelled_image_views"] = round(_bytes_per_labelled(root)[0])
    ref_stats, new_stats = runs["reference"][1], runs["today"][1]
    agree = Counter()
    for k, st in new_stats.items():
        a, b = ref_stats[k]["candidate_outcomes"], st["candidate_outcomes"]
        for o_ref, o_new in zip(a, b, strict=True):
            agree["candidates"] += 1
            agree["same_outcome"] += o_ref == o_new
            if o_new == "collision_on_approach":
                agree["refused_before_physics_or_collided"] += 1
                agree["refused_but_full_trial_not_a_collision"] += o_ref != o_new
            agree["success_in_reference_lost"] += o_ref == "success" and o_new != "success"
    rows["precheck"] = dict(agree)
    ratio = (rows["today"]["labelled_images_per_minute"]
             / max(rows["reference"]["labelled_images_per_minute"], 1e-9))
    cpu_ratio = rows["reference"]["cpu_s"] / max(rows["today"]["cpu_s"], 1e-9)
    rows["speed_ratio"] = round(ratio, 2)
    rows["cpu_ratio"] = round(cpu_ratio, 2)
    r, n = rows["reference"], rows["today"]
    views_md = ""
    if "views" in rows:
        v = rows["views"]
        rows["views_cpu_ratio"] = round(v["labelled_images_per_cpu_minute"]
                                        / max(r["labelled_images_per_cpu_minute"], 1e-9), 2)
        rows["views_speed_ratio"] = round(v["labelled_images_per_minute"]
                                          / max(r["labelled_images_per_minute"], 1e-9), 2)
        fv = rows["first_views"]
        views_md = (f" With {views} views per scene: **{rows['views_speed_ratio']:.2f}×** the "
                    f"first generator's labelled images per minute, **{rows['views_cpu_ratio']:.2f}×** "
                    f"per CPU minute; {v['labels']} labels from {v['grasps']} verified grasps "
                    f"({v['labels'] / max(v['labelled'], 1):.1f} per labelled image); its first "
                    f"views: {fv['byte_identical']} of {fv['files']} files byte-identical to "
                    f"the one-view run; {rows['bytes_per_labelled_image_views'] / 1e6:.2f} MB "
                    "per labelled image.")
    table = [("first generator (every candidate simulated)", r),
             ("today (approach pre-check, visual-less restores)", n)]
    if "views" in rows:
        table.append((f"today, {views} views per scene (`--views {views}`)", rows["views"]))
    md = "\n".join([
        f"`egagrasp bench generate --scenes {scenes} --workers {workers} --layout {layout}` "
        f"(domain {domain}, {candidates} candidates per scene, seed {seed}); machine: "
        f"{rows['machine']}.",
        "",
        "| labelling | labelled images | verified grasps | wall s | labelled images / min "
        f"| CPU s | labelled images per CPU minute (× {workers} cores) | s per scene: "
        "build+render / label / total |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
        *(f"| {name} | {v['labelled']} | {v['grasps']} | {v['seconds']:.1f} | "
          f"{v['labelled_images_per_minute']:.1f} | {v['cpu_s']:.1f} | "
          f"{v['labelled_images_per_cpu_minute']:.1f} "
          f"({workers * v['labelled_images_per_cpu_minute']:.1f}) | "
          f"{v['s_per_scene']['s_build_render']:.2f} / "
          f"{v['s_per_scene']['s_label']:.2f} / {v['s_per_scene']['s_total']:.2f} |"
          for name, v in table),
        "",
        f"Speed ratio today / first: **{ratio:.2f}×** in wall time, **{cpu_ratio:.2f}×** "
        "in CPU time (the figure that holds while other jobs share the machine). "
        f"Candidates: {agree['candidates']}; "
        f"same outcome in both runs: {agree['same_outcome']}; refused before any physics or "
        f"collided: {agree['refused_before_physics_or_collided']}, of which the full trial "
        f"did not call a collision: **{agree['refused_but_full_trial_not_a_collision']}**; "
        f"reference successes lost: **{agree['success_in_reference_lost']}**.{views_md}",
        f"Storage: {rows['bytes_per_labelled_image'] / 1e6:.2f} MB per labelled image "
        f"(16-bit PNG depth; with the float32 TIFFs of before "
        f"{rows['bytes_per_labelled_image_with_float_tiff'] / 1e6:.2f} MB).",
    ])
    return rows, md


__all__ = ["bench_generate"]
