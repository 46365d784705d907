"""VectorEnv.state_dict(): a restored env continues bit-identically."""

import io

import pytest
import torch

import mazone

torch.set_num_threads(1)


def _roll(env, actions):
    out = []
    for a in actions:
        obs, rew, term, trunc, info = env.step(a)
        out.append((obs.clone(), rew.clone(), term.clone(), trunc.clone(), info["event"].clone()))
    return out


@pytest.mark.parametrize(
    ("scenario", "config"),
    [("intersection", {}), ("highway", {"action_type": "meta"}), ("highway", {"action_type": "maneuver"})],
)
def test_restored_env_continues_bit_identically(scenario, config):
    env = mazone.vector_env(scenario, num_worlds=6, num_learned=3, seed=4, **config)
    env.reset()
    g = torch.Generator().manual_seed(0)

    def acts(n):
        if env.num_actions:
            return [torch.randint(env.num_actions, (env.num_envs,), generator=g) for _ in range(n)]
        return [torch.rand(env.num_envs, env.action_dim, generator=g) * 2 - 1 for _ in range(n)]

    _roll(env, acts(40))
    buf = io.BytesIO()
    torch.save(env.state_dict(), buf)
    later = acts(80)
    expected = _roll(env, later)
    buf.seek(0)
    other = mazone.vector_env(scenario, num_worlds=6, num_learned=3, seed=99, **config)
    other.reset()
    other.load_state_dict(torch.load(buf, weights_only=True))
    got = _roll(other, later)
    for step, (a, b) in enumerate(zip(expected, got, strict=True)):
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y), step


def test_state_of_another_config_is_refused():
    a = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    a.reset(seed=0)
    b = mazone.vector_env("highway", num_worlds=2, num_learned=2, action_type="meta")
    b.reset(seed=0)
    with pytest.raises(ValueError, match="another config"):
        b.load_state_dict(a.state_dict())
