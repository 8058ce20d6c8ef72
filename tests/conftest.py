"""Shared pytest / hypothesis settings (deterministic, CI-sized property tests) and the one
tiny training run of the deep tests (:data:`TINY`, the fixture ``tiny_run``)."""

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


#: The tiny continuous-puddle run the deep tests share (16-unit networks, learning from step
#: 150, r~ from step 300, an evaluation every 200 of its 600 steps): tests that need another
#: size change it with ``{**TINY, ...}``.
TINY = dict(env="rt/ContinuousPuddle-v0", gamma=0.9, total_steps=600, start_steps=150,
            hidden=(16, 16), batch_size=32, eval_every=200, eval_episodes=2,
            final_episodes=2, tweak=True, tweak_every=4, tweak_segments=8, tweak_max_len=10,
            tweak_pairs=64, tweak_hidden=(16,), tweak_warmup=300, checkpoint_every=300,
            progress=False)
#: :data:`TINY` less what a sweep sets itself (env, gamma, steps, method) and ``progress``.
TINY_UNSWEPT = {k: v for k, v in TINY.items()
                if k not in ("env", "gamma", "total_steps", "tweak", "progress")}


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished :data:`TINY` run with tweaking, seed 1 (config, evals, best and last
    actor, checkpoint): trained once per test session; copy it before changing it."""
    from rt.deep.config import TrainConfig
    from rt.deep.train import train

    base = tmp_path_factory.mktemp("tiny")
    return train(TrainConfig.flat(**TINY, seed=1, run_dir=str(base / "run")))
