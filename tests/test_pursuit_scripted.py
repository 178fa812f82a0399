"""The scripted Pursuit probe behind the amendment of 2026-12-18: pursuers that chase the
evader whenever they see it catch far more than random ones, from what they observe."""

import numpy as np
import pytest

from training.experiments import pursuit_scripted


def test_a_pursuer_that_chases_what_it_sees_catches_far_more_than_random():
    chase = pursuit_scripted.catches("visible-chase")
    random = pursuit_scripted.catches("random")
    assert chase.shape == random.shape == (pursuit_scripted.EPISODES,)
    assert chase.mean() > random.mean() + 1.0
    np.testing.assert_array_equal(chase, pursuit_scripted.catches("visible-chase"))


def test_an_unknown_policy_is_named():
    with pytest.raises(ValueError, match="unknown policy 'sprint'.*visible-chase"):
        pursuit_scripted.catches("sprint")
