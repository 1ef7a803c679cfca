"""``twinpick bench perception``: the paper's Tables I and II, measured against the truth.

For each object and trial a scene holds that object alone at a random pose on the table; it is
captured and perceived, and written as a session record under ``OUT/single/``. Then scenes of two
or three objects touching or occluding each other (``OUT/cluttered/``) and hard cases — a
strawberry-sized object, a thin flat one, a dark one, an object at the image border partly out of
view (``OUT/hard/``) — each reported separately.
``OUT/perception.json`` holds per-object and mean figures; the terminal shows Table I (per-stage
time, mean ± std) and Table II (Chamfer, F@2cm, F@5mm, component time, peak memory: the peak of
the Python and numpy allocations during perception, traced in a second, untimed pass on each
object's first trial; the process's peak RSS is in the JSON).
"""
from __future__ import annotations

import resource
import time
import tracemalloc
from pathlib import Path
from typing import Callable

import numpy as np

from app.orchestrator import robot_info
from app.perceive import STAGES, perceive, record_perceived
from app.record import SessionWriter, frame_id, object_id, write_json_atomic
from app.stats import describe
from perception.metrics import surface_metrics
from perception.transforms import dict_to_matrix
from robot.objects import ObjectModel
from robot.shapes import ShapeSpec, write_object
from robot.world import World

#: Hard cases: a strawberry-sized object, a thin flat one, a dark one (and, see _border_config,
#: an object at the image border, partly out of view).
HARD_CASES = (
    ShapeSpec("strawberry", "can", (0.014, 0.032), (0.8, 0.1, 0.15, 1.0), 0.02),
    ShapeSpec("thin_flat_box", "box", (0.12, 0.08, 0.012), (0.2, 0.5, 0.8, 1.0), 0.08),
    ShapeSpec("dark_box", "box", (0.07, 0.05, 0.11), (0.04, 0.04, 0.05, 1.0), 0.3),
)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def evaluate_scene(world: World, render, result, frame_id_: str) -> list[dict]:
    """Match each true object to the detection whose mask overlaps its truth mask most, and measure
    the registered mesh against the true surface at the recorded pose. A missed object scores 0."""
    rows = []
    used = set()
    for obj in world.objects.values():
        truth_mask = render.body == obj.body
        row = {"object": obj.model.name, "name": obj.name, "visible_px": int(truth_mask.sum())}
        best, best_iou = None, 0.0
        for k, p in enumerate(result.objects):
            iou = mask_iou(p.detection.mask, truth_mask)
            if iou > best_iou and k not in used:
                best, best_iou = k, iou
        row["mask_iou"] = best_iou
        if best is None or best_iou < 0.3:
            row.update({"detected": False, "ok": False, "reason": "not detected",
                        "chamfer_mm": None, "f_2cm": 0.0, "f_5mm": 0.0})
            rows.append(row)
            continue
        used.add(best)
        p = result.objects[best]
        row.update({"detected": True, "ok": p.ok, "reason": p.reason, "timings_ms": p.timings_ms,
                    "gpu_peak_mb": p.gpu_peak_mb,
                    "method": p.generated.method if p.generated else None})
        if p.registered is not None:
            true = obj.model.true_mesh()
            true.apply_transform(dict_to_matrix(obj.poses[frame_id_]))
            row.update(surface_metrics(p.registered.mesh, true))
            row.update({"fitness": p.registered.fitness, "rmse": p.registered.rmse, "scale": p.registered.scale})
        else:
            row.update({"chamfer_mm": None, "f_2cm": 0.0, "f_5mm": 0.0})
        rows.append(row)
    return rows


