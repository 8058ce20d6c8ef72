"""Shared pytest / hypothesis settings: deterministic, CI-sized property tests."""

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def td3_rewards(monkeypatch):
    """``[(batch.obs, reward)]`` of every :meth:`rt.deep.td3.TD3Agent.update` of the test: the
    observations and the reward the critic was given (None: the batch's r), the update
    itself unchanged."""
    from rt.deep.td3 import TD3Agent

    seen: list[tuple] = []
    real = TD3Agent.update

    def update(self, batch, gamma, reward=None, **kw):
        seen.append((batch.obs.clone(), reward))
        return real(self, batch, gamma, reward, **kw)

    monkeypatch.setattr(TD3Agent, "update", update)
    return seen
