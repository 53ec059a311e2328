"""``sfm_envs/Wander-v0``: range finder, stall detector, arenas, resets, controllers, metrics.

The Gymnasium/SB3 conformance checks for this id are in ``test_env_api.py`` (parametrised over
``ENV_IDS``). Real PyBullet in DIRECT mode throughout.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pybullet
import pytest

import sfm_envs  # noqa: F401
from sfm_envs.assets import make_wander_robot_urdf as spec
from sfm_envs.envs.wander import WanderEnv
from sfm_envs.envs.wander.arena import FINE, generate_arena
from sfm_envs.envs.wander.metrics import EpisodeRecorder, episode_metrics, jam_spans, summarize
from sfm_envs.operators import NaiveAvoider, WanderTeacher, make_naive_controller, make_operator
from sfm_envs.robots.wander_robot import MAX_WHEEL_SPEED, RAY_HEIGHT, RAY_START, WanderRobot
from sfm_envs.sim import Simulation

ENV_ID = "sfm_envs/Wander-v0"


def bare_world(n_rays: int = 16, max_range: float = 2.0) -> tuple[Simulation, WanderRobot]:
    """A floor and the robot at the origin facing +x, nothing else."""
    sim = Simulation(control_dt=0.05, substeps=5)
    c = sim.client
    floor = c.createMultiBody(0.0, c.createCollisionShape(pybullet.GEOM_PLANE))
    c.changeDynamics(floor, -1, lateralFriction=1.0)
    robot = WanderRobot(sim, n_rays=n_rays, max_range=max_range)
    robot.place(0.0, 0.0, 0.0)
    return sim, robot


# -- the range finder -----------------------------------------------------------------------
@pytest.mark.parametrize(("distance", "bearing_index", "yaw"),
                         [(0.5, 0, 0.0), (1.234, 4, 0.0), (0.3, 12, 0.7), (1.9, 2, -2.0)])
def test_range_matches_a_wall_at_a_known_distance(distance, bearing_index, yaw):
    sim, robot = bare_world()
    try:
        robot.place(0.3, -0.2, yaw)
        robot.read_pose()
        # a wide wall whose face is `distance` m from the robot's centre along ray bearing_index
        bearing = yaw + 2 * math.pi * bearing_index / 16
        normal = np.array([math.cos(bearing), math.sin(bearing)])
        half_t = 0.05
        centre = np.array([0.3, -0.2]) + normal * (distance + half_t)
        sim.add_box((half_t, 1.5, 0.3), (centre[0], centre[1], 0.3),
                    orientation=(0.0, 0.0, math.sin(bearing / 2), math.cos(bearing / 2)))
        ranges, ids = robot.ranges()
        expected = (distance - RAY_START) / robot.max_range
        assert ranges[bearing_index] == pytest.approx(expected, abs=1e-4)  # 0.2 mm
        assert ids[bearing_index] >= 0 and ids[bearing_index] != robot.body
        # the rays on the other side see nothing
        opposite = (bearing_index + 8) % 16
        assert ranges[opposite] == 1.0 and ids[opposite] == -1
    finally:
        sim.close()


def test_ranges_in_the_env_observation_match_geometry_and_are_normalised():
    env = WanderEnv(arena_seed=3)
    try:
        obs, info = env.reset(seed=0)
        assert obs["ranges"].shape == (16,)
        assert np.all((obs["ranges"] >= 0) & (obs["ranges"] <= 1))
        # check every ray against an independent ray cast from the pose in info
        x, y, yaw = info["pose"]
        c = env.sim.client
        for k in range(16):
            b = yaw + 2 * math.pi * k / 16
            d = np.array([math.cos(b), math.sin(b), 0.0])
            p0 = np.array([x, y, RAY_HEIGHT]) + RAY_START * d
            hit = c.rayTest(p0.tolist(), (p0 + 2.0 * d).tolist())[0]
            expected = hit[2] if hit[0] >= 0 else 1.0
            assert obs["ranges"][k] == pytest.approx(expected, abs=2e-3)
    finally:
        env.close()


@pytest.mark.parametrize("n_rays", [16, 12, 7])
def test_ray_bearings_are_the_robots_ring_and_every_reader_agrees_on_the_front(n_rays):
    from sfm_envs.envs.wander import ray_bearings, sector
    from sfm_envs.operators.wander import _RangeGeometry
    from sfm_envs.teleop import ScriptedDevice
    from sfm_envs.teleop.takeover import ScriptedTakeover
    from sfm_toolkit.wander_skills import front_rays

    env = gym.make("sfm_envs/Wander-v0", n_rays=n_rays)
    try:
        env.reset(seed=0)
        robot = env.unwrapped.robot
        b = ray_bearings(n_rays)
        assert b.min() > -math.pi and b.max() <= math.pi
        np.testing.assert_allclose(np.cos(b), np.cos(robot.bearings), atol=1e-12)
        np.testing.assert_allclose(np.sin(b), np.sin(robot.bearings), atol=1e-12)
        front = sector(n_rays, math.pi / 4)
        assert front[0] and front.sum() == 1 + 2 * (n_rays // 8)
        geom = _RangeGeometry(env.unwrapped)
        np.testing.assert_array_equal(geom.front45, front)
        take = ScriptedTakeover(env, lambda e: _Stop(), ScriptedDevice(env, task="wander"))
        ranges = np.linspace(0.2, 1.0, n_rays)
        want = ranges[front].min() * env.unwrapped.max_range
        assert take.front_distance({"ranges": ranges}) == pytest.approx(want)
        assert front_rays(n_rays) == np.flatnonzero(front).tolist()
    finally:
        env.close()


class _Stop:
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(2), state


def test_rays_start_outside_the_body_and_never_see_the_robot():
    sim, robot = bare_world(n_rays=32)
    try:
        assert RAY_START > spec.BODY_RADIUS
        starts = np.linalg.norm(robot.ray_from_local[:, :2], axis=1)
        np.testing.assert_allclose(starts, RAY_START)
        assert np.all(robot.ray_from_local[:, 2] + spec.WHEEL_RADIUS > spec.GROUND_CLEARANCE
                      + spec.BODY_HEIGHT)  # above the top of the body
        ranges, ids = robot.ranges()
        assert ranges.shape == (32,) and np.all(ranges == 1.0) and ids == [-1] * 32
        # a ray cast into the body from outside does hit it: the filter has work to do
        hit = sim.client.rayTest([1.0, 0.0, 0.08], [0.0, 0.0, 0.08])[0]
        assert hit[0] == robot.body
    finally:
        sim.close()


def test_number_of_rays_and_range_are_configurable():
    env = gym.make(ENV_ID, n_rays=7, max_range=1.0, arena_seed=1)
    try:
        obs, _ = env.reset(seed=0)
        assert obs["ranges"].shape == (7,)
        assert env.observation_space["ranges"].shape == (7,)
        assert env.unwrapped.robot.max_range == 1.0
    finally:
        env.close()


# -- the stall detector and bumper ----------------------------------------------------------
def move_to_open_spot(env: WanderEnv, yaw: float = 0.3) -> None:
    """Put the robot (at rest) where it is farthest from every wall and movable object."""
    arena = env.arena
    pts = arena.fine_points(arena.reachable)
    room = arena.clearance[arena.reachable]
    for m in arena.movables:
        room = np.minimum(room, np.hypot(pts[:, 0] - m.x, pts[:, 1] - m.y))
    x, y = pts[int(np.argmax(room))]
    assert room.max() > 0.9
    env.robot.place(float(x), float(y), yaw)
    env.robot.sync_encoders()


def test_stall_flag_rises_when_driven_into_a_wall_and_falls_when_backing_off():
    env = WanderEnv(arena_seed=0)
    try:
        env.reset(seed=0)
        move_to_open_spot(env)
        # put a wall 0.6 m ahead of the robot's centre and drive at it
        x, y, yaw = env.pose
        d = np.array([math.cos(yaw), math.sin(yaw)])
        centre = np.array([x, y]) + d * (0.6 + 0.05)
        env.sim.add_box((0.05, 1.0, 0.15), (centre[0], centre[1], 0.15),
                        orientation=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
        forward = np.array([1.0, 1.0], dtype=np.float32)
        first_bump = first_stall = None
        for k in range(60):
            obs, reward, *_, info = env.step(forward)
            if obs["bump"][0] and first_bump is None:
                first_bump = k
            if obs["stalled"][0] and first_stall is None:
                first_stall = k
                assert reward < 0
        assert first_bump is not None and first_stall is not None
        # 0.42 m to go at 0.5 m/s: contact after ~18 steps; stalled within 0.5 s of it
        assert 12 <= first_bump <= 24
        assert first_bump < first_stall <= first_bump + 10
        assert obs["stalled"][0] == 1.0 and info["stalled"]
        assert np.all(np.abs(obs["wheel_speed"]) < 0.1)  # the encoders see the stall
        assert info["collisions"] == 1
        assert info["stalled_time"] > 1.0
        # the robot's centre is one body radius from the wall face, no further
        x2, y2, _ = info["pose"]
        gap = 0.6 - float(np.dot([x2 - x, y2 - y], d))
        assert gap == pytest.approx(spec.BODY_RADIUS, abs=3e-3)
        # the front ray reads (almost) zero, not "free": the ring starts outside the wall
        assert obs["ranges"][0] < 0.01
        # backing off clears the flag
        for _ in range(10):
            obs, *_ = env.step(-forward)
        assert obs["stalled"][0] == 0.0 and obs["bump"][0] == 0.0
        assert np.all(obs["wheel_speed"] < -0.8)
    finally:
        env.close()


def test_no_stall_in_free_driving_or_when_standing_still():
    env = WanderEnv(arena_seed=0)
    try:
        env.reset(seed=0)
        move_to_open_spot(env)
        for a in ([0.0, 0.0], [0.05, 0.05], [0.8, -0.8], [-0.8, 0.8], [0.6, 0.3]):
            for _ in range(12):
                obs, *_ = env.step(np.array(a, dtype=np.float32))
                assert obs["stalled"][0] == 0.0
                assert obs["bump"][0] == 0.0
        assert env.step(np.zeros(2, dtype=np.float32))[4]["stalled_time"] == 0.0
    finally:
        env.close()


def test_wheel_speed_observation_follows_the_command():
    env = WanderEnv(arena_seed=0)
    try:
        env.reset(seed=0)
        move_to_open_spot(env)
        for _ in range(10):
            obs, *_ = env.step(np.array([0.5, -0.3], dtype=np.float32))
        np.testing.assert_allclose(obs["wheel_speed"], [0.5, -0.3], atol=0.02)
        assert MAX_WHEEL_SPEED * spec.WHEEL_RADIUS == pytest.approx(0.5)
    finally:
        env.close()


# -- arenas, resets, determinism -------------------------------------------------------------
def test_same_arena_seed_same_arena_different_seed_different():
    a, b, c = generate_arena(5), generate_arena(5), generate_arena(6)
    assert a.walls == b.walls and a.movables == b.movables
    np.testing.assert_array_equal(a.free_cells, b.free_cells)
    assert a.walls != c.walls


@pytest.mark.parametrize("seed", range(6))
def test_arenas_have_every_feature_and_connected_free_space(seed):
    arena = generate_arena(seed)
    kinds = [k for k, *_ in arena.features]
    for needed in ("dead_end", "wedge", "corridor", "corner", "boxes", "movables", "empty"):
        assert needed in kinds
    assert kinds.count("dead_end") >= 2
    assert 4 <= len(arena.movables) <= 6
    assert all(m.mass > 0 and 2 * m.hz > RAY_HEIGHT for m in arena.movables)
    # most of the floor is reachable by the robot's centre, and there are start poses
    assert arena.n_free_cells > 0.5 * arena.nx * arena.ny
    assert len(arena.start_candidates()) > 100
    # the dead ends are reachable inside: some reachable point lies within each U
    pts = arena.fine_points(arena.reachable)
    for kind, x, y, _ in arena.features:
        if kind == "dead_end":
            assert np.min(np.hypot(pts[:, 0] - x, pts[:, 1] - y)) < 0.3
    assert FINE < 0.05


def test_every_wall_is_built_in_pybullet():
    """PyBullet silently drops shapes beyond 16 in a shape array; the arena splits them."""
    arena = generate_arena(0)
    assert len(arena.walls) > 16
    sim = Simulation()
    try:
        static_ids, movable_ids = arena.build(sim)
        assert len(static_ids) == math.ceil(len(arena.walls) / 16)
        c = sim.client
        hits = c.rayTestBatch([[w.x, w.y, 1.0] for w in arena.walls],
                              [[w.x, w.y, 0.05] for w in arena.walls])
        tops = [h[3][2] for h in hits]
        assert all(h[0] in static_ids for h in hits)
        np.testing.assert_allclose(tops, 2 * arena.walls[0].hz, atol=1e-6)
        assert len(movable_ids) == len(arena.movables)
    finally:
        sim.close()


def test_every_reset_rebuilds_the_world_from_empty():
    env = WanderEnv()
    try:
        o1, i1 = env.reset(seed=11)
        c = env.sim.client
        n_bodies = c.getNumBodies()
        robot_body = env.robot.body
        arena = env.arena
        for _ in range(40):
            env.step(env.action_space.sample())
        o2, i2 = env.reset(seed=11)  # same seed: same arena, rebuilt (its geometry reused)
        assert env.arena is arena
        assert env.robot.body == robot_body and c.getNumBodies() == n_bodies  # nothing left over
        for key in o1:
            np.testing.assert_array_equal(o1[key], o2[key])
        np.testing.assert_array_equal(i1["pose"], i2["pose"])
        o3, i3 = env.reset(seed=12)
        assert i3["arena_seed"] != i1["arena_seed"]
        # a fresh environment with that seed is bit-identical (the rebuild starts from empty)
        fresh = WanderEnv()
        try:
            o4, i4 = fresh.reset(seed=12)
            for key in o3:
                np.testing.assert_array_equal(o3[key], o4[key])
            a = np.array([0.7, 0.4], dtype=np.float32)
            for _ in range(50):
                s3, s4 = env.step(a), fresh.step(a)
                for key in s3[0]:
                    np.testing.assert_array_equal(s3[0][key], s4[0][key])
        finally:
            fresh.close()
        # observations are copies
        o3["ranges"][:] = 0
        assert env.step(a)[0]["ranges"].max() > 0
    finally:
        env.close()


def test_fixed_arena_seed_and_reset_option():
    env = WanderEnv(arena_seed=4)
    try:
        _, i1 = env.reset(seed=0)
        _, i2 = env.reset(seed=1)
        assert i1["arena_seed"] == i2["arena_seed"] == 4
        assert not np.array_equal(i1["pose"], i2["pose"])  # start pose still drawn
        _, i3 = env.reset(seed=0, options={"arena_seed": 9})
        assert i3["arena_seed"] == 9
    finally:
        env.close()


def test_coverage_reward_and_info():
    env = WanderEnv(arena_seed=2)
    try:
        _, info = env.reset(seed=0)
        assert info["cells_visited"] == 1
        assert info["coverage"] == pytest.approx(1 / env.arena.n_free_cells)
        total = 0.0
        for _ in range(40):  # 1 m straight ahead (the start has 0.35 m clearance: turn first)
            _, r, _, _, info = env.step(np.array([0.6, 0.6], dtype=np.float32))
            total += r
        expected = (info["cells_visited"] - 1) - info["collisions"] - info["stalled_time"]
        assert total == pytest.approx(expected, abs=1e-9)
        assert set(info) >= {"coverage", "collisions", "stalled_time", "pose", "time"}
        assert info["pose"].shape == (3,) and info["time"] == pytest.approx(2.0)
    finally:
        env.close()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"n_rays": 0}, "n_rays"), ({"n_rays": 2.5}, "n_rays"), ({"max_range": -1.0}, "max_range"),
    ({"arena_seed": 1.5}, "arena_seed"), ({"stall_ratio": 1.5}, "stall_ratio"),
    ({"range_noise_std": float("nan")}, "range_noise_std"), ({"render_mode": "ascii"},
                                                            "render_mode"),
])
@pytest.mark.filterwarnings("ignore:.*render_mode.*:UserWarning")
def test_bad_kwargs_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


def test_bad_actions_and_misuse_are_clear_errors():
    env = WanderEnv(arena_seed=0)
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(2, dtype=np.float32))
        env.reset(seed=0)
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(3, dtype=np.float32))
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(np.array([0.1, np.nan], dtype=np.float32))
        env.close()
        with pytest.raises(RuntimeError, match="closed"):
            env.step(np.zeros(2, dtype=np.float32))
    finally:
        env.close()


# -- controllers ------------------------------------------------------------------------------
def test_make_operator_gives_the_teacher_and_its_predict_api():
    env = gym.make(ENV_ID, arena_seed=1)
    try:
        op = make_operator(env, "wander", seed=0)
        assert isinstance(op, WanderTeacher)
        assert isinstance(make_operator(env), WanderTeacher)  # the env's own task
        obs, _ = env.reset(seed=0)
        a, state = op.predict(obs, deterministic=True)
        assert a.shape == (2,) and a.dtype == np.float32 and state is None
        assert np.all(np.abs(a) <= 1)
        batched = {k: v[None] for k, v in obs.items()}
        a2, _ = op.predict(batched, episode_start=np.array([True]))
        assert a2.shape == (1, 2)
        with pytest.raises(ValueError, match="Wander-v0"):
            WanderTeacher(gym.make("sfm_envs/PumaWrist-v0"))
    finally:
        env.close()


def test_teacher_backs_up_and_turns_after_a_stall_naive_does_not_back_up():
    env = WanderEnv(arena_seed=0)
    try:
        obs, _ = env.reset(seed=0)
        teacher = WanderTeacher(env, seed=0, delay_steps=2)
        one = np.ones(1, dtype=np.float32)
        stalled = {**obs, "stalled": one, "bump": one}
        actions = [teacher.predict(stalled)[0] for _ in range(40)]
        assert teacher.n_escapes >= 1
        assert any(a[0] < -0.2 and a[1] < -0.2 for a in actions)  # backs up
        assert any(a[0] * a[1] < 0 for a in actions)  # turns in place
        naive = make_naive_controller(env)
        rng = np.random.default_rng(0)
        for _ in range(200):
            o = {k: v.copy() for k, v in obs.items()}
            o["ranges"] = rng.uniform(0, 1, size=16).astype(np.float32)
            o["stalled"][:] = rng.integers(2)
            a, _ = naive.predict(o)
            assert 0.5 * (a[0] + a[1]) > 0  # its forward speed is never negative
        assert isinstance(naive, NaiveAvoider)
    finally:
        env.close()


def test_teacher_is_seeded_and_delayed():
    env = WanderEnv(arena_seed=0)
    try:
        obs, _ = env.reset(seed=0)
        runs = []
        for seed in (3, 3, 4):
            op = WanderTeacher(env, seed=seed, delay_steps=4)
            runs.append(np.array([op.predict(obs, deterministic=False)[0] for _ in range(20)]))
        np.testing.assert_array_equal(runs[0], runs[1])
        assert not np.array_equal(runs[0], runs[2])
        # the reaction delay: a bump shows in the action 4 steps later, not before
        op = WanderTeacher(env, seed=0, delay_steps=4, meander_std=0.0)
        bumped = {**obs, "bump": np.ones(1, dtype=np.float32)}
        seq = [op.predict(obs)[0] for _ in range(5)] + [op.predict(bumped)[0] for _ in range(6)]
        assert op.n_escapes == 1
        assert all(a.sum() > 0 for a in seq[:9])  # still cruising forward for 4 more steps
        assert seq[9].sum() < 0  # then backs up
    finally:
        env.close()


def add_thin_wall_between_rays(env: WanderEnv) -> tuple[np.ndarray, np.ndarray]:
    """A 5 cm thick wall pointing at the robot, its end 0.5 m ahead and 4 cm to the left of the
    centre line: between ray 0 (straight ahead) and ray 1 (22.5 degrees) all the way in, so the
    range ring never sees it. Returns the robot's start position and heading vector."""
    x, y, yaw = env.pose
    d = np.array([math.cos(yaw), math.sin(yaw)])
    n = np.array([-d[1], d[0]])
    start = np.array([x, y])
    centre = start + d * (0.5 + 0.5) + n * 0.04
    env.sim.add_box((0.5, 0.025, 0.15), (centre[0], centre[1], 0.15),
                    orientation=(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    return start, d


@pytest.mark.parametrize("name", ["naive", "teacher"])
def test_a_thin_wall_between_rays_jams_the_naive_controller_and_the_teacher_escapes(name):
    env = WanderEnv(arena_seed=0)
    try:
        env.reset(seed=0)
        move_to_open_spot(env)
        before = env._observe()["ranges"]
        start, d = add_thin_wall_between_rays(env)
        obs = env._observe()
        np.testing.assert_array_equal(obs["ranges"], before)  # invisible to the ring
        ctrl = make_operator(env, "wander", seed=0) if name == "teacher" \
            else make_naive_controller(env)
        rec = EpisodeRecorder(env.dt)
        for k in range(600):  # 30 s
            a, _ = ctrl.predict(obs, deterministic=False)
            obs, *_, info = env.step(a)
            rec.record(info)
            if k == 399:
                mid_obs, mid_info = obs, info  # 20 s in
        m = rec.metrics()
        assert info["collisions"] >= 1
        if name == "naive":
            # pushes on, stalled, until the body slips off the wall end after ~27 s (measured
            # 27.4 s in arenas 0-3)
            assert m.longest_stuck > 20.0 and m.stalled_fraction > 0.6
            assert mid_info["stalled"] and min(mid_obs["ranges"][[15, 0, 1]]) > 0.1  # no wall
            assert float(np.dot(mid_info["pose"][:2] - start, d)) < 0.5
        else:
            # backs up and turns on the bump (before the stall flag even rises), and leaves
            assert m.stalled_fraction < 0.05
            assert m.n_unescaped == 0 and m.longest_stuck < 8.0  # measured 4.4 s
            assert ctrl.n_escapes >= 1
            assert np.hypot(*(info["pose"][:2] - start)) > 0.5
    finally:
        env.close()


def test_vector_env_and_sb3_evaluate_policy_with_the_teacher():
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = gym.vector.SyncVectorEnv(
        [lambda k=k: gym.make(ENV_ID, arena_seed=k) for k in range(2)])
    try:
        obs, _ = vec.reset(seed=0)
        assert obs["ranges"].shape == (2, 16)
        for _ in range(5):
            obs, *_ = vec.step(vec.action_space.sample())
        assert len({e.unwrapped.sim.client._client for e in vec.envs}) == 2  # two worlds
    finally:
        vec.close()
    venv = DummyVecEnv([lambda: Monitor(gym.make(ENV_ID, arena_seed=2, max_episode_steps=200))])
    try:
        teacher = make_operator(venv.envs[0], "wander", seed=0)
        mean, std = evaluate_policy(teacher, venv, n_eval_episodes=1, deterministic=True)
        assert np.isfinite(mean) and mean > 0  # it reached new cells in 10 s
    finally:
        venv.close()


def test_nearest_wall_tells_an_end_on_contact_from_a_side_contact():
    arena = generate_arena(0)
    k = next(i for i, kind in enumerate(arena.wall_kinds) if kind == "corridor")
    w = arena.walls[k]
    c, s = math.cos(w.yaw), math.sin(w.yaw)
    side = (w.x - s * (w.hy + 0.2), w.y + c * (w.hy + 0.2))  # 0.2 m off its long face
    end = (w.x + c * (w.hx + 0.2), w.y + s * (w.hx + 0.2))  # 0.2 m beyond its end
    kind, dist, at_end = arena.nearest_wall(*side)
    assert kind == "corridor" and dist == pytest.approx(0.2) and not at_end
    kind, dist, at_end = arena.nearest_wall(*end)
    assert kind == "corridor" and dist == pytest.approx(0.2) and at_end


# -- metrics ----------------------------------------------------------------------------------
def test_metrics_on_a_synthetic_trajectory():
    dt = 0.05
    # 10 s driving along x at 0.4 m/s to x = 4, 6 s stalled there, 2 s backing to x = 3 at
    # 0.5 m/s, 10 s on (no position lies exactly on a threshold)
    xs = list(np.arange(1, 201) * 0.02)
    xs += [4.0] * 120
    xs += list(4.0 - np.arange(1, 41) * 0.025)
    xs += list(3.0 + np.arange(1, 201) * 0.025)
    xy = np.c_[xs, np.zeros(len(xs))]
    stalled = np.zeros(len(xs), dtype=bool)
    stalled[200 + 6:200 + 120] = True  # the flag rises 0.3 s after the contact
    m = episode_metrics(xy, stalled, dt, collisions=1, coverage=0.2)
    assert m.duration == pytest.approx(len(xs) * dt)
    assert m.collisions_per_minute == pytest.approx(1 / (m.duration / 60))
    assert m.stalled_fraction == pytest.approx(114 / len(xs))
    # the stillness window (3 s within 0.15 m of its first point) first holds from step 192
    # (x = 3.86, 0.14 m before the wall): that is the onset and the anchor
    assert m.n_jams == 1 and m.n_unescaped == 0
    assert len(m.escape_times) == 1
    # escape: the first unstalled step more than 0.5 m from x = 3.86, i.e. x < 3.36, is the
    # 26th step of backing (index 320 + 25 = 345): (345 - 192) steps
    assert m.escape_times[0] == pytest.approx((345 - 192) * dt)
    assert m.longest_stuck == pytest.approx(m.escape_times[0])
    assert m.stuck_fraction == pytest.approx((345 - 192) / len(xs))
    # an unescaped jam at the end counts in longest_stuck, with the time until the end
    m2 = episode_metrics(xy[:300], stalled[:300], dt, collisions=1, coverage=0.1)
    assert m2.n_unescaped == 1 and len(m2.escape_times) == 0
    assert m2.longest_stuck == pytest.approx((300 - 192) * dt)
    s = summarize([m, m2])
    assert s["episodes"] == 2 and s["unescaped"] == 1 and s["escapes"] == 1
    assert s["longest_stuck"] == pytest.approx(m.longest_stuck)
    with pytest.raises(ValueError, match="stalled"):
        episode_metrics(xy, stalled[:-1], dt, 0, 0.0)
    # the same jams as steps: onset 192, escaped at 345; cut at 300, open until the end
    assert jam_spans(xy, stalled, dt).tolist() == [[192, 345]]
    assert jam_spans(xy[:300], stalled[:300], dt).tolist() == [[192, 300]]
    assert jam_spans(xy[:100], stalled[:100], dt).shape == (0, 2)
    with pytest.raises(ValueError, match="dt"):
        jam_spans(xy, stalled, 0.0)
