import json

import numpy as np
import pytest

from app.bench import planning as bench
from app.config import Config
from robot.collision import CollisionScene, RobotCollisionModel
from robot.motion import using_scene
from robot.objects import builtin_object_set
from robot.world import World

KEYS = {"success_rate", "median_ms", "p95_ms", "mean_path_length_rad", "collisions_on_recheck"}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return builtin_object_set(tmp_path_factory.mktemp("assets"), ["soup_can", "cracker_box", "foam_brick"])


def check_block(b, n):
    assert set(b) == KEYS
    assert 0.0 <= b["success_rate"] <= 1.0
    assert b["median_ms"] > 0 and b["p95_ms"] >= b["median_ms"]
    assert b["collisions_on_recheck"] == 0
    if b["success_rate"] > 0:
        assert b["mean_path_length_rad"] > 0


def test_tiny_run_writes_planning_json_with_both_planners(models, tmp_path):
    pytest.importorskip("ompl")
    lines = []
    result = bench.run(Config(), queries=4, seed=0, out=tmp_path, models=models, ompl_native=False,
                       progress=lines.append)
    on_disk = json.loads((tmp_path / "planning.json").read_text())
    assert {"ours", "ompl"} <= set(on_disk) and on_disk["queries"] == 4
    for name in ("ours", "ompl"):
        check_block(on_disk[name], 4)
        assert on_disk[name] == pytest.approx(result[name])
    assert on_disk["ours"]["success_rate"] == 1.0
    kinds = set(on_disk["details"]["per_kind"]["ours"]) - {"carrying"}
    assert kinds == set(bench.KINDS)  # four queries: one of each kind
    assert any(line.startswith("query 4/4") for line in lines)
    table = bench.format_table(result)
    assert "ours" in table and "ompl" in table and "ours / ompl" in table


def test_without_ompl_the_ompl_block_is_empty(models, tmp_path):
    result = bench.run(Config(), queries=1, seed=1, out=tmp_path, models=models, with_ompl=False)
    check_block(result["ours"], 1)
    assert result["ompl"] == {k: None for k in KEYS}
    assert "—" in bench.format_table(result)


def test_queries_are_feasible_and_seeded(models):
    config = Config()
    with World(config) as world:
        model = RobotCollisionModel(world.arm.spec, world.arm.T_world_base, CollisionScene())
    scenes, qs = bench.build_scenes(config, models, model, queries=4, seed=3)
    _, again = bench.build_scenes(config, models, model, queries=4, seed=3)
    assert [q.kind for q in qs] == list(bench.KINDS)
    assert all(np.allclose(a.start, b.start) and np.allclose(a.goal, b.goal) for a, b in zip(qs, again))
    for q in qs:
        sc = scenes[q.scene]
        planning = CollisionScene.from_static_scene(sc["static"], margin=config.planning.collision_margin)
        for name, (mesh, T) in sc["objects"].items():
            planning.add_mesh(name, mesh, T)
        with using_scene(model, planning):
            if q.carried:
                model.attach(q.carried, sc["objects"][q.carried][0], q.T_tcp_object)
            try:
                assert model.is_valid(q.start) and model.is_valid(q.goal), q.kind
            finally:
                model.detach()


def test_rejects_no_queries(tmp_path):
    with pytest.raises(ValueError, match="queries"):
        bench.run(Config(), queries=0, seed=0, out=tmp_path)