def _scene(config, models: list[ObjectModel], n: int, rng, out: Path, seed: int, prompt: str,
           cluttered: bool, measure_memory: bool = False) -> list[dict]:
    if cluttered:
        w = config.world
        cx = rng.uniform(w.workspace_x[0] + 0.08, w.workspace_x[1] - 0.08)
        cy = rng.uniform(w.workspace_y[0] + 0.08, w.workspace_y[1] - 0.08)
        half = 0.05 + 0.015 * n  # a square just big enough for n objects to touch
        config = config.replace({"world.workspace_x": [cx - half, cx + half], "world.workspace_y": [cy - half, cy + half],
                                 "objects.min_gap": 0.0, "objects.max_placement_tries": 200})
    with World(config) as world, SessionWriter(out, seed=seed, config=config.to_dict(), robot=robot_info(world),
                                               camera=world.camera.info()) as rec:
        world.place_objects(models, n, rng)
        fid = frame_id(0)
        frame, render = world.capture(rng, fid)
        rec.write_frame(fid, frame.rgb, frame.depth, frame.K, frame.T_world_camera)
        world.record_poses("final")
        rec.write_truth(world.truth(relative_to=out))
        exclude = {world.arm.body, *world.static_ids.values()}
        t0 = time.perf_counter()
        result = perceive(frame, config, prompt, seed=seed, truth=render.body, exclude_ids=exclude)
        wall_ms = 1000 * (time.perf_counter() - t0)
        peak_mb = None
        if measure_memory:  # a second, untimed pass: tracemalloc slows Python code several-fold
            tracemalloc.start()
            perceive(frame, config, prompt, seed=seed, truth=render.body, exclude_ids=exclude)
            peak_mb = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
        for k, p in enumerate(result.objects):
            record_perceived(rec, object_id(k), fid, p)
        rec.event("perception", "done", n_detections=len(result.objects), message=result.message, wall_ms=wall_ms)
        rows = evaluate_scene(world, render, result, fid)
        for r in rows:
            r.update({"session": str(out), "scene_wall_ms": wall_ms, "peak_mb": peak_mb})
        return rows


def _border_config(config, world_camera, table_height: float):
    """Config whose workspace is a 6 cm square on the table where the image's left border falls,
    so the object placed there is partly out of view."""
    K, T = world_camera.K, world_camera.T_world_camera
    v = world_camera.height / 2
    ray = np.linalg.inv(K) @ np.array([0.5, v, 1.0])
    d = T[:3, :3] @ ray
    t = (table_height + 0.02 - T[2, 3]) / d[2]
    p = T[:3, 3] + t * d
    return config.replace({"world.workspace_x": [p[0] - 0.03, p[0] + 0.03], "world.workspace_y": [p[1] - 0.03, p[1] + 0.03],
                           "objects.max_placement_tries": 200})


def hard_cases(config, models: list[ObjectModel], *, trials: int, seed: int, out: Path, prompt: str,
               progress: Callable[[str], None]) -> list[dict]:
    """Scenes of the hard cases alone, and of an object of the set at the image border."""
    rows = []
    cases = [ObjectModel(s.name, write_object(s, out / "assets_hard" / s.name).resolve()) for s in HARD_CASES]
    single = config.replace({"objects.n_objects": 1})
    for t in range(trials):
        for k, model in enumerate(cases):
            rng = np.random.default_rng([seed, 2000 + k, t])
            rows += _scene(single, [model], 1, rng, out / "hard" / f"{model.name}_{t:02d}", seed, prompt, False)
        with World(single) as w:
            border = _border_config(single, w.camera, w.scene.table_height)
        rng = np.random.default_rng([seed, 3000, t])
        model = models[t % len(models)]
        try:
            for r in _scene(border, [model], 1, rng, out / "hard" / f"border_{model.name}_{t:02d}", seed, prompt, False):
                r["object"] = f"border:{model.name}"
                rows.append(r)
        except RuntimeError as e:
            progress(f"border scene with {model.name} skipped: {e}")
        progress(f"hard cases, trial {t + 1}/{trials}")
    return rows


def summarise(rows: list[dict]) -> dict:
    """Per-object and overall figures of a list of evaluated rows."""
    by_obj: dict[str, list[dict]] = {}
    for r in rows:
        by_obj.setdefault(r["object"], []).append(r)

    def block(rs):
        out = {k: describe([r.get(k) for r in rs]) for k in ("chamfer_mm", "f_2cm", "f_5mm", "mask_iou")}
        for stage in (*STAGES, "total"):
            out[f"{stage}_ms"] = describe([r.get("timings_ms", {}).get(stage) for r in rs])
        out["detected_rate"] = float(np.mean([r["detected"] for r in rs]))
        out["ok_rate"] = float(np.mean([r["ok"] for r in rs]))
        out["peak_mb"] = describe([r.get("peak_mb") for r in rs])
        out["gpu_peak_mb"] = describe([r.get("gpu_peak_mb") for r in rs])
        return out
    return {"per_object": {k: block(v) for k, v in sorted(by_obj.items())}, "mean": block(rows), "n": len(rows)}


