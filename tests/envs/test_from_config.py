"""``mazone.envs.from_config``: TOML scenario files build the env, and their errors name file, key and values."""

import pytest
from pettingzoo.test import parallel_api_test

import mazone
from mazone.envs import from_config

SCENARIO = """
scenario = "roundabout"

[agents]
num_learned = 2
routes = ["left", "u_turn"]

[traffic]
num_scripted = 10
traffic_density = 0.08
behavior_randomization = 0.2

[traffic.params]
politeness = 0.3
comfort_acc_max = 2.5

[variant]
action_type = "discrete36"
observation = "carintersect"
carintersect_features = ["hull_position", "hull_angle", "car_speed", "checkpoint_sensor", "finish_sensor"]
reward = "carla_exp5"
"""


def test_from_config_builds_everything(tmp_path):
    path = tmp_path / "round.toml"
    path.write_text(SCENARIO)
    env = from_config(path, max_steps=40)
    assert env.config.scenario == "roundabout" and env.config.routes == ("left", "u_turn")
    assert env.world.params.politeness == 0.3 and env.world.params.comfort_acc_max == 2.5
    assert env.action_space("learned_0").n == 36
    assert len(env.feature_names) == 2 + 3 + 2 + 2 + 1
    parallel_api_test(env, num_cycles=45)
    venv = mazone.vector_env(str(path), num_worlds=2)
    assert venv.action_type == "discrete36" and venv.num_learned == 2


@pytest.mark.parametrize(
    "text,parts",
    [
        ('scenario = "roundabout"\n[traffic]\nnum_scripted = -1\n', ["round.toml", "'num_scripted'", "[0, 256]"]),
        ('scenario = "roundabout"\n[variant]\naction_type = "steer"\n', ["round.toml", "'action_type'", "'maneuver'"]),
        ('scenario = "roundabout"\n[agents]\nroutes = ["left", "back"]\n', ["round.toml", "'routes'", "'u_turn'"]),
        ('scenario = "roundabout"\n[traffic.params]\nkindness = 1.0\n', ["round.toml", "traffic_params", "politeness"]),
        ('scenario = "roundabout"\nlanes = 3\n', ["round.toml", "'lanes'", "valid keys"]),
        ('scenario = "mars"\n', ["round.toml", "'scenario'", "'merge'"]),
        ('scenario = "merge"\nreward = {speed = 1.0}\n', ["round.toml", "'speed'", "speed_ex_cube"]),
    ],
)
def test_scenario_file_errors_name_file_key_and_values(tmp_path, text, parts):
    path = tmp_path / "round.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        from_config(path)
    for part in parts:
        assert part in str(err.value)
