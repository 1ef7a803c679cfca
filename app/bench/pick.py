"""``twinpick bench pick``: the paper's Table III — pick-and-place of sequential objects.

``rounds`` runs of the task runner (:func:`app.orchestrator.run_session`), each with ``n_objects``
objects of the set placed at random (round ``r`` seeded ``seed * 1000 + r``), each a full session
record under ``OUT/sessions/round_<r>/``. Per round and over all rounds:

- **in bin** — objects truly inside the bin at the end / objects on the table (the target figure;
  VGN's "percent cleared");
- **success rate** — attempts that truly placed their object without a collision / attempts
  (grasped, lifted, placed in the bin, no drop, no collision: Table III's criterion);
- **claimed = truth** — attempts whose runner judgement (what the robot observed) matches the
  world's truth; every disagreement is listed, with how far the truth object's URDF origin lay
  inside or outside the volume the truth counts (``outcome.json``'s ``truth.margin_m``), and those
  within :data:`BORDER_M` of its borders counted apart;
- **makespan per 10 objects** — the round's compute plus executed motion time (simulated, at the
  robot's limits), scaled to 10 objects;
- **compute per object** — median over attempts of perception (its share of the frame) + grasp
  sampling and validation + planning; the twin bodies (convex decomposition) apart.

``--batch K`` puts ``K`` objects on the table at a time, the next ``K`` once the runner has none
left to try (default: all ``n_objects`` at once, the cluttered case). Ablations are rows of
separate invocations through ``--set`` (e.g. ``generation.backend=hull``,
``grasping.sampler=centroid``); ``OUT/pick.json`` holds the row, its label and every round.
"""
from __future__ import annotations

import os
import platform
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np

from app.bench.reference import reference_ms
from app.orchestrator import run_session
from app.pick import compute_ms
from app.record import SessionReader, write_json_atomic
from robot.world import PlacementError

#: scenes drawn per round before a placement failure ends the benchmark
PLACEMENT_RETRIES = 5
#: m, a disagreement whose truth object's origin lay this near the truth's bin volume's borders
#: is counted apart: there the truth turns on where the model file puts the origin (the cracker
#: box's lies on one of its large faces), which no camera sees
BORDER_M = 0.01


def _median(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def run(config, objects: Path | None, *, rounds: int, n_objects: int, seed: int, out: Path, label: str = "",
        batch: int = 0, progress: Callable[[str], None] = lambda m: None) -> dict:
    """Run the benchmark (``batch`` objects on the table at a time, 0: all); returns and writes
    ``out/pick.json``."""
    if not (isinstance(rounds, int) and rounds >= 1):
        raise ValueError(f"--rounds {rounds!r}: expected a positive integer")
    if not (isinstance(n_objects, int) and n_objects >= 1):
        raise ValueError(f"--n-objects {n_objects!r}: expected a positive integer")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = config.replace({"objects.n_objects": n_objects, "objects.batch": batch})
    reference = {"start": reference_ms(config)}  # the host's speed now (app.bench.reference)
    progress(f"host reference workload: {reference['start']:.0f} ms")
    t0 = time.perf_counter()
    per_round, attempts = [], []
    for r in range(rounds):
        folder = out / "sessions" / f"round_{r:02d}"
        progress(f"round {r + 1}/{rounds}: {n_objects} objects -> {folder}")
        round_seed = seed * 1000 + r
        for _ in range(PLACEMENT_RETRIES):
            try:
                run_session(config, folder, seed=round_seed, objects=objects,
                            progress=lambda m, r=r: progress(f"  [{r + 1}] {m}"))
                break
            except PlacementError as e:  # these objects did not fit the table: draw the scene again
                progress(f"round {r + 1}: {e}; drawing the scene again with seed {round_seed + 100}")
                shutil.rmtree(folder)
                round_seed += 100
        else:
            raise PlacementError(f"round {r + 1}: no scene of {n_objects} objects fits the workspace in "
                                 f"{PLACEMENT_RETRIES} draws (--batch places fewer at a time)")
        s = SessionReader(folder).summary()
        rows = _attempt_rows(folder)
        attempts += rows
        per_round.append({"round": r, "session": str(folder), "seed": round_seed, "objects": s["objects_on_table"],
                          "in_bin": len(s["objects_in_bin"]), "attempts": s["attempts"],
                          "claimed": s["successes"], "truth": s["truth_successes"],
                          "disagreements": s["disagreements"], "makespan_s": s["makespan_s"],
                          "compute_s": s["compute_s"], "motion_s": s["motion_s"],
                          "failures": s["failures"]})
        progress(f"round {r + 1}: {len(s['objects_in_bin'])} of {s['objects_on_table']} in the bin, "
                 f"{s['truth_successes']} of {s['attempts']} attempts placed, makespan {s['makespan_s']:.1f} s")
    reference["end"] = reference_ms(config)
    result = {"label": label or "defaults", "rounds": per_round, "summary": summarise(per_round, attempts),
              "attempts": attempts, "n_objects": n_objects, "batch": batch or n_objects, "seed": seed,
              "config": config.to_dict(),
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                          "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
                          "reference_ms": reference},
              "seconds": time.perf_counter() - t0}
    write_json_atomic(out / "pick.json", result)
    return result


