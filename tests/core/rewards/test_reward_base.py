"""The five base reward terms (:mod:`mazone.core.rewards.base`) against their closed forms, and
the presets' weighted sum (:mod:`mazone.core.rewards.presets`)."""

import pytest
import torch

from mazone.core.outcome import learned_outcome
from mazone.core.rewards.base import COMFORT_ACCEL, COMFORT_JERK, base_terms
from mazone.core.rewards.presets import BASE_TERMS, PRESETS, TERMS, combine, resolve_weights
from mazone.core.state import VehicleState


def test_base_terms_closed_form():
    st = VehicleState.empty(1, 3, 2, torch.device("cpu"))
    st.alive[0, :2] = True
    st.start_s[0, :2] = torch.tensor([10.0, 0.0])
    st.goal_s[0, :2] = torch.tensor([110.0, 0.5])  # slot 1: a trip shorter than MIN_TRIP
    st.s[0, :2] = torch.tensor([30.0, 0.6])
    st.accel[0, :2] = torch.tensor([2.0, -1.0])
    st.prev_accel[0, :2] = torch.tensor([1.0, -1.0])
    s_before = torch.tensor([[25.0, 0.4]])
    out = learned_outcome(st, 2, torch.zeros(1, 3, dtype=torch.bool), off_road_lateral=4.0, max_steps=100)
    terms = base_terms(st, 2, s_before, out, dt=0.1)
    assert tuple(terms) == BASE_TERMS
    assert terms["progress"][0].tolist() == pytest.approx([5.0 / 100.0, 0.2 / 1.0])
    jerk = (2.0 - 1.0) / 0.1
    assert float(terms["comfort"][0, 0]) == pytest.approx((2.0 / COMFORT_ACCEL) ** 2 + (jerk / COMFORT_JERK) ** 2)
    assert float(terms["comfort"][0, 1]) == pytest.approx((1.0 / COMFORT_ACCEL) ** 2)
    assert terms["arrived"][0].tolist() == [0.0, 1.0]
    assert terms["collision"].sum() == 0 and terms["off_road"].sum() == 0


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_presets_weigh_every_term(preset):
    weights = resolve_weights(preset)
    assert set(weights) == set(TERMS)
    terms = {k: torch.full((2, 3), float(i + 1)) for i, k in enumerate(TERMS)}
    want = sum(PRESETS[preset].get(k, 0.0) * float(i + 1) for i, k in enumerate(TERMS))
    assert torch.allclose(combine(terms, weights), torch.full((2, 3), want))


def test_a_weights_dict_weighs_the_missing_terms_zero():
    assert resolve_weights({"progress": 2})["collision"] == 0.0
    with pytest.raises(ValueError, match="unknown term"):
        resolve_weights({"speeding": 1.0})
