"""The state (:class:`mazone.core.state.VehicleState`): shapes checked, snapshot and restore by field."""

import pytest
import torch

from mazone.core.state import VehicleState


def test_snapshot_restores_every_field_in_place():
    st = VehicleState.empty(2, 3, 1, torch.device("cpu"))
    saved = st.snapshot()
    x = st.x
    st.x.fill_(7.0)
    st.vid.fill_(5)
    st.restore(saved)
    assert st.x is x and float(st.x.abs().sum()) == 0.0 and bool((st.vid == -1).all())
    with pytest.raises(ValueError, match="no field 'x'"):
        st.restore({k: v for k, v in saved.items() if k != "x"})


def test_validate_names_a_bad_field():
    st = VehicleState.empty(2, 3, 1, torch.device("cpu"))
    st.validate()
    st.alive[0, 0] = True
    st.speed[0, 0] = float("nan")
    with pytest.raises(ValueError, match="speed"):
        st.validate()
    st.speed = torch.zeros(2, 4)
    with pytest.raises(ValueError, match="shape"):
        st.validate()
