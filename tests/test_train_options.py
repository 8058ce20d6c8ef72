"""``rt deep train`` options: --device (the CPU's numbers do not depend on it), which options a
resume compares."""

import pytest

torch = pytest.importorskip("torch")

pytestmark = pytest.mark.deep

FAST = dict(env="rt/ContinuousPuddle-v0", gamma=0.5, total_steps=600, start_steps=200,
            eval_every=300, eval_episodes=1, final_episodes=1, hidden=(16, 16), batch_size=32,
            tweak=True, tweak_hidden=(16, 16), tweak_segments=8, tweak_max_len=10,
            tweak_pairs=64, tweak_warmup=300, checkpoint_every=10_000, progress=False)


def test_device_cpu_and_auto_give_the_same_run_on_a_cpu_machine(tmp_path):
    from rt.deep import runs
    from rt.deep.config import TrainConfig
    from rt.deep.train import train

    if torch.cuda.is_available():
        pytest.skip("auto is cuda here")
    out = {}
    for device in ("auto", "cpu"):
        run_dir = train(TrainConfig.flat(**FAST, device=device, run_dir=str(tmp_path / device)))
        out[device] = (run_dir / runs.EVALS).read_text()
    assert out["auto"] == out["cpu"]


def test_a_bad_device_is_refused_naming_it():
    from rt.deep.config import TrainConfig

    with pytest.raises(ValueError, match="device='tpu'"):
        TrainConfig.flat(device="tpu")


def test_the_device_is_not_part_of_the_run_folder_name_nor_of_resume_checks():
    from rt.deep.config import RUN_ONLY, TrainConfig

    assert "device" in RUN_ONLY
    assert TrainConfig.flat(device="cpu").default_run_dir() == TrainConfig().default_run_dir()


def test_options_without_effect_are_not_compared_on_resume(tmp_path):
    """A run without r~ does not depend on the tweak_* options: a study that sets
    tweak_compile for every run accepts a finished TD3 run made without it; any option that
    does act still has to match."""
    from rt.deep import run_files
    from rt.deep.config import TrainConfig

    cfg = TrainConfig.flat(env="rt/ContinuousPuddle-v0", tweak=False, run_dir=str(tmp_path))
    tmp_path.mkdir(exist_ok=True)
    run_files.write_config(tmp_path, cfg)
    run_files.check_resumable(tmp_path, cfg.replace(tweak_compile=True, tweak_lr=1e-5))
    with pytest.raises(ValueError, match="lr"):
        run_files.check_resumable(tmp_path, cfg.replace(lr=1e-4))
    tweaking = cfg.replace(tweak=True)
    run_files.write_config(tmp_path, tweaking)
    with pytest.raises(ValueError, match="tweak_lr"):
        run_files.check_resumable(tmp_path, tweaking.replace(tweak_lr=1e-5))


def test_reward_from_which_last_uses_the_r_tilde_at_the_end_of_the_source_run(tmp_path,
                                                                              td3_rewards):
    from rt.deep.config import TrainConfig
    from rt.deep.load import load_run
    from rt.deep.train import train

    src_cfg = TrainConfig.flat(**FAST, run_dir=str(tmp_path / "src"))
    from rt.deep import checkpoints, runs

    source = train(src_cfg)
    # make the best checkpoint's r~ differ from the last one (here they may coincide)
    best_file = checkpoints.load(source / runs.BEST)
    best_file["tweaker"] = {k: 2 * v for k, v in best_file["tweaker"].items()}
    checkpoints.save_atomic(best_file, source / runs.BEST)
    last = load_run(source, "last").reward.tweaker
    best = load_run(source, "best").reward.tweaker
    seen = td3_rewards
    seen.clear()  # the source run's updates
    plain = {**FAST, "tweak": False, "total_steps": 300}
    train(TrainConfig.flat(**plain, seed=1, reward_from=str(source), reward_from_which="last",
                           run_dir=str(tmp_path / "fresh")))
    obs, reward = seen[0]
    with torch.no_grad():
        assert torch.equal(reward, last(obs))
        assert not torch.equal(last(obs), best(obs))  # so the option did choose
    with pytest.raises(ValueError, match="reward_from_which='first'"):
        TrainConfig.flat(reward_from_which="first")
