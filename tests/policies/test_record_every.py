"""``mazone train --record-every N`` writes one Rerun recording every N iterations."""

from rerun.chunk import RrdReader

from mazone.policies.config import TrainConfig
from mazone.policies.runner import train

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


def test_record_every_writes_readable_recordings(tmp_path):
    lines = []
    train(TrainConfig(**TINY, iterations=2, record_every=1, record_steps=5), tmp_path, log=lines.append)
    recs = sorted((tmp_path / "recordings").glob("*.rrd"))
    assert [p.name for p in recs] == ["iter_1.rrd", "iter_2.rrd"]
    assert not list((tmp_path / "recordings").glob(".*"))  # no temporary policy files left
    paths = {chunk.entity_path for chunk in RrdReader(str(recs[-1])).store().stream()}
    assert "/world/vehicles/learned" in paths and "/world/road/centers" in paths
    assert any("recorded" in line for line in lines)
