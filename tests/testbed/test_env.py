"""The Gymnasium environment: Gymnasium's own checker, vectorised copies, and scores equal to testbed.route's."""

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import testbed  # noqa: F401 - registers ad2testbed/TownDrive-v0
from agents.expert import Expert
from sim.contracts import Control
from sim.criteria import route_timeout
from sim.runner import AGENT_STREAM, run_route
from sim.vehicle import DT
from testbed.env import BEV_CELLS, ENV_ID, CameraAttack, bev_image, timeout_steps, to_observation
from testbed.runspec import RunSpec
from worlds.routes import load_route


def test_gymnasium_env_checker_passes_without_warnings():
    env = gym.make(ENV_ID, route="town1/smoke", traffic="none", width=64, height=48)  # each of its resets builds a world: a small one
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
        assert not [str(w.message) for w in caught]
    finally:
        env.close()


def drive(env, steps: int) -> list[dict]:
    """Observations of `steps` steps of a fixed, seeded throttle-and-steer sequence."""
    rng = np.random.default_rng(7)
    actions = np.stack([rng.uniform(-0.2, 0.2, steps), rng.uniform(0.3, 0.8, steps), np.zeros(steps)], axis=1).astype(np.float32)
    out = []
    for a in actions:
        obs, *_ = env.step(a)
        out.append(obs)
    return out


@pytest.mark.slow
def test_async_vector_env_matches_single_envs():
    seeds, steps = [1, 2], 100
    small = {"traffic": "light", "width": 64, "height": 48}
    make = lambda: gym.make(ENV_ID, route="town1/smoke", **small)  # noqa: E731
    vec = gym.vector.AsyncVectorEnv([make, make])
    try:
        first, _ = vec.reset(seed=seeds)
        rng = np.random.default_rng(7)
        actions = np.stack([rng.uniform(-0.2, 0.2, steps), rng.uniform(0.3, 0.8, steps), np.zeros(steps)], axis=1).astype(np.float32)
        stepped = [vec.step(np.stack([a, a]))[0] for a in actions]
    finally:
        vec.close()
    for i, seed in enumerate(seeds):
        env = gym.make(ENV_ID, route="town1/smoke", **small)
        try:
            obs, _ = env.reset(seed=seed)
            single = [obs] + drive(env, steps)
        finally:
            env.close()
        for k in single[0]:
            assert np.array_equal(first[k][i], single[0][k]), k
            assert all(np.array_equal(v[k][i], s[k]) for v, s in zip(stepped, single[1:])), k
    assert not np.array_equal(first["gnss"][0], first["gnss"][1])  # the two copies did run different seeds


def test_reset_reuses_the_world_bit_for_bit():
    """A reset with a seed gives the observations of a fresh env with that seed, whatever ran before."""
    a = gym.make(ENV_ID, route="town1/smoke")
    b = gym.make(ENV_ID, route="town1/smoke")
    try:
        a.reset(seed=5)
        drive(a, 20)
        x, _ = a.reset(seed=9)
        y, _ = b.reset(seed=9)
        assert all(np.array_equal(x[k], y[k]) for k in x)
        assert all(np.array_equal(p[k], q[k]) for p, q in zip(drive(a, 15), drive(b, 15)) for k in p)
    finally:
        a.close()
        b.close()


@pytest.mark.slow
def test_expert_episode_scores_as_testbed_route():
    seed, route = 3, load_route("town1/smoke")
    small = {"traffic": "light", "width": 64, "height": 48}  # the expert ignores the cameras: cheap frames
    env = gym.make(ENV_ID, route="town1/smoke", **small)
    expert = Expert()
    try:
        obs, info = env.reset(seed=seed)
        expert.reset(route, np.random.default_rng([seed, AGENT_STREAM]))
        u, total, done = env.unwrapped, 0.0, False
        while not done:
            assert to_observation(obs).command == u.obs.command
            c = expert.act(u.obs, u.sim.world_view())
            obs, reward, terminated, truncated, info = env.step([c.steer, c.throttle, c.brake])
            total += reward
            done = terminated or truncated
    finally:
        env.close()
    r = run_route(Expert(), route, seed=seed, config=RunSpec(route="town1/smoke", **small).sim_config(), progress=False).result
    assert info["status"] == r["status"] == "completed"
    assert info["is_success"]  # SB3's EvalCallback reads it at the episode's end
    assert round(info["route_completion"], 4) == r["route_completion"]
    assert round(info["infraction_penalty"], 6) == r["infraction_penalty"]
    assert round(info["driving_score"], 4) == r["driving_score"]
    assert info["frame"] == r["frames"]
    assert total == pytest.approx(route.length_m, abs=1.0)  # no infraction: the reward is the route's length