def _attempt_rows(folder: Path) -> list[dict]:
    """Per attempt: outcome.json with its timings, from a session record."""
    reader = SessionReader(folder)
    rows = []
    for oid in reader.object_ids():
        o = reader.object_json(oid, "outcome.json")
        if o is None:
            continue
        t = o.get("timings_ms", {})
        rows.append({"session": str(folder), "object": oid, "placed": o["placed"], "picked": o["picked"],
                     "collided": bool(o.get("collisions")),
                     "truth_placed": o["truth"]["in_bin"], "truth_object": o["truth"]["object"],
                     "truth_margin_m": o["truth"].get("margin_m"),  # records before it have none
                     "reason": o["reason"], "timings_ms": t,
                     "compute_ms": compute_ms(t),
                     "twin_ms": t.get("twin", 0.0), "motion_s": o.get("motion_s", 0.0)})
    return rows


def summarise(per_round: list[dict], attempts: list[dict]) -> dict:
    objects = sum(r["objects"] for r in per_round)
    in_bin = sum(r["in_bin"] for r in per_round)
    n_att = len(attempts)
    truth = sum(a["truth_placed"] and a["placed"] and not a["collided"] for a in attempts)
    agree = sum(a["placed"] == a["truth_placed"] for a in attempts)
    border = sum(a["placed"] != a["truth_placed"] and a.get("truth_margin_m") is not None
                 and abs(a["truth_margin_m"]) <= BORDER_M for a in attempts)
    makespan_10 = [10 * r["makespan_s"] / r["objects"] for r in per_round if r["objects"]]
    reasons: dict[str, int] = {}
    for a in attempts:
        if not a["placed"] or a["collided"]:
            key = a["reason"].split(" among")[0].split(" (")[0].split(":")[0][:60]
            reasons[key] = reasons.get(key, 0) + 1
    return {"objects": objects, "in_bin": in_bin, "percent_in_bin": 100.0 * in_bin / objects if objects else None,
            "attempts": n_att, "success_rate": truth / n_att if n_att else None,
            "claimed": sum(a["placed"] for a in attempts), "truth_placed": sum(a["truth_placed"] for a in attempts),
            "collisions": sum(a["collided"] for a in attempts),
            "agreement": agree / n_att if n_att else None, "disagreements": n_att - agree,
            "disagreements_at_border": border,
            "makespan_per_10_s": {"mean": float(np.mean(makespan_10)) if makespan_10 else None,
                                  "std": float(np.std(makespan_10)) if makespan_10 else None},
            "compute_per_object_s": _median([a["compute_ms"] / 1000 for a in attempts]),
            "twin_per_object_s": _median([a["twin_ms"] / 1000 for a in attempts]),
            "motion_per_object_s": _median([a["motion_s"] for a in attempts if a["motion_s"] > 0]),  # executed
            "stage_median_ms": {k: _median([a["timings_ms"].get(k) for a in attempts])
                                for k in ("perception", "twin", "sampling", "validation", "planning", "observation")},
            "failure_reasons": reasons}


