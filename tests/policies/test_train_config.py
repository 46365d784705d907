import argparse
import os

import pytest

from mazone.policies import cli
from mazone.policies.cli import config_from_args, explicit_flags
from mazone.policies.config import TrainConfig, config_to_toml, default_config


def _parse(*argv):
    parser = argparse.ArgumentParser()
    cli.add_train_arguments(parser)
    return parser.parse_args(["--out", "x", *argv])


def test_precedence_defaults_toml_flags(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("learning_rate = 0.01\nnum_worlds = 64\n[env]\ntraffic_density = 0.5\n")
    cfg = config_from_args(_parse("--config", str(path), "--num-worlds", "32", "--env", "dt=0.05"))
    assert cfg.learning_rate == 0.01 and cfg.num_worlds == 32
    assert cfg.env == {**default_config("intersection").env, "traffic_density": 0.5, "dt": 0.05}
    assert cfg.gamma == default_config("intersection").gamma
    args = _parse("--num-worlds", "8", "--obs-normalization")
    assert sorted(explicit_flags(args)) == ["num_worlds", "obs_normalization"]
    assert config_from_args(args).obs_normalization is True


def test_the_intersection_default_compiles_its_training_engine():
    """The intersection default compiles the training worlds (``--no-compile`` turns it off);
    the highway default and a plain ``TrainConfig`` do not."""
    assert default_config("intersection").compile and "compile" not in default_config("intersection").env
    assert not default_config("highway").compile and not TrainConfig().compile
    assert config_from_args(_parse()).compile is True
    assert config_from_args(_parse("--no-compile")).compile is False
    assert config_from_args(_parse("--scenario", "highway", "--compile")).compile is True


def test_the_toml_files_scenario_is_used_without_a_scenario_flag(tmp_path):
    path = tmp_path / "hw.toml"
    path.write_text('scenario = "highway"\nnum_worlds = 8\n')
    assert config_from_args(_parse("--config", str(path))).scenario == "highway"
    with pytest.raises(ValueError, match="sets scenario = 'highway' but --scenario is 'intersection'"):
        config_from_args(_parse("--config", str(path), "--scenario", "intersection"))
    assert config_from_args(_parse()).scenario == "intersection"


def test_toml_round_trip(tmp_path):
    base = default_config("intersection")
    cfg = base.replace(num_worlds=16, env={**base.env, "action_type": "meta", "traffic_density": 0.4})
    path = tmp_path / "c.toml"
    path.write_text(config_to_toml(cfg))
    assert config_from_args(_parse("--config", str(path))) == cfg
    assert cfg.action_type == "meta"


def test_bad_values_name_the_key(tmp_path):
    with pytest.raises(ValueError, match="'num_worlds' = 0 is out of range"):
        TrainConfig(num_worlds=0)
    with pytest.raises(ValueError, match="'schedule'.*choose one of"):
        TrainConfig(schedule="cosine")
    with pytest.raises(ValueError, match="'activation'.*choose one of"):  # rsl-rl's error named no key
        TrainConfig(activation="bogus")
    with pytest.raises(ValueError, match=r"unknown training config key\(s\) \['learning_rat'\]"):
        TrainConfig.from_dict({"learning_rat": 1e-3}, source="f.toml")
    with pytest.raises(ValueError, match=r"scenario config keys: put them in the file's \[env\] table"):
        TrainConfig.from_dict({"traffic_density": 0.2}, source="f.toml")
    with pytest.raises(ValueError, match=r"\['lanes'\] are scenario config keys"):  # a highway-only key
        TrainConfig.from_dict({"lanes": 3}, source="f.toml")
    with pytest.raises(ValueError, match="opponent_fraction"):
        TrainConfig(opponents="pool", num_worlds=1, num_learned=1, opponent_fraction=0.1)
    with pytest.raises(ValueError, match="num_learned"):
        TrainConfig(env={"num_learned": 2})
    path = tmp_path / "bad.toml"
    path.write_text("num_worlds = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        config_from_args(_parse("--config", str(path)))
    with pytest.raises(ValueError, match="does not exist"):
        config_from_args(_parse("--config", str(tmp_path / "none.toml")))
    # a folder or a FIFO (whose read would block forever) is refused before it is opened
    with pytest.raises(ValueError, match="is not a regular file"):
        config_from_args(_parse("--config", str(tmp_path)))
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="is not a regular file"):
        config_from_args(_parse("--config", str(fifo)))
    with pytest.raises(ValueError, match="KEY=VALUE"):
        config_from_args(_parse("--env", "traffic_density"))
    with pytest.raises(ValueError, match="scenario"):
        default_config("nowhere")
    assert default_config("roundabout").scenario == "roundabout"  # every registered scenario trains


def test_training_toml_leaves_out_none_values(tmp_path):
    """``render_mode = None`` in the env table (TOML has no null) is left out of config.toml and
    reads back as the same config."""
    from mazone.policies.config import default_config, load_toml

    cfg = default_config("intersection")
    cfg = cfg.replace(env={**cfg.env, "render_mode": None})
    path = tmp_path / "c.toml"
    path.write_text(config_to_toml(cfg))
    back = TrainConfig.from_dict(load_toml(path))
    assert "render_mode" not in back.env and {k: v for k, v in cfg.env.items() if v is not None} == back.env


@pytest.mark.parametrize("has_checkpoint", [False, True])
def test_interrupted_train_says_whether_it_can_resume(tmp_path, monkeypatch, capsys, has_checkpoint):
    """Ctrl-C before the first checkpoint (in the first iteration) must not suggest
    --resume, which would fail."""
    import argparse

    import mazone.policies.runner as train_mod

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "train", interrupted)
    if has_checkpoint:
        (tmp_path / train_mod.LAST).write_bytes(b"x")
    parser = argparse.ArgumentParser()
    cli.add_train_arguments(parser)
    assert cli.train_main(parser.parse_args(["--out", str(tmp_path)])) == 130
    err = capsys.readouterr().err
    assert ("--resume" in err) == has_checkpoint and "interrupted" in err