def test_camera_attack_wrapper_equals_the_attacked_env():
    """The wrapper attacks the cameras exactly as the env built with the attack does, and touches nothing else."""
    plain = CameraAttack(gym.make(ENV_ID, route="town1/smoke", traffic="none"), "snal", interval=2, epsilon=8)
    built = gym.make(ENV_ID, route="town1/smoke", traffic="none", attack="snal", interval=2, epsilon=8)
    try:
        x, _ = plain.reset(seed=4)
        y, info = built.reset(seed=4)
        assert info["attacked"]
        for p, q in zip([x] + drive(plain, 6), [y] + drive(built, 6)):
            assert all(np.array_equal(p[k], q[k]) for k in p)
    finally:
        plain.close()
        built.close()


def test_image_layouts_hold_the_same_observation():
    """side_by_side is the stacked cameras laid left to right; bev counts the same lidar points; both fit the space."""
    small = {"route": "town1/smoke", "traffic": "light", "width": 64, "height": 48}
    plain = gym.make(ENV_ID, **small)
    image = gym.make(ENV_ID, cameras="side_by_side", lidar="bev", **small)
    try:
        x, _ = plain.reset(seed=2)
        y, _ = image.reset(seed=2)
        assert y["cameras"].shape == (48, 192, 3) and image.observation_space.contains(y)
        assert np.array_equal(y["cameras"], np.concatenate(list(x["cameras"]), axis=1))
        assert np.array_equal(y["lidar"], bev_image(x["lidar"][: int(x["lidar_points"][0])], 50.0))
        assert y["lidar"][..., 0].sum() > 0 and y["lidar"][..., 1].sum() > 0  # something in the way, and road
        assert np.array_equal(to_observation({**x, "cameras": y["cameras"]}).cameras, x["cameras"])
    finally:
        plain.close()
        image.close()


def test_bev_image_puts_a_point_in_its_cell():
    points = np.array([[10.0, 0.0, 1.0], [10.0, 0.0, 1.2], [-20.0, 5.0, 0.0], [60.0, 0.0, 1.0]], np.float32)  # the last: out of range
    img = bev_image(points, 50.0)
    cell = 100.0 / BEV_CELLS
    assert img[int((50 - 10) / cell), int(50 / cell), 0] == 2  # two hits on something 10 m ahead
    assert img[int((50 + 20) / cell), int((50 - 5) / cell), 1] == 1  # road 20 m behind, 5 m to the left
    assert img.sum() == 3


def test_attack_wrapper_on_side_by_side_equals_the_attacked_env():
    kw = {"route": "town1/smoke", "traffic": "none", "width": 64, "height": 48, "cameras": "side_by_side"}
    plain = CameraAttack(gym.make(ENV_ID, **kw), "esia", interval=1)
    built = gym.make(ENV_ID, attack="esia", interval=1, **kw)
    try:
        x, _ = plain.reset(seed=4)
        y, info = built.reset(seed=4)
        assert info["attacked"] and np.array_equal(x["cameras"], y["cameras"])
    finally:
        plain.close()
        built.close()


def test_steer_accel_actions_drive_and_brake_symmetrically():
    env = gym.make(ENV_ID, route="town1/smoke", traffic="none", width=64, height=48, actions="steer_accel")
    try:
        assert env.action_space.shape == (2,) and env.action_space.low.tolist() == [-1, -1]
        u = env.unwrapped
        assert u.control([0.1, 0.5]) == Control(0.1, 0.5, 0.0)
        brake = u.control([0.0, -1.0])
        assert brake.throttle == 0.0 and brake.brake * u.config.vehicle.max_brake == pytest.approx(u.config.vehicle.max_accel)
    finally:
        env.close()


