"""Tests of grasping.validation: the collision -> reachability -> physics chain on a can in the twin,
its reasons, the batched IK, and that the twin is put back after the physics trials."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from app.config import Config
from grasping.gripper import GripperModel
from grasping.grasp import Grasp
from grasping.samplers import AntipodalConfig, sample_antipodal
from grasping.validation import CHECKS, GraspResult, GraspValidator, ValidationConfig, validate
from robot.arm import top_down
from robot.bodies import BodyConfig, make_body, refined
from robot.shapes import BUILTIN_SHAPES, visual_mesh
from robot.twin import Twin

CAN_XY = (0.42, -0.02)
CONFIG = ValidationConfig()


@pytest.fixture(scope="module")
def twin():
    with Twin(Config()) as t:
        yield t


@pytest.fixture(scope="module")
def can(twin, tmp_path_factory):
    """A soup can standing on the table in the twin: (name, world mesh)."""
    mesh = visual_mesh(BUILTIN_SHAPES["soup_can"])
    lo, hi = mesh.bounds
    mesh.apply_translation([CAN_XY[0] - (lo[0] + hi[0]) / 2, CAN_XY[1] - (lo[1] + hi[1]) / 2,
                            twin.scene.table_height - lo[2]])
    body = make_body(mesh, tmp_path_factory.mktemp("can"), "can", BodyConfig(decomposition="hull"))
    twin.add_body("can", body)
    return "can", mesh


@pytest.fixture(scope="module")
def validator(twin):
    return GraspValidator.for_twin(twin, CONFIG)


@pytest.fixture(scope="module")
def candidates(twin, can):
    gripper = GripperModel.for_robot("xarm6")
    return sample_antipodal(can[1], AntipodalConfig(), gripper.params(), rng=np.random.default_rng(0),
                            table_height=twin.scene.table_height, n=64)


@pytest.fixture(scope="module")
def results(twin, can, validator, candidates):
    return validator.validate(candidates, twin, can[0], physics=True)


def _grasp(T: np.ndarray, width: float = 0.066) -> Grasp:
    y = T[:3, 1]
    return Grasp(T, width, 1.0, np.stack([T[:3, 3] - width / 2 * y, T[:3, 3] + width / 2 * y]))


def test_chain_validates_many_can_grasps_and_keeps_every_check(results, candidates):
    assert len(candidates) == 64 and len(results) == 64
    assert [r.grasp for r in results] == candidates  # the order given
    valid = [r for r in results if r.valid]
    assert len(valid) >= 10, [r.reason for r in results]
    for r in results:
        assert set(r.checks) == set(CHECKS)
        assert isinstance(r.reason, str)
        values = [r.checks[c] for c in CHECKS]
        if r.valid:
            assert values == [True, True, True]
        else:
            assert r.reason  # why not
        # a check runs only after the earlier ones passed
        first_not_true = next((i for i, v in enumerate(values) if v is not True), None)
        if first_not_true is not None:
            assert all(v is None for v in values[first_not_true + 1:])
        if r.checks["reachable"]:
            assert r.q_pregrasp is not None and r.q_grasp is not None and r.q_lift is not None
            assert np.allclose(r.approach[0], r.q_pregrasp) and np.allclose(r.approach[-1], r.q_grasp)
            assert np.allclose(r.lift_path[0], r.q_grasp) and np.allclose(r.lift_path[-1], r.q_lift)
        rec = r.record()
        assert set(rec) == {"pose", "width", "score", "valid", "checks", "reason"}
        json.dumps(r.to_dict())
    assert set(results.timings_ms) == {"setup", "collision", "reachability", "physics"}
    assert results.seconds > 0 and 10 <= results.physics_trials <= CONFIG.physics_trials


def test_found_configurations_reach_the_poses_within_tolerance(results, validator):
    r = next(r for r in results if r.valid)
    fk = validator.ik.tcp(np.array([r.q_pregrasp, r.q_grasp, r.q_lift]))
    targets = [r.grasp.pregrasp(), r.grasp.T_world_tcp, r.grasp.lift(CONFIG.lift_height)]
    for T, target in zip(fk, targets):
        assert np.linalg.norm(T[:3, 3] - target[:3, 3]) <= CONFIG.ik_position_tolerance
        cos = (np.trace(T[:3, :3].T @ target[:3, :3]) - 1) / 2
        assert math.degrees(math.acos(np.clip(cos, -1, 1))) <= CONFIG.ik_rotation_tolerance_deg
    assert np.all(r.q_grasp >= validator.ik.lower) and np.all(r.q_grasp <= validator.ik.upper)
    # the approach is straight: each state's TCP on the line from the pre-grasp to the grasp
    tcp = validator.ik.tcp(r.approach)[:, :3, 3]
    a, b = r.grasp.pregrasp()[:3, 3], r.grasp.position
    u = (b - a) / np.linalg.norm(b - a)
    off = (tcp - a) - ((tcp - a) @ u)[:, None] * u
    assert np.linalg.norm(off, axis=1).max() <= CONFIG.ik_position_tolerance


def test_unreachable_grasp_fails_reachability_with_a_reason(twin, can, validator):
    far = _grasp(top_down([1.6, 0.0, twin.scene.table_height + 0.3]))
    (r,) = validator.validate([far], twin, can[0])
    assert r.checks == {"collision": True, "reachable": False, "physics": None}
    assert r.reason.startswith("no IK for pre-grasp (") and r.reason.endswith(" off)") and " mm" in r.reason
    assert not r.valid and r.q_grasp is None


def test_gripper_in_the_table_fails_collision_with_a_reason(twin, can, validator):
    low = _grasp(top_down([0.30, 0.10, twin.scene.table_height + 0.002]))
    (r,) = validator.validate([low], twin, can[0])
    assert r.checks == {"collision": False, "reachable": None, "physics": None}
    assert r.reason == "gripper hits table at grasp"


def test_physics_holds_a_good_grasp_and_not_one_on_air(twin, can, results, validator):
    good = next(r for r in results if r.valid).grasp
    T_air = good.T_world_tcp.copy()
    T_air[1, 3] += 0.15  # beside the can, over the empty table
    air = _grasp(T_air, good.width)
    pose_before = twin.body_pose(can[0])
    q_before = twin.arm.q()
    r_good, r_air = validator.validate([good, air], twin, can[0], physics=True)
    assert r_good.checks == {"collision": True, "reachable": True, "physics": True} and r_good.valid
    assert r_air.checks == {"collision": True, "reachable": True, "physics": False}
    assert r_air.reason == "nothing gripped after closing" and not r_air.valid
    assert r_good.info["physics"]["lift_rise"] > 0.8 * CONFIG.lift_height
    # the trials ran inside Twin.saved(): the can and the arm are back
    assert np.allclose(twin.body_pose(can[0]), pose_before, atol=1e-6)
    assert np.allclose(twin.arm.q(), q_before, atol=1e-6)
    assert twin.client.getDynamicsInfo(twin.body_id(can[0]), -1)[0] == pytest.approx(twin.body(can[0]).mass)


def test_without_physics_valid_means_collision_and_reachability(twin, can, validator, candidates):
    res = validator.validate(candidates[:16], twin, can[0], physics=False)
    assert res.physics_trials == 0
    for r in res:
        assert r.checks["physics"] is None
        assert r.valid == bool(r.checks["collision"] and r.checks["reachable"])


def test_trial_limit_leaves_the_rest_untried_with_a_reason(twin, can, candidates):
    res = validate(candidates[:8], twin, can[0], ValidationConfig(physics_trials=2))
    tried = [r for r in res if r.checks["physics"] is not None]
    untried = [r for r in res if r.checks["reachable"] and r.checks["physics"] is None]
    assert len(tried) == 2 and untried
    assert all(not r.valid and "physics_trials limit (2)" in r.reason for r in untried)
    scores = sorted((r.grasp.score for r in res if r.checks["reachable"]), reverse=True)
    assert sorted(r.grasp.score for r in tried) == sorted(scores[:2])  # in score order


def test_batch_ik_solves_and_its_jacobian_is_the_derivative(validator):
    ik = validator.ik
    rng = np.random.default_rng(3)
    home = validator.spec.home
    Q = home + rng.uniform(-0.3, 0.3, (20, len(home)))
    targets = ik.tcp(Q)
    q, pe, re = ik.solve(targets, np.repeat(home[None], 20, axis=0), 80)
    assert np.all(pe < 1e-3) and np.all(re < math.radians(0.5))
    J = ik.jacobian(Q[:1])[0]
    eps = 1e-6
    for k in range(len(home)):
        dq = np.zeros(len(home))
        dq[k] = eps
        T0, T1 = ik.tcp(np.array([Q[0] - dq, Q[0] + dq]))
        assert np.allclose((T1[:3, 3] - T0[:3, 3]) / (2 * eps), J[:3, k], atol=1e-5)
        dR = T1[:3, :3] @ T0[:3, :3].T
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2 / (2 * eps)
        assert np.allclose(w, J[3:, k], atol=1e-5)


def test_pregrasp_restarts_reach_what_home_does_not_and_keep_what_it_does(twin, validator):
    ik, home = validator.ik, validator.spec.home
    rng = np.random.default_rng(5)
    lo, hi = np.maximum(ik.lower, -np.pi), np.minimum(ik.upper, np.pi)
    targets = ik.tcp(rng.uniform(lo, hi, (40, len(home))))  # reachable by construction, many far from home
    cfg = validator.config
    tol = (cfg.ik_position_tolerance, math.radians(cfg.ik_rotation_tolerance_deg))
    q0, pe0, re0 = ik.solve(targets, np.repeat(home[None], 40, axis=0), cfg.ik_iterations)
    from_home = (pe0 <= tol[0]) & (re0 <= tol[1])
    Q, pe, re = validator._solve_pregrasps(targets, np.random.default_rng(0))
    reached = (pe <= tol[0]) & (re <= tol[1])
    assert not from_home.all() and reached.sum() > from_home.sum()
    assert np.array_equal(Q[from_home], q0[from_home])  # home's solutions stand
    fk_pe, fk_re = ik.errors(Q, targets)
    assert np.allclose(fk_pe, pe) and np.allclose(fk_re, re)  # the residuals are those of the returned joints
    assert np.all(pe + 0.3 * re <= pe0 + 0.3 * re0 + 1e-12)  # never worse than from home


def test_a_physics_trial_run_on_its_own_is_the_one_validate_runs(twin, can, validator, candidates, results):
    lazy = validator.validate(candidates, twin, can[0], physics=False)
    i = max((k for k, r in enumerate(lazy) if r.checks["reachable"]), key=lambda k: lazy[k].grasp.score)
    assert lazy[i].checks["physics"] is None and lazy[i].valid  # not tried yet: valid as far as checked
    held = validator.physics_trial(lazy[i], twin, can[0])
    assert held == bool(results[i].checks["physics"]) and lazy[i].valid == results[i].valid
    assert lazy[i].info["physics"].keys() == results[i].info["physics"].keys()
    unchecked = GraspResult(candidates[0])
    with pytest.raises(ValueError, match="did not pass"):
        validator.physics_trial(unchecked, twin, can[0])


def test_unknown_target_is_named(twin, validator, candidates):
    with pytest.raises(KeyError, match="nope"):
        validator.validate(candidates[:1], twin, "nope")
    with pytest.raises(ValueError, match="physics_trials"):
        ValidationConfig(physics_trials=-1)


def test_trial_mass_is_scaled_then_clipped(twin, can, results, validator):
    cfg = validator.config
    assert validator.trial_mass(0.05) == pytest.approx(cfg.trial_mass_min)
    assert validator.trial_mass(0.2) == pytest.approx(min(cfg.trial_mass_scale * 0.2, cfg.trial_mass_max))
    assert validator.trial_mass(5.0) == pytest.approx(cfg.trial_mass_max)
    assert GraspValidator.for_twin(twin, ValidationConfig(trial_mass_max=0.0)).trial_mass(5.0) == pytest.approx(
        cfg.trial_mass_scale * 5.0)
    # the trials ran with that mass and closed the gripper as execution does (on the can: short of closed)
    tried = [r for r in results if r.checks["physics"] is not None]
    mass = twin.client.getDynamicsInfo(twin.body_id(can[0]), -1)[0]
    for r in tried:
        assert r.info["physics"]["mass"] == pytest.approx(validator.trial_mass(mass))
    held = [r for r in tried if r.checks["physics"]]
    assert held and all(0.0 < r.info["physics"]["fraction_closed"] < 0.5 for r in held)
    assert results.physics_trials <= CONFIG.physics_trials
    if CONFIG.physics_stop_after:
        assert len(held) <= CONFIG.physics_stop_after


def test_the_trial_sets_the_other_bodies_aside_and_puts_them_back(twin, can, results, validator, tmp_path,
                                                                  monkeypatch):
    """Registered meshes of touching objects can overlap; the physics trial tests the grip alone
    (check 1 covered the neighbours): other bodies are away while it runs, back after it."""
    import grasping.validation as validation

    good = next(r for r in results if r.valid).grasp
    box = visual_mesh(BUILTIN_SHAPES["gelatin_box"])
    lo, hi = box.bounds
    box.apply_translation([CAN_XY[0] + 0.15 - lo[0], CAN_XY[1] - (lo[1] + hi[1]) / 2, twin.scene.table_height - lo[2]])
    twin.add_body("neighbour", make_body(box, tmp_path / "n", "neighbour", BodyConfig(decomposition="hull")))
    seen = []
    real_close = validation.close_gripper

    def spy(world, config):  # where the neighbour is while the trial closes the gripper
        seen.append(world.body_pose("neighbour")[:3, 3].copy())
        return real_close(world, config)
    monkeypatch.setattr(validation, "close_gripper", spy)
    try:
        pose = twin.body_pose("neighbour")
        (r,) = validator.validate([good], twin, can[0], physics=True)
        assert r.checks["physics"] is True, r.reason
        assert seen and np.linalg.norm(seen[0] - pose[:3, 3]) > 5.0  # far away during the trial
        assert np.allclose(twin.body_pose("neighbour"), pose, atol=1e-6)  # and back after it
    finally:
        twin.remove_body("neighbour")


def test_collision_free_is_the_chains_collision_check(twin, can, validator, candidates, results):
    free = validator.collision_free(twin, can[0])
    assert [free(g) for g in candidates] == [bool(r.checks["collision"]) for r in results]
    assert not free(_grasp(top_down([CAN_XY[0], CAN_XY[1], twin.scene.table_height - 0.01])))  # in the table


def test_validate_takes_over_the_samplers_collision_check(twin, can, validator, candidates, results):
    free = validator.collision_free(twin, can[0])
    kept = [g for g in candidates if free(g)]
    again = validator.validate(kept, twin, can[0], physics=False, checked=free)
    plain = validator.validate(kept, twin, can[0], physics=False)
    assert [r.checks for r in again] == [r.checks for r in plain] and [r.reason for r in again] == [r.reason for r in plain]
    assert all(r.grasp is g for r, g in zip(again, kept))
    with pytest.raises(ValueError, match="collision check given is for 'can' with another validator"):
        GraspValidator.for_twin(twin, CONFIG).validate(kept, twin, can[0], checked=free)


def test_grasps_hidden_by_the_decomposition_are_told_from_grasps_the_mesh_refuses(twin, validator, tmp_path,
                                                                                   dumbbell):
    """One convex hull fills the dumbbell's waist: a grasp across the 6 cm bar meets only the body's
    convex part, not its mesh; decomposed finer (robot.bodies.refined), the grasp is free. A grasp
    across a 10 cm end block meets the mesh itself and is not reported."""
    x, y, z0 = 0.42, 0.14, twin.scene.table_height
    mesh = dumbbell(x, y, z0)
    twin.add_body("dumbbell", make_body(mesh, tmp_path / "hull", "dumbbell", BodyConfig(decomposition="hull")))
    try:
        waist = _grasp(top_down([x, y, z0 + 0.03]), width=0.06)
        block = _grasp(top_down([x + 0.04, y, z0 + 0.03]), width=0.085)
        rs = validator.validate([waist, block], twin, "dumbbell", physics=False)
        assert [r.reason for r in rs] == ["gripper hits dumbbell at grasp"] * 2
        assert [r.grasp for r in validator.hidden_by_decomposition(rs, mesh, "dumbbell")] == [waist]
        finer = refined(BodyConfig(decomposition="hull"))
        assert finer.decomposition == "coacd" and finer.coacd_threshold == BodyConfig().refine_threshold
        assert refined(BodyConfig(refine_threshold=0.0)) is None and refined(BodyConfig(coacd_threshold=0.03)) is None
        body = make_body(mesh, tmp_path / "finer", "dumbbell", finer)
        assert body.n_convex >= 3
        twin.update_body("dumbbell", body)
        (r,) = validator.validate([waist], twin, "dumbbell", physics=False)
        assert r.checks["collision"] is True
        assert validator.hidden_by_decomposition([r], mesh, "dumbbell") == []
    finally:
        twin.remove_body("dumbbell")


def test_a_pre_grasp_out_of_reach_is_tried_closer_along_the_approach(twin, can, validator):
    """A grasp 0.5 m out, its approach tilted 40 deg back toward the robot (the hand comes from
    beyond): its pre-grasp 10 cm back lies further out and higher, beyond the arm's reach, the
    one 5 cm back does not; the approach is validated from there. With the fallback off it fails."""
    tilt = np.radians(40.0)
    a = np.array([-np.sin(tilt), 0.0, -np.cos(tilt)])
    y = np.array([0.0, 1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.c_[np.cross(y, a), y, a]
    T[:3, 3] = [0.5, 0.0, twin.scene.table_height + 0.04]
    g = _grasp(T)
    (r,) = validator.validate([g], twin, can[0], physics=False)
    assert r.checks["reachable"] and r.info["standoff"] == pytest.approx(0.04), r.reason
    pre = validator.ik.tcp(r.q_pregrasp[None])[0]
    assert np.linalg.norm(pre[:3, 3] - g.pregrasp(0.04)[:3, 3]) < 0.005
    strict = GraspValidator.for_twin(twin, dataclasses.replace(CONFIG, short_standoff=0.0))
    (r,) = strict.validate([g], twin, can[0], physics=False)
    assert not r.checks["reachable"] and r.reason.startswith("no IK for pre-grasp")