def _border_words(margin: float | None) -> str:
    """Where the truth object's origin lay against the truth's bin volume, for a disagreement line."""
    if margin is None:
        return ""
    where = "inside" if margin >= 0 else "outside"
    return f"; its origin {1000 * abs(margin):.0f} mm {where} the volume the truth counts"


def format_table(result: dict) -> str:
    s = result["summary"]

    def f(x, fmt):
        return "—" if x is None else format(x, fmt)

    lines = [f"Pick and place (Table III) — {len(result['rounds'])} rounds x {result['n_objects']} objects, "
             f"{result.get('batch', result['n_objects'])} on the table at a time",
             f"{'':24s}{'in bin':>9s}{'success':>9s}{'claimed=truth':>15s}{'makespan/10':>13s}"
             f"{'compute/obj':>13s}{'twin/obj':>10s}{'motion/obj':>12s}",
             f"{result['label'][:24]:24s}{f(s['percent_in_bin'], '.1f') + ' %':>9s}"
             f"{f(None if s['success_rate'] is None else 100 * s['success_rate'], '.1f') + ' %':>9s}"
             f"{f(None if s['agreement'] is None else 100 * s['agreement'], '.0f') + ' %':>15s}"
             f"{f(s['makespan_per_10_s']['mean'], '.1f') + ' s':>13s}{f(s['compute_per_object_s'], '.2f') + ' s':>13s}"
             f"{f(s['twin_per_object_s'], '.2f') + ' s':>10s}{f(s['motion_per_object_s'], '.1f') + ' s':>12s}"]
    lines.append(f"{s['in_bin']} of {s['objects']} objects in the bin; {s['truth_placed']} of {s['attempts']} attempts "
                 f"placed (runner claimed {s['claimed']}, {s['disagreements']} disagreements with the truth; "
                 f"{s['collisions']} with a collision)")
    st = s["stage_median_ms"]
    lines.append("median per attempt: " + ", ".join(f"{k} {f(v, '.0f')} ms" for k, v in st.items()))
    if s["failure_reasons"]:
        lines.append("failures: " + "; ".join(f"{k} x{v}" for k, v in sorted(s["failure_reasons"].items(),
                                                                              key=lambda kv: -kv[1])))
    for r in result["rounds"]:
        for d in r["disagreements"]:
            lines.append(f"disagreement round {r['round']}: {d['object']} claimed {'placed' if d['placed'] else 'not placed'}"
                         f", truth {'in' if d['truth_placed'] else 'not in'} the bin ({d['reason'] or 'no reason'})"
                         + _border_words(d.get("truth_margin_m")))
    ref = result.get("machine", {}).get("reference_ms")
    if ref:
        lines.append(f"host reference workload (app.bench.reference): {ref['start']:.0f} ms before the rounds, "
                     f"{ref['end']:.0f} ms after (compare compute figures with the host's speed beside them)")
    at_border = (f" ({s['disagreements_at_border']} within {100 * BORDER_M:.0f} cm of the truth's borders)"
                 if s.get("disagreements_at_border") else "")
    lines.append(f"targets: >= 95 % in the bin: {f(s['percent_in_bin'], '.1f')} %; claimed = truth: "
                 f"{s['disagreements']} disagreements{at_border}; median compute per object <= 2 s: "
                 f"{f(s['compute_per_object_s'], '.2f')} s")
    return "\n".join(lines)
