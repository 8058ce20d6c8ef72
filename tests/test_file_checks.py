"""Strict reading of a run folder's files, and refused absurd counts.

* ``final.json`` (:func:`rt.deep.run_files.read_final`, read by ``rt deep report``, ``compare``,
  ``train``, ``load_run``): a boolean is not a number, an integer too large for a float is
  named with its value, and a NaN mean of a re-evaluation (``episodes`` >= 1) is refused;
  the record of a run trained with ``final_episodes=0`` (NaN means, no episodes) is a
  finished run without a final score, not an unfinished one;
* ``.pt`` files record the env id, mode and shapes they were written for, and
  :func:`rt.deep.load_run` / ``rt deep eval`` refuse a config that says otherwise (files
  without the record, as committed under ``studies/results``, still load);
* ``rt deep eval`` refuses absurd ``--episodes`` / ``--seed``; ``rt deep train`` absurd
  ``eval_episodes`` / ``final_episodes``;
* a ``config.json`` without one of its sections names the section and the file.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest
import torch

from rt.cli import console_main
from rt.cli import main as cli_main
from rt.config import MAX_EPISODES, MAX_SEED
from rt.deep import checkpoints, load_run, records, run_files, runs
from rt.deep.config import TrainConfig
from rt.deep.envs import PUDDLE_ABSORBING_ID, PUDDLE_ID, PUDDLE_TRAP_ID
from rt.deep.train import train
from tests.conftest import TINY
from tests.test_report import make_run

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


def _set_final(run_dir: Path, text: str) -> None:
    (run_dir / runs.FINAL).write_text(text)


def _final_text(best: object = -1.5, last: object = -2.0, episodes: int = 100) -> str:
    """final.json's text with ``best.mean`` / ``last.mean`` spelled as given (JSON text)."""
    def part(mean: object, extra: str = "") -> str:
        return (f'{{"mean": {mean}, "std": 1.0, "min": -3.0, "max": 0.0, '
                f'"episodes": {episodes}, "length": 100.0, "distance": null{extra}}}')

    best_extra = ', "step": 3000, "train_eval_mean": -1.0'
    return f'{{"best": {part(best, best_extra)}, "last": {part(last)}}}'


# ----------------------------------------------------------------------- 1. booleans, NaN
@pytest.mark.parametrize(("where", "text"), [
    ("best.mean", _final_text(best="true")),
    ("last.mean", _final_text(last="false")),
    ("best.std", _final_text().replace('"std": 1.0', '"std": true', 1)),
    ("best.episodes", _final_text().replace('"episodes": 100', '"episodes": true', 1)),
])
def test_a_boolean_in_final_json_is_not_a_number(tmp_path, where, text):
    """It read as 1.0 (``float(True)``), a score of 1 that no run made."""
    run_dir = make_run(tmp_path / "r", gamma=0.9, seed=0, best=1.0)
    _set_final(run_dir, text)
    spelled = "false" if "false" in text else "true"
    message = rf"final\.json: '{re.escape(where)}' is {spelled}, expected a"
    with pytest.raises(ValueError, match=message):
        records.collect([run_dir])
    with pytest.raises(ValueError, match=message):
        cli_main(["deep", "compare", "--runs", str(run_dir), "--out", str(tmp_path / "c.png")])


def test_a_nan_mean_of_a_re_evaluation_is_refused_naming_the_key(tmp_path):
    """A NaN mean over 100 episodes is a NaN return, not "no final score": it read as a run
    without a score (listed among the unfinished ones)."""
    run_dir = make_run(tmp_path / "r", gamma=0.9, seed=0, best=1.0)
    _set_final(run_dir, _final_text(best="NaN"))
    with pytest.raises(ValueError, match=r"final\.json: 'best\.mean' is NaN over 100 episodes"):
        records.collect([run_dir])
    _set_final(run_dir, _final_text(last="NaN"))
    with pytest.raises(ValueError, match=r"final\.json: 'last\.mean' is NaN over 100 episodes"):
        records.collect([run_dir])
    _set_final(run_dir, _final_text(best="Infinity"))
    with pytest.raises(ValueError, match=r"'best\.mean' is inf, expected a finite number"):
        records.collect([run_dir])