def _gpu(s: dict) -> str:
    """The largest CUDA peak over the rows, or — when nothing ran on a GPU."""
    return "—" if not s["mean"] else f"{s['max']:.0f}"


def _fmt(s: dict, digits: int = 1) -> str:
    if s["mean"] is None:
        return "—"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}"


def format_tables(summary: dict, title: str) -> str:
    lines = [f"\n{title}", "Table I — per-stage time (ms), mean ± std"]
    head = f"{'object':22s}" + "".join(f"{s:>18s}" for s in (*STAGES, "total"))
    lines.append(head)
    rows = list(summary["per_object"].items()) + [("MEAN", summary["mean"])]
    for name, b in rows:
        lines.append(f"{name:22s}" + "".join(f"{_fmt(b[f'{s}_ms']):>18s}" for s in (*STAGES, "total")))
    lines.append("Table II — accuracy against the truth, component time and memory")
    lines.append(f"{'object':22s}{'Chamfer mm':>16s}{'F@2cm %':>16s}{'F@5mm %':>16s}{'median ms':>11s}"
                 f"{'peak MB':>9s}{'GPU MiB':>9s}{'detected':>9s}{'ok':>6s}")
    for name, b in rows:
        med = b["total_ms"]["median"]
        lines.append(f"{name:22s}{_fmt(b['chamfer_mm']):>16s}{_fmt(b['f_2cm']):>16s}{_fmt(b['f_5mm']):>16s}"
                     f"{(f'{med:.0f}' if med is not None else '—'):>11s}{_fmt(b['peak_mb'], 0):>9s}"
                     f"{_gpu(b['gpu_peak_mb']):>9s}"
                     f"{100 * b['detected_rate']:>8.0f}%{100 * b['ok_rate']:>5.0f}%")
    return "\n".join(lines)


def run(config, models: list[ObjectModel], *, trials: int, seed: int, out: Path, prompt: str = "",
        clutter_scenes: int | None = None, hard_trials: int = 3,
        progress: Callable[[str], None] = lambda m: None) -> dict:
    """Run the benchmark; returns (and writes to OUT/perception.json) the figures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    single = []
    t0 = time.perf_counter()
    for i, model in enumerate(models):
        for t in range(trials):
            rng = np.random.default_rng([seed, i, t])
            path = out / "single" / f"{model.name}_{t:02d}"
            single += _scene(config.replace({"objects.n_objects": 1}), [model], 1, rng, path, seed, prompt, False,
                             measure_memory=t == 0)
            r = single[-1]
            progress(f"{model.name} trial {t + 1}/{trials}: F@2cm {r['f_2cm']:.1f} %, F@5mm {r['f_5mm']:.1f} %, "
                     f"{r.get('timings_ms', {}).get('total', float('nan')):.0f} ms {r.get('reason') or ''}")
    clutter = []
    n_clutter = len(models) if clutter_scenes is None else clutter_scenes
    for k in range(n_clutter):
        rng = np.random.default_rng([seed, 1000 + k])
        n = 2 + k % 2
        pick = [models[j] for j in rng.choice(len(models), size=min(n, len(models)), replace=False)]
        path = out / "cluttered" / f"scene_{k:02d}"
        try:
            clutter += _scene(config, pick, len(pick), rng, path, seed, prompt, True)
            progress(f"cluttered scene {k + 1}/{n_clutter} ({', '.join(m.name for m in pick)})")
        except RuntimeError as e:  # could not place them touching: say so, go on
            progress(f"cluttered scene {k + 1}/{n_clutter} skipped: {e}")
    hard = hard_cases(config, models, trials=hard_trials, seed=seed, out=out, prompt=prompt,
                      progress=progress) if hard_trials > 0 else []
    result = {"single": summarise(single), "cluttered": summarise(clutter) if clutter else None,
              "hard": summarise(hard) if hard else None,
              "rows": {"single": single, "cluttered": clutter, "hard": hard}, "trials": trials, "seed": seed,
              "config": config.to_dict(), "seconds": time.perf_counter() - t0,
              "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    write_json_atomic(out / "perception.json", result)
    return result
