import json
import types

import pytest
from viz_helpers import FakeParallelEnv, FakePolicy, read_rows

from mazone import cli
from mazone.policies import loader


@pytest.fixture
def fake_engine(monkeypatch, intersection_network):
    """Route ``mazone record`` to the fake env and policy (the CLI wiring is what is tested)."""
    made = {}

    def parallel_env(**kwargs):
        made["env_kwargs"] = kwargs
        return FakeParallelEnv(intersection_network, max_steps=50)

    def load_policy(spec, scenario):
        made["policy"] = (spec, scenario)
        policy = FakePolicy()
        if spec == "scripted":
            policy.is_scripted, policy.actor = True, None
        else:
            policy.checkpoint = {"train_config": {"env": {"traffic_density": 0.5}}}
        return policy

    module = types.ModuleType("mazone.envs.intersection_v0")
    module.parallel_env = parallel_env
    monkeypatch.setitem(__import__("sys").modules, "mazone.envs.intersection_v0", module)
    monkeypatch.setattr(loader, "load_policy", load_policy)
    return made


def test_record_writes_rrd_and_json(tmp_path, fake_engine, capsys):
    out = tmp_path / "sub" / "run.rrd"
    rc = cli.main(
        [
            "record",
            "--checkpoint",
            "ckpt.pt",
            "--steps",
            "20",
            "--out",
            str(out),
            "--attributions",
            "--json",
            "--num-learned",
            "2",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 20 and summary["events"] == {"collision": 1}
    assert summary["attributions"] > 0
    assert fake_engine["policy"] == ("ckpt.pt", "intersection")
    # the env is built with the policy's training env config
    assert fake_engine["env_kwargs"] == {"num_learned": 2, "traffic_density": 0.5}
    rows = read_rows(out)
    assert len(rows["/world/vehicles/learned"]) == 21
    assert len(rows["/attribution/features"]) == 21  # rows 0..20, the last one not executed


def test_record_scripted_without_attributions(tmp_path, fake_engine, capsys):
    out = tmp_path / "s.rrd"
    assert cli.main(["record", "--checkpoint", "scripted", "--steps", "5", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert fake_engine["env_kwargs"] == {}
    assert "/attribution/features" not in read_rows(out)
    rc = cli.main(["record", "--checkpoint", "scripted", "--steps", "5", "--out", str(out), "--attributions"])
    assert rc == 2
    assert "network policy" in capsys.readouterr().err
    out.unlink()
    cli.main(["record", "--checkpoint", "scripted", "--steps", "5", "--out", str(out), "--attributions"])
    assert not out.exists()  # a refused command writes nothing


def test_record_rejects_bad_steps(tmp_path, fake_engine, capsys):
    assert cli.main(["record", "--steps", "0", "--out", str(tmp_path / "x.rrd")]) == 2
    assert "--steps" in capsys.readouterr().err


def test_interrupted_record_keeps_the_old_file(tmp_path, fake_engine, capsys, monkeypatch):
    """Ctrl-C in a recording leaves an existing file as it was and says where the partial went."""
    from mazone.viz import rollout

    out = tmp_path / "s.rrd"
    assert cli.main(["record", "--checkpoint", "scripted", "--steps", "5", "--out", str(out)]) == 0
    before = out.read_bytes()
    real = rollout.RerunLogger.log_step

    def log_step(self, t, *args, **kwargs):
        if t == 3:
            raise KeyboardInterrupt
        return real(self, t, *args, **kwargs)

    monkeypatch.setattr(rollout.RerunLogger, "log_step", log_step)
    capsys.readouterr()
    assert cli.main(["record", "--checkpoint", "scripted", "--steps", "20", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "s.partial.rrd" in err
    assert out.read_bytes() == before
    assert len(read_rows(tmp_path / "s.partial.rrd")["/world/vehicles/learned"]) == 3
