"""The examples of docs/variants.md run, and its scenario file loads."""

import re
from pathlib import Path

import pytest

from mazone.envs import from_config

DOC = Path(__file__).resolve().parents[2] / "docs" / "variants.md"


def _blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", DOC.read_text(), flags=re.S)


@pytest.mark.slow
@pytest.mark.parametrize("code", _blocks("python"), ids=["carintersect", "carla", "highway_paper"])
def test_doc_examples_run(code):
    exec(compile(code, str(DOC), "exec"), {"__name__": "doc_example"})


def test_doc_scenario_file_loads(tmp_path):
    (text,) = _blocks("toml")
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    env = from_config(path)
    assert env.config.action_type == "maneuver" and env.config.routes == ("left", "u_turn")
    assert env.world.params.politeness == 0.3
    obs, _ = env.reset(seed=0)
    assert set(next(iter(obs.values()))) == {"observation", "action_mask"}