def test_final_episodes_zero_is_a_finished_run_without_a_score(tmp_path, capsys):
    """What ``final_episodes=0`` writes (NaN means, no episodes): finished, no final score;
    the report names it so, not "unfinished"."""
    root = tmp_path / "study"
    make_run(root / "a", gamma=0.9, seed=0, best=1.0)
    noscore = make_run(root / "b", gamma=0.9, seed=1, final_episodes=0)
    run_files.write_json(noscore / runs.FINAL, {"best": {"mean": math.nan},
                                           "last": {"mean": math.nan}})
    unfinished = make_run(root / "c", gamma=0.9, seed=2)
    by_name = {r.path.name: r for r in records.collect([root])}
    assert by_name["b"].status == "no final score" and by_name["b"].final is not None
    assert math.isnan(by_name["b"].final["best"]["mean"])
    assert by_name["c"].status == "unfinished" and by_name["c"].final is None
    assert cli_main(["deep", "report", str(root), "--out", str(tmp_path / "o"),
                     "--bootstrap", "100", "--curve-bootstrap", "100"]) == 0
    out = capsys.readouterr().out
    assert f"{unfinished.name} (unfinished)" in out
    assert f"{noscore.name} (no final score)" in out
    assert "unfinished run(s)" not in out


# ----------------------------------------------------------------------- 2. huge integers
def test_an_integer_too_large_for_a_float_is_named_with_its_value(tmp_path):
    """It gave an OverflowError traceback (``float(10**400)``)."""
    run_dir = make_run(tmp_path / "r", gamma=0.9, seed=0, best=1.0)
    _set_final(run_dir, _final_text(best=str(10**400)))
    with pytest.raises(ValueError, match=r"final\.json: 'best\.mean' is 1\.000000e\+400 \(an "
                                         r"integer of 401 digits\), too large for a float"):
        records.collect([run_dir])
    assert console_main(["deep", "report", str(run_dir), "--out", str(tmp_path / "o")]) == 2
    _set_final(run_dir, _final_text(last="9" * 5000))  # past Python's int parsing limit
    with pytest.raises(ValueError, match=r"final\.json is damaged"):
        records.collect([run_dir])


# ----------------------------------------------------------------------- 3. env of .pt files
def test_pt_files_record_env_and_shapes_and_a_changed_config_is_refused(tiny_run, tmp_path,
                                                                       capsys):
    for name in (runs.BEST, runs.LAST, runs.CHECKPOINT):
        assert checkpoints.load(tiny_run / name)["env"] == {
            "id": PUDDLE_ID, "mode": "finite", "obs_shape": [3], "action_shape": [2]}, name
    assert checkpoints.load(tiny_run / runs.CHECKPOINT)["best_state"]["env"]["id"] == PUDDLE_ID
    edited = tmp_path / "edited"
    shutil.copytree(tiny_run, edited)
    payload = json.loads((edited / runs.CONFIG).read_text())
    payload["config"]["env"] = PUDDLE_TRAP_ID  # same observation and action shapes
    (edited / runs.CONFIG).write_text(json.dumps(payload))
    for which, file in (("best", runs.BEST), ("last", runs.LAST)):
        with pytest.raises(runs.RunFolderError,
                           match=rf"{file} was written for env={PUDDLE_ID!r}.*"
                                 rf"config\.json says env={PUDDLE_TRAP_ID!r}"):
            load_run(edited, which)
    (edited / runs.LAST).unlink()  # "last" then reads checkpoint.pt: checked too
    with pytest.raises(runs.RunFolderError, match=rf"{runs.CHECKPOINT} was written for env="):
        load_run(edited, "last")
    assert console_main(["deep", "eval", "--run", str(edited), "--episodes", "1"]) == 2
    out, err = capsys.readouterr()
    assert PUDDLE_ID in err and PUDDLE_TRAP_ID in err and "episodes:" not in out
    payload["config"]["mode"] = "infinite"
    payload["config"]["env"] = PUDDLE_ID
    (edited / runs.CONFIG).write_text(json.dumps(payload))
    with pytest.raises(runs.RunFolderError, match=r"mode='finite'.*\(3,\).*mode='infinite'.*"
                                                  r"\(2,\)"):
        load_run(edited)


def test_pt_files_without_the_record_still_load(tiny_run, tmp_path):
    """Files written before the record: no check against the file, they load as before."""
    old = tmp_path / "old"
    shutil.copytree(tiny_run, old)
    for name in (runs.BEST, runs.LAST):
        state = checkpoints.load(old / name)
        del state["env"]
        checkpoints.save_atomic(state, old / name)
    payload = json.loads((old / runs.CONFIG).read_text())
    payload["config"]["env"] = PUDDLE_ABSORBING_ID
    (old / runs.CONFIG).write_text(json.dumps(payload))
    assert load_run(old).config.env == PUDDLE_ABSORBING_ID  # nothing to check against
    checkpoints.save_atomic({**checkpoints.load(old / runs.BEST), "env": "rt/ContinuousPuddle-v0"},
                     old / runs.BEST)
    with pytest.raises(runs.RunFolderError, match=r"best_actor\.pt: 'env' is "
                                                  r"'rt/ContinuousPuddle-v0', expected"):
        load_run(old)


