"""Lighting and camera effects: benign variation that leaves noon runs as they were and is valid only in range."""

import numpy as np
import pytest

from core.cli import UsageError
from sim.sensors import sensor_effects
from testbed.runspec import RunSpec
from worlds.lighting import HELD_OUT, LIGHTINGS, NOON, lighting


def test_noon_is_the_historic_light_and_leaves_the_ground_as_drawn():
    assert NOON.render_kwargs() == {"lightDirection": [0.35, 0.25, 1.0], "lightAmbientCoeff": 0.55, "lightDiffuseCoeff": 0.55, "lightSpecularCoeff": 0.0}
    assert NOON.ground_gain() is None and HELD_OUT in LIGHTINGS and HELD_OUT != "noon"


def test_dusk_is_darker_and_warmer_than_noon_and_overcast_flatter():
    dusk = lighting("dusk").ground_gain()
    assert dusk.max() < 1.0 and dusk[0] > dusk[2]  # darker, red above blue
    assert np.ptp(lighting("overcast").ground_gain()) < 0.1
    with pytest.raises(ValueError, match="valid: noon"):
        lighting("midnight")


def test_each_lighting_renders_a_different_image():
    from sim.sensors import CameraRig
    from worlds.catalog import load_town
    from worlds.routes import load_route
    from worlds.scene import Scene

    route = load_route("town1/smoke")
    scene = Scene(load_town("town1"))
    x, y = route.waypoints[0]
    yaw = float(np.arctan2(*route.forward[0][::-1]))
    means = {}
    try:
        for name in LIGHTINGS:
            camera = RunSpec(width=64, height=48, lighting=name).sim_config().camera
            means[name] = CameraRig(scene, camera).render(float(x), float(y), yaw).astype(float).mean()
    finally:
        scene.close()
    assert len(set(means.values())) == len(LIGHTINGS)
    assert means["dusk"] < means["noon"] - 20


def test_sensor_effects_off_is_the_same_array_and_on_is_seeded():
    img = np.random.default_rng(0).integers(0, 256, (3, 8, 8, 3), dtype=np.uint8)
    assert sensor_effects(img, 1.0, 0.0, np.random.default_rng(0)) is img
    a, b = (sensor_effects(img, 1.3, 4.0, np.random.default_rng(7)) for _ in range(2))
    assert np.array_equal(a, b) and not np.array_equal(a, img)
    assert sensor_effects(np.full((1, 2, 2, 3), 200, np.uint8), 2.0, 0.0, None).max() == 255  # saturates, never wraps


@pytest.mark.parametrize(
    "field, value, mentions",
    [("lighting", "midnight", "unknown lighting"), ("exposure", 9.0, "--exposure"), ("camera_noise", -1.0, "--camera-noise")],
)
def test_bad_world_options_are_one_line_errors(field, value, mentions):
    with pytest.raises(UsageError, match=mentions):
        RunSpec(**{field: value}).check()
