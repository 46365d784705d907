"""VectorEnv.state_dict(): a restored env continues bit-identically."""

import io

import pytest
import torch

import mazone

torch.set_num_threads(1)


def _roll(env, actions):
    """Per step: the scripted expert's labels (DAgger / anchor: they read the neighbour lists),
    then the step's results."""
    out = []
    for a in actions:
        expert = env.scripted_actions().clone() if env.action_type != "maneuver" else torch.zeros(0)
        obs, rew, term, trunc, info = env.step(a)
        out.append((expert, obs.clone(), rew.clone(), term.clone(), trunc.clone(), info["event"].clone()))
    return out


@pytest.mark.slow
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
    saved_nb = env.world.nb
    later = acts(80)
    expected = _roll(env, later)
    buf.seek(0)
    other = mazone.vector_env(scenario, num_worlds=6, num_learned=3, seed=99, **config)
    other.reset()
    _roll(other, acts(7))  # neighbour lists and caches of its own, from other states
    other.load_state_dict(torch.load(buf, weights_only=True))
    # the restored neighbour lists gather what the saved ones did (no index derived before the load)
    x = torch.rand(env.world.state.s.shape, generator=g)
    assert torch.equal(other.world.nb.gather(x), saved_nb.gather(x))
    got = _roll(other, later)
    for step, (a, b) in enumerate(zip(expected, got, strict=True)):
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y), step


def test_state_loads_into_a_fresh_env_that_was_never_reset():
    env = mazone.vector_env("intersection", num_worlds=3, num_learned=2, seed=1)
    env.reset()
    g = torch.Generator().manual_seed(0)
    acts = [torch.rand(env.num_envs, 2, generator=g) * 2 - 1 for _ in range(30)]
    _roll(env, acts[:10])
    state = env.state_dict()
    expected = _roll(env, acts[10:])
    fresh = mazone.vector_env("intersection", num_worlds=3, num_learned=2, seed=7)
    fresh.load_state_dict(state)
    for a, b in zip(expected, _roll(fresh, acts[10:]), strict=True):
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y)


def test_state_of_another_config_is_refused():
    a = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    a.reset(seed=0)
    b = mazone.vector_env("highway", num_worlds=2, num_learned=2, action_type="meta")
    b.reset(seed=0)
    with pytest.raises(ValueError, match="another config"):
        b.load_state_dict(a.state_dict())


@pytest.mark.slow
@pytest.mark.parametrize(
    "other",
    [{"dt": 0.05}, {"max_steps": 7}, {"num_worlds": 3}, {"num_learned": 3}, {"lanes": 4}, {"action_type": "acc"}],
)
def test_state_of_the_same_shape_but_another_config_is_refused(other):
    """Before the config was recorded, these loaded silently (a world at dt 0.1 in an env that says
    0.05; num_envs changed under the caller)."""
    base = {"num_worlds": 2, "num_learned": 2}
    src = mazone.vector_env("highway", **base)
    src.reset(seed=0)
    dst = mazone.vector_env("highway", **{**base, **other})
    with pytest.raises(ValueError, match=f"another config: {next(iter(other))} = "):
        dst.load_state_dict(src.state_dict())
    with pytest.raises(ValueError, match="needs the dict of state_dict"):
        dst.load_state_dict(None)


def test_loading_a_state_leaves_the_tensors_step_returned():
    """The returned observations are views of the env's buffer: a load must not write into them."""
    env = mazone.vector_env("intersection", num_worlds=2, num_learned=2)
    env.reset(seed=0)
    state = env.state_dict()
    obs, _, _, _, info = env.step(torch.full((env.num_envs, 2), 0.3))
    obs_copy, critic_copy = obs.clone(), info["critic_obs"].clone()
    env.load_state_dict(state)
    assert torch.equal(obs, obs_copy) and torch.equal(info["critic_obs"], critic_copy)
    assert not torch.equal(env.observation(), obs_copy)  # the env itself is back at the reset state
