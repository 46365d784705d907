"""Training configs of a few samples on the real engine, shared by the policy tests."""

TINY = dict(
    num_worlds=4,
    num_learned=2,
    num_steps_per_env=8,
    num_mini_batches=2,
    num_learning_epochs=1,
    encoder_dim=8,
    hidden_dim=16,
    save_interval=1,
    env={"max_steps": 30},
)
"""A training run of a few samples on the real engine (``TrainConfig(**TINY, ...)``)."""