def test_unseeded_copies_in_a_vector_env_run_different_worlds():
    make = lambda: gym.make(ENV_ID, route="town1/smoke", traffic="none", width=64, height=48)  # noqa: E731
    vec = gym.vector.SyncVectorEnv([make, make])
    try:
        obs, _ = vec.reset()
        assert not np.array_equal(obs["gnss"][0], obs["gnss"][1])
    finally:
        vec.close()


def test_max_episode_steps_is_the_route_timeout():
    """The spec's limit is the first frame past the Leaderboard's time budget, where the env truncates by itself."""
    env = gym.make(ENV_ID, route="town1/smoke", traffic="none", width=64, height=48)
    try:
        route = env.unwrapped.route
        steps = env.spec.max_episode_steps
        assert steps == timeout_steps(route) and steps * DT > route_timeout(route) >= (steps - 1) * DT
        assert env.unwrapped.max_steps == steps
    finally:
        env.close()


def test_stable_baselines3_checker_passes_on_the_image_layout():
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker", reason="Stable-Baselines3 is the optional rl extra")
    env = gym.make(ENV_ID, route="town1/smoke", traffic="none", width=64, height=48, cameras="side_by_side", lidar="bev", actions="steer_accel")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sb3.check_env(env)
        assert not [str(w.message) for w in caught]
    finally:
        env.close()


@pytest.fixture(scope="module")
def small_env():
    """An env that is never reset (so none of its checks can be hidden by a world): actions and resets are checked first."""
    from testbed.env import TownDrive

    return TownDrive(route="town1/smoke", traffic="none", width=64, height=48)


@pytest.mark.parametrize(
    "action, mentions",
    [
        (np.zeros(2), "got shape (2,)"),
        (np.zeros(5), "got shape (5,)"),  # its extra values were once dropped without a word
        (np.zeros((1, 3)), "got shape (1, 3)"),
        ([0.0, 0.5, float("nan")], "got [0.0, 0.5, nan]"),
        ([0.0, float("inf"), 0.0], "got [0.0, inf, 0.0]"),
        ("abc", "got str 'abc'"),
        ({"steer": 0.0}, "got dict"),
    ],
)
def test_an_action_off_the_action_space_is_a_value_error_naming_its_shape(small_env, action, mentions):
    with pytest.raises(ValueError, match=r"expected an action of shape \(3,\) \(steer, throttle, brake\) of finite numbers") as e:
        small_env.step(action)
    assert mentions in str(e.value)


def test_a_steer_accel_action_must_have_two_values():
    from testbed.env import TownDrive

    env = TownDrive(route="town1/smoke", traffic="none", width=64, height=48, actions="steer_accel")
    with pytest.raises(ValueError, match=r"shape \(2,\) \(steer, accel\).*got shape \(3,\)"):
        env.step(np.zeros(3))
    with pytest.raises(RuntimeError, match="call reset"):  # a valid action on an env never reset
        env.step(np.zeros(2, np.float32))


def env_state(env) -> tuple:
    """What a reset may change before it builds a world: the route, its spec and time limit, the seeds."""
    rng = env._np_random
    return (env.route.name, env.spec_run, env.max_steps, env.next_seed, env.sim, None if rng is None else rng.bit_generator.state)


@pytest.mark.parametrize(
    "kwargs, mentions",
    [
        ({"options": {"route": 123}}, "options['route'] must be a route name"),
        ({"options": {"route": "town1/nope"}}, "unknown route 'town1/nope'"),
        ({"options": {"route": "town2/route0"}}, "is in another town"),
        ({"options": {"route": "town1/route1,town1/route2"}}, "must name one route"),
        ({"options": {"route": "town1/route1", "lighting": "dusk"}}, "unknown keys lighting; valid: route"),
        ({"options": ["town1/route1"]}, "options must be None or a dict, got list"),
        ({"seed": -1, "options": {"route": "town1/route1"}}, "seed must be None or a non-negative int, got -1"),
        ({"seed": 2.5}, "seed must be None or a non-negative int, got 2.5"),
    ],
)
def test_a_refused_reset_changes_nothing(small_env, kwargs, mentions):
    """Every seed and option is checked before the env changes: a refused reset leaves no half-switched route."""
    before = env_state(small_env)
    with pytest.raises(ValueError, match=re.escape(mentions)):
        small_env.reset(**kwargs)
    assert env_state(small_env) == before
