"""``rt deep train --device``: the CPU's numbers do not depend on it."""

import pytest

torch = pytest.importorskip("torch")

pytestmark = pytest.mark.deep

FAST = dict(env="rt/ContinuousPuddle-v0", gamma=0.5, total_steps=600, start_steps=200,
            eval_every=300, eval_episodes=1, final_episodes=1, hidden=(16, 16), batch_size=32,
            tweak=True, tweak_hidden=(16, 16), tweak_segments=8, tweak_max_len=10,
            tweak_pairs=64, tweak_warmup=300, checkpoint_every=10_000, progress=False)


def test_device_cpu_and_auto_give_the_same_run_on_a_cpu_machine(tmp_path):
    from rt.deep import runs
    from rt.deep.train import TrainConfig, train

    if torch.cuda.is_available():
        pytest.skip("auto is cuda here")
    out = {}
    for device in ("auto", "cpu"):
        run_dir = train(TrainConfig.flat(**FAST, device=device, run_dir=str(tmp_path / device)))
        out[device] = (run_dir / runs.EVALS).read_text()
    assert out["auto"] == out["cpu"]


def test_a_bad_device_is_refused_naming_it():
    from rt.deep.train import TrainConfig

    with pytest.raises(ValueError, match="device='tpu'"):
        TrainConfig.flat(device="tpu")


def test_the_device_is_not_part_of_the_run_folder_name_nor_of_resume_checks():
    from rt.deep.train import RUN_ONLY, TrainConfig

    assert "device" in RUN_ONLY
    assert TrainConfig.flat(device="cpu").default_run_dir() == TrainConfig().default_run_dir()