def test_cli_errors_are_one_line_not_a_traceback(tmp_path, capsys):
    """OS-level failures (a run folder that is a file...) end in one 'error:' line, exit code 2."""
    from mazone import cli

    (tmp_path / "file").write_text("x")
    assert cli.main(["train", "--out", str(tmp_path / "file"), "--iterations", "1"]) == 2
    assert "run folder" in capsys.readouterr().err
    assert cli.main(["eval", "--checkpoint", "scripted", "--threads", "0"]) == 2
    assert "--threads must be >= 1" in capsys.readouterr().err
    os.mkfifo(tmp_path / "fifo.pt")
    assert cli.main(["eval", "--checkpoint", str(tmp_path / "fifo.pt")]) == 2
    assert "not a file" in capsys.readouterr().err


@pytest.mark.parametrize("backend", ["pettingzoo", "vector"])
@pytest.mark.parametrize("key", ["num_learned", "num_worlds", "seed"])
def test_eval_env_override_of_an_engine_argument_is_refused(key, backend, capsys):
    """``--env num_learned=3`` (an argument eval sets itself) is one error line naming the key,
    not a TypeError traceback from the constructor's duplicate keyword."""
    from mazone import cli

    argv = ["eval", "--checkpoint", "scripted", "--episodes", "1", "--backend", backend, "--env", f"{key}=3"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"'{key}' is not a scenario config key" in err and "Traceback" not in err


def test_eval_api_refuses_an_engine_argument_in_env_config():
    from mazone.policies.eval import evaluate, evaluate_vector
    from mazone.policies.loader import load_policy

    policy = load_policy("scripted", "intersection")
    for run in (evaluate, evaluate_vector):
        with pytest.raises(ValueError, match="'num_learned' is not a scenario config key"):
            run(policy, "intersection", episodes=1, env_config={"num_learned": 2})


@pytest.mark.parametrize("key", ["seed", "num_worlds", "final_observation", "device", "scenario"])
def test_train_config_refuses_env_constructor_arguments_in_env(key):
    """[env] holds scenario config keys only: an env constructor argument there would make the
    run's own validation (and eval of its checkpoints) refuse the config later."""
    from mazone.policies.config import TrainConfig

    with pytest.raises(ValueError, match=key):
        TrainConfig(env={key: 3})


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mlp_hidden_dims": ("a",)},
        {"mlp_hidden_dims": (1.5,)},
        {"mlp_hidden_dims": (True, 2)},
        {"opponent_checkpoints": (1,)},
    ],
)
def test_list_keys_check_their_elements(kwargs):
    """Found by an audit: a width "a" failed with int()'s text, 1.5 after about 50 s of training
    inside torch, True counted as 1; a number as an opponent checkpoint was accepted."""
    (key,) = kwargs
    with pytest.raises(ValueError, match=f"config key '{key}' must be a list of"):
        TrainConfig(**kwargs)
