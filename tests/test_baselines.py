"""The standing controller: a return near 1000 on Hopper-v5 needs no hopping."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

pytestmark = pytest.mark.deep


def test_standing_still_scores_about_1000_on_hopper():
    from rt.deep.baselines import hopper_standing, rollout

    ro = rollout("Hopper-v5", hopper_standing, [0, 1, 2])
    assert np.all(ro.lengths == 1000)  # healthy to the time limit
    assert np.all(ro.returns > 990)  # the healthy reward is 1 a step
    assert np.all(np.abs(ro.distances) < 0.05)  # and it does not move


def test_doing_nothing_is_not_the_same():
    """The PD law matters: zero torque falls before the limit and scores far less."""
    from rt.deep.baselines import rollout

    ro = rollout("Hopper-v5", lambda obs: np.zeros(3, np.float32), [0, 1, 2])
    assert np.all(ro.lengths < 1000) and np.all(ro.returns < 500)


def test_standing_rejects_other_observations():
    from rt.deep.baselines import hopper_standing

    with pytest.raises(ValueError, match=r"shape \(17,\)"):
        hopper_standing(np.zeros(17))