def test_committed_study_runs_without_the_record_load():
    run_dir = ROOT / "studies/results/testbed/ContinuousPuddle-v0-rt-calibrated-g0.3-s0"
    if not (run_dir / runs.BEST).exists():
        pytest.skip(f"{run_dir} is not in this checkout")
    assert "env" not in checkpoints.load(run_dir / runs.BEST)
    for which in ("best", "last"):
        run = load_run(run_dir, which)
        assert run.config.env == PUDDLE_ID and run.final is not None


# ----------------------------------------------------------------------- 4. absurd counts
HUGE = 4611686018427387904  # 2**62


def test_eval_refuses_absurd_episodes_and_seeds_by_name(tiny_run, monkeypatch, capsys):
    """``--episodes 2**62`` built a list of 2**62 reset seeds (out of memory)."""
    from rt.deep import evaluate as train_mod

    real = train_mod.eval_seeds

    def guarded(seed, n, final=False):  # keeps the machine safe while the fault exists
        assert n <= MAX_EPISODES, f"eval_seeds asked for {n} seeds"
        return real(seed, n, final)

    monkeypatch.setattr(train_mod, "eval_seeds", guarded)
    for argv, message in (
            (["--episodes", str(HUGE)], f"episodes={HUGE}, expected <= {MAX_EPISODES}"),
            (["--episodes", str(MAX_EPISODES + 1)],
             f"episodes={MAX_EPISODES + 1}, expected <= {MAX_EPISODES}"),
            (["--episodes", "0"], "episodes=0, expected >= 1"),
            (["--seed", str(HUGE)], f"seed={HUGE}, expected <= {MAX_SEED}"),
            (["--seed", "-2"], "seed=-2, expected >= -1")):
        with pytest.raises(ValueError, match=message):
            cli_main(["deep", "eval", "--run", str(tiny_run), *argv])
        # refused before the run folder is read: a wrong folder is not what is reported
        with pytest.raises(ValueError, match=message):
            cli_main(["deep", "eval", "--run", str(tiny_run / "nowhere"), *argv])


@pytest.mark.parametrize("option", ["eval_episodes", "final_episodes"])
def test_train_refuses_absurd_episode_counts_by_name(option):
    with pytest.raises(ValueError, match=rf"{option}={HUGE}, expected <= {MAX_EPISODES}"):
        cli_main(["deep", "train", f"--{option.replace('_', '-')}", str(HUGE)])


# ----------------------------------------------------------------------- 5. config sections
@pytest.mark.parametrize("section", ["td3", "tweaker", "run"])
def test_a_config_without_a_section_names_it_and_the_file(tiny_run, tmp_path, capsys,
                                                          section):
    """Without ``td3`` it said "TrainConfig has no option 'run'" (read as the flat layout)."""
    run_dir = tmp_path / "r"
    shutil.copytree(tiny_run, run_dir)
    payload = json.loads((run_dir / runs.CONFIG).read_text())
    del payload["config"][section]
    (run_dir / runs.CONFIG).write_text(json.dumps(payload))
    message = (rf"{re.escape(str(run_dir / runs.CONFIG))}.*has no {section!r} section")
    with pytest.raises(ValueError, match=message):
        records.collect([run_dir])
    with pytest.raises(ValueError, match=message):
        load_run(run_dir)
    with pytest.raises(ValueError, match=message):
        train(TrainConfig.flat(**TINY, seed=1, run_dir=str(run_dir), resume=True))
    assert console_main(["deep", "eval", "--run", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert f"has no {section!r} section" in err and "no option" not in err


def test_a_config_section_that_is_not_an_object_is_named(tmp_path):
    run_dir = make_run(tmp_path / "r", gamma=0.9, seed=0, best=1.0)
    payload = json.loads((run_dir / runs.CONFIG).read_text())
    payload["config"]["td3"] = None
    (run_dir / runs.CONFIG).write_text(json.dumps(payload))
    with pytest.raises(ValueError, match=r"config\.json.*'td3' section is None, expected an "
                                         r"object"):
        records.collect([run_dir])
