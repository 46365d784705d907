"""Shared-policy training and evaluation on rsl-rl, split as rsl-rl splits it.

- :mod:`mazone.policies.config`: :class:`~mazone.policies.config.TrainConfig`, the typed, validated
  training config, and the per-scenario defaults.
- :mod:`mazone.policies.runner`: the training loop around rsl-rl's ``OnPolicyRunner``, ``train()``.
- :mod:`mazone.policies.selfplay`: the opponent pool of frozen snapshots.
- :mod:`mazone.policies.imitation`: the DAgger warm start and the behaviour-cloning anchor.
- :mod:`mazone.policies.rsl_adapter`: ``mazone.vector_env`` as rsl-rl's ``VecEnv``.
- :mod:`mazone.policies.networks` and :mod:`mazone.policies.distributions`: the actor / critic
  models and the masked categorical head; :mod:`mazone.policies.optim`: their Adam.
- :mod:`mazone.policies.checkpoint`: checkpoint contents, atomic writes, ``weights_only`` reads.
- :mod:`mazone.policies.loader`: a checkpoint, ``"scripted"`` or ``"pretrained"`` as a policy.
- :mod:`mazone.policies.eval`: success / collision / off-road / timeout rates on fixed seeds.
- :mod:`mazone.policies.cli`: ``mazone train`` and ``mazone eval``.
"""
