"""Studies without training: grid and seed parsing, TOML study files, run names, the plan,
``study.json``, ``--dry-run`` and the errors of bad input (before anything is written)."""

import json
import re
import time
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt.cli import main as cli_main
from rt.deep import engines, planning, run_files, runs, study
from rt.deep.commands import sweep
from rt.deep.envs import PUDDLE_ID

STUDIES = Path(__file__).resolve().parents[1] / "studies"
BASE = f"--env {PUDDLE_ID} --total-steps 600"


def config(out, **kw):
    base = dict(grid=("gamma=0.9", "method=td3,rt"), seeds=("3",), out=str(out),
                train_args=BASE)
    return sweep.Config(**{**base, **kw})


# ----------------------------------------------------------------------------- parsing
def test_grid_values_are_typed_as_rt_deep_train_types_them():
    axes = study.parse_grid(["gamma=0.95,0.97", "tweak=true,false", "hidden=64 64,32x32",
                             "batch-size=64,128", f"env={PUDDLE_ID}", "method=td3,rt",
                             "tweak_lr=1e-5,3e-4"])
    assert axes == {"gamma": (0.95, 0.97), "tweak": (True, False),
                    "hidden": ((64, 64), (32, 32)), "batch_size": (64, 128),
                    "env": (PUDDLE_ID,), "method": ("td3", "rt"), "tweak_lr": (1e-5, 3e-4)}
    assert list(axes) == ["gamma", "tweak", "hidden", "batch_size", "env", "method",
                          "tweak_lr"]


@pytest.mark.parametrize("spec, match", [
    ("gama=0.9", "grid axis 'gama' is not an option.*did you mean gamma"),
    ("gamma=", "grid axis 'gamma' has no values"),
    ("gamma", "expected AXIS=VALUE"),
    ("tweak=maybe", "grid tweak='maybe': expected true or false"),
    ("batch_size=many", "grid batch_size='many': expected an integer"),
    ("gamma=high", "grid gamma='high': expected a number"),
    ("mode=sometimes", "grid mode='sometimes': expected one of finite, infinite"),
    ("gamma=0.9,0.9", "holds 0.9 twice"),
    ("method=td3,nope", "preset='nope' is not a method preset"),
    ("run_dir=x", "the sweep sets it for every run"),
    ("progress=true", "the sweep sets it for every run"),
])
def test_bad_grid_is_named(spec, match):
    with pytest.raises(ValueError, match=match):
        study.parse_grid([spec])


def test_an_axis_given_twice_is_an_error():
    with pytest.raises(ValueError, match="'gamma' is given twice"):
        study.parse_grid(["gamma=0.9", "gamma=0.99"])


@pytest.mark.parametrize("spec, seeds", [
    ("0-4", (0, 1, 2, 3, 4)), ("0,1,2", (0, 1, 2)), ("0-2,7", (0, 1, 2, 7)),
    (["0", "5"], (0, 5)), ([3, 1], (3, 1)), (["0-1", "4"], (0, 1, 4)), (7, (7,)),
])
def test_seeds_take_ranges_and_lists(spec, seeds):
    assert study.parse_seeds(spec) == seeds


@pytest.mark.parametrize("spec, match", [
    ("", "empty"), ("a", "neither a seed"), ("-1", "neither a seed"), ("3-1", "reversed"),
    ("1,1", "seed 1 twice"), ("0-2,2", "seed 2 twice"), ([True], "not a seed"),
])
def test_bad_seeds_are_named(spec, match):
    with pytest.raises(ValueError, match=f"seeds=.*{match}"):
        study.parse_seeds(spec)


def test_repeated_grid_options_are_merged():
    argv = ["deep", "sweep", "--grid", "gamma=0.9", "--seeds", "0-1", "--grid", "tweak=true",
            "--grid=mode=finite", "--train-args", "--grid"]
    assert sweep.expand_argv(argv) == ["deep", "sweep", "--grid", "gamma=0.9", "tweak=true",
                                       "mode=finite", "--seeds", "0-1", "--train-args",
                                       "--grid"]


# -------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kw, match", [
    (dict(grid=()), "the grid is empty"),
    (dict(grid=("gamma=1.5",)), "gamma=1.5, expected"),
    (dict(grid=("env=Nope-v0",), train_args=""), "env=.Nope-v0. is not a registered"),
    (dict(train_args="--gamma 0.5"), "train_args sets gamma: the sweep sets gamma itself"),
    (dict(train_args="--seed 2"), "the sweep sets seed itself"),
    (dict(train_args="--run-dir=x"), "the sweep sets run_dir itself"),
    (dict(train_args="--bogus 1"), "no option '--bogus'"),
    (dict(train_args="--batch-size many"), "rejects it"),
    (dict(train_args="--no-tweak"), "rt-g0.9-s3 would train the same config"),
    (dict(grid=("gamma=0.9", "method=td3,rt", "tweak=true,false")), "the same config"),
    (dict(seeds=("0", "0")), "seed 0 twice"),
    (dict(grid=("gamma=0.9", "seed=1"), seeds=("2",)), "--seeds and --grid seed"),
])
def test_bad_input_is_named_before_anything_is_written(tmp_path, kw, match):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=match):
        sweep.run(config(out, **kw))
    assert not out.exists()


@pytest.mark.parametrize("args", ["--see 5", "--gam 0.5", "--no-tw", "--run-d X"])
def test_abbreviated_train_args_are_refused(tmp_path, args):
    """Abbreviations used to override the grid silently (two "seeds" were one run)."""
    with pytest.raises(ValueError, match="no option"):
        sweep.plan(config(tmp_path / "out", train_args=f"{BASE} {args}"))


@pytest.mark.parametrize("field, value", [("engine", "slurm"), ("jobs", 0),
                                          ("max_retries", -1), ("ray_address", "h:1"),
                                          ("ray_gpus", -0.5)])
def test_bad_config_is_named(tmp_path, field, value):
    with pytest.raises(ValueError, match=field):
        config(tmp_path, **{field: value})


# ------------------------------------------------------------------ plan and dry run
def test_dry_run_prints_folder_status_and_command(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli_main(["deep", "sweep", "--grid", "method=td3,rt", "--grid", "gamma=0.97",
                     "--seeds", "0-1", "--train-args", f"{BASE} --td3-compile --batch-size 64",
                     "--out", str(out), "--dry-run"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "rt deep train" in ln]
    assert len(lines) == 4
    assert lines[1].split()[:2] == ["new", str(out / "td3-g0.97-s1")]
    assert "--no-tweak --gamma 0.97 --seed 1" in lines[1]
    assert lines[2].split()[1] == str(out / "rt-g0.97-s0") and " --tweak " in lines[2]
    assert lines[0].endswith("--td3-compile --batch-size 64")
    assert not out.exists()


def test_dry_run_says_how_far_an_interrupted_run_got(tmp_path, capsys):
    """Under a run to resume, its last evaluation's step of total_steps and its return; a
    damaged evals.csv is named instead, and a run with a checkpoint but no evaluation says
    so. Built from the files alone (config, evals, a checkpoint's name): no training."""
    out = tmp_path / "out"
    cfg = config(out, grid=("gamma=0.9", "method=td3"), seeds=("0-2",))
    planned = sweep.plan(cfg)
    for r in planned:
        r.run_dir.mkdir(parents=True)
        run_files.write_config(r.run_dir, r.config)
        (r.run_dir / runs.CHECKPOINT).write_bytes(b"")
    run_files.write_evals(planned[0].run_dir, [{"step": 100, "return_mean": -20.0},
                                               {"step": 450, "return_mean": -7.25}])
    (planned[1].run_dir / runs.EVALS).write_text("step,return_mean\n100,-2")  # cut short
    assert sweep.run(sweep.Config(**{**cfg.__dict__, "dry_run": True})) == 0
    lines = capsys.readouterr().out.splitlines()
    notes = [lines[i + 1].strip() for i, ln in enumerate(lines) if ln.startswith("resume")]
    assert notes[0] == "(last evaluation at step 450 of 600 (75%), return -7.2)"
    assert notes[1].startswith("(progress unknown: ") and "truncated" in notes[1]
    assert notes[2] == "(no evaluation yet, of 600 steps)"


def test_a_single_option_as_train_args_is_accepted(tmp_path, capsys):
    """``--train-args "--td3-compile"`` used to be rejected by argparse."""
    assert cli_main(["deep", "sweep", "--grid", "gamma=0.9", "--train-args", "--td3-compile",
                     "--out", str(tmp_path / "o"), "--dry-run"]) == 0
    assert capsys.readouterr().out.rstrip().endswith("--td3-compile")


def test_any_option_is_an_axis_and_names_are_unique(tmp_path):
    cfg = config(tmp_path, grid=(f"env={PUDDLE_ID}", "gamma=0.5", "tweak=true,false",
                                 "hidden=16 16,32", "eval_episodes=2"), seeds=("0-1",),
                 train_args="")
    planned = sweep.plan(cfg)
    names = [r.name for r in planned]
    assert names[:3] == ["ContinuousPuddle-v0-rt-g0.5-tweak-hidden16x16-eval_episodes2-s0",
                         "ContinuousPuddle-v0-rt-g0.5-tweak-hidden16x16-eval_episodes2-s1",
                         "ContinuousPuddle-v0-rt-g0.5-tweak-hidden32-eval_episodes2-s0"]
    assert len(set(names)) == 8
    # no method axis: the method is the preset the config matches
    assert {r.method for r in planned} == {"rt", "td3"}
    r = planned[-1]
    assert (r.config.tweak, r.config.td3.hidden, r.config.run.eval_episodes, r.seed) == \
        (False, (32,), 2, 1)
    assert r.values == {"env": PUDDLE_ID, "gamma": 0.5, "tweak": False, "hidden": (32,),
                        "eval_episodes": 2}


SAFE = re.compile(r"[A-Za-z0-9_+][A-Za-z0-9._+-]*")


@given(st.lists(st.text(min_size=1, max_size=300), min_size=1, max_size=8, unique=True))
def test_run_names_are_filesystem_safe_and_unique(texts):
    cells = []
    for text in texts:
        for seed in (0, 12):
            values = {"reward_from": text, "gamma": 0.9}
            cells.append((runs.run_name("rt", 0.9, seed, values), values, seed))
    names = runs.unique_names(cells)
    assert len({n.lower() for n in names}) == len(names)
    for n in names:
        assert SAFE.fullmatch(n) and len(n.encode()) < 255 and n not in (".", "..")
        assert re.search(r"-s(0|12)$", n)  # compare groups by the name without the seed


def test_names_that_collide_get_a_hash(tmp_path):
    a = {"reward_from": "runs/a b", "gamma": 0.9}
    b = {"reward_from": "runs/a_b", "gamma": 0.9}
    cells = [(runs.run_name("td3", 0.9, 0, v), v, 0) for v in (a, b)]
    assert cells[0][0] == cells[1][0]
    names = runs.unique_names(cells)
    assert names[0] != names[1] and all(re.fullmatch(r".*-h[0-9a-f]{8}-s0", n) for n in names)


def test_method_preset_options_can_be_replaced_and_are_named(tmp_path, capsys, monkeypatch):
    """As after ``rt deep train --preset NAME``, a fixed option replaces a preset's (and the
    sweep says so); two methods that become one config are refused."""
    from rt.deep import presets

    monkeypatch.setitem(presets.PRESETS, "tiny-rt", {"tweak": True, "tweak_lr": 1e-3})
    out = tmp_path / "o"
    cfg = config(out, grid=("gamma=0.9", "method=td3,tiny-rt"),
                 train_args=f"{BASE} --tweak-lr 0.002")
    [td3, tiny] = sweep.plan(cfg)
    assert td3.overrides == {} and tiny.overrides == {"tweak_lr": (1e-3, 0.002)}
    assert tiny.config.tweaker.lr == 0.002 and tiny.config.tweak
    assert sweep.run(sweep.Config(**{**cfg.__dict__, "dry_run": True})) == 0
    assert "note   tiny-rt: tweak_lr=0.002 replaces the preset's tweak_lr=0.001" in \
        capsys.readouterr().out
    with pytest.raises(ValueError, match="rt-g0.9-s3 and tiny-rt-g0.9-s3 would train the same"):
        sweep.plan(config(out, grid=("gamma=0.9", "method=rt,tiny-rt"),
                          train_args=f"{BASE} --tweak-lr 0.002"))


# ---------------------------------------------------------------------- study files
def write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


TOML = f"""
description = "tiny"
out = "{{out}}"
seeds = "0-2"
[grid]
method = ["td3", "rt"]
gamma = [0.5, 0.7]
[train]
env = "{PUDDLE_ID}"
total_steps = 600
hidden = [16, 16]
td3_compile = false
"""


def test_a_study_file_gives_grid_seeds_fixed_options_and_out(tmp_path):
    out = tmp_path / "o"
    path = write(tmp_path, TOML.format(out=out))
    planned = sweep.plan(sweep.Config(study=path))
    assert len(planned) == 12 and planned[0].run_dir == out / "td3-g0.5-s0"
    assert planned[0].config.td3.hidden == (16, 16) and planned[0].config.total_steps == 600
    # the command line wins: an axis, the seeds and a fixed option
    planned = sweep.plan(sweep.Config(study=path, grid=("gamma=0.9",), seeds=("4",),
                                      train_args="--total-steps 700", out=str(tmp_path / "p")))
    assert [(r.name, r.config.total_steps) for r in planned] == [("td3-g0.9-s4", 700),
                                                                ("rt-g0.9-s4", 700)]


@pytest.mark.parametrize("text, match", [
    ("[grid]\nmethod = ['td3', 'nope']\n", "preset='nope' is not a method preset"),
    (f"[grid]\nenv = ['{PUDDLE_ID}', 'rt/NoSuchPuddle-v0']\n", "rt/NoSuchPuddle-v0"),
    ("[grid]\ngama = [0.9]\n", "grid axis 'gama' is not an option"),
    ("[grid]\ngamma = [0.9, 'x']\n", "grid gamma='x': expected a number"),
    ("[grid]\ngamma = []\n", "'gamma' has no values"),
    ("[grid]\ngamma = [0.9]\n[train]\ngamma = 0.5\n", r"\[train\] sets gamma"),
    ("[grid]\ngamma = [0.9]\n[train]\nseed = 1\n", "use --seeds"),
    ("[grid]\ngamma = [0.9]\n[train]\ntotal_steps = 1.5\n", "expected an integer"),
    ("[grid]\ngamma = [0.9]\n[tarin]\n", "unknown key 'tarin'"),
    ("seeds = '2-1'\n[grid]\ngamma = [0.9]\n", "reversed"),
    ("grid = 3\n", "grid must be a table"),
    ("[grid\n", "not valid TOML"),
])
def test_bad_study_files_are_named(tmp_path, text, match):
    out = tmp_path / "o"
    with pytest.raises(ValueError, match=match):
        sweep.run(sweep.Config(study=write(tmp_path, text), out=str(out)))
    assert not out.exists()


def test_a_missing_study_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="study=.*does not exist"):
        sweep.plan(sweep.Config(study=str(tmp_path / "none.toml")))


def test_the_paper_study_is_the_papers_table(tmp_path):
    """studies/paper-hopper.toml: the appendix table's 8 discounts x FH / RT x 5 seeds."""
    planned = sweep.plan(sweep.Config(study=str(STUDIES / "paper-hopper.toml"),
                                      out=str(tmp_path / "p")))
    assert len(planned) == 80
    assert sorted({r.gamma for r in planned}) == [0.9, 0.95, 0.97, 0.98, 0.985, 0.99, 0.995,
                                                  1.0]
    assert {r.method for r in planned} == {"td3", "rt"}
    assert {r.seed for r in planned} == set(range(5))
    assert {(r.config.env, r.config.total_steps) for r in planned} == {("Hopper-v5", 10**6)}


@pytest.mark.parametrize("name", ["hopper-g0.97.toml", "testbed.toml"])
def test_the_other_study_files_read(name):
    """(Their presets and envs come from elsewhere: only the file is checked here.)"""
    data = study.load_study_file(STUDIES / name)
    assert {"td3", "rt", "rt-calibrated", "alive-bonus"} <= set(data["grid"]["method"])
    # kept in git (studies/results/.gitignore), so the study continues from a fresh clone
    assert data["out"].startswith("studies/results/")
    assert study.parse_seeds(data["seeds"])


@pytest.mark.parametrize("path", sorted(STUDIES.glob("*.toml")), ids=lambda p: p.name)
def test_every_study_file_is_a_study(path, monkeypatch):
    """Each study file of studies/ parses into a study: its axes, seeds and [train] options
    are options of rt deep train with valid values (make_study names the first bad one), so
    a typo fails here and not when a long run starts; a frozen-r~ study's source folder is
    a committed study folder. Its results go under studies/results/, kept in git, except
    the paper's full grid, a template for a cluster (runs/, not run here)."""
    monkeypatch.chdir(STUDIES.parent)  # the files name their folders from the checkout
    s, data = study.make_study(study_file=str(path))
    assert s.axes and s.seeds
    assert data["out"].startswith(
        "runs/" if path.name == "paper-hopper.toml" else "studies/results/")
    assert "description" in data
    if s.reward_from_study:
        assert (STUDIES.parent / s.reward_from_study / planning.STUDY_FILE).is_file()


# ------------------------------------------------------------------------ study.json
def test_study_json_is_the_contract_with_rt_deep_report(tmp_path):
    out = tmp_path / "o"
    cfg = config(out, grid=("gamma=0.9,0.5", "method=td3,rt"), seeds=("0-1",))
    s, out_ = sweep.load(cfg)
    planned = planning.plan(s, out_)
    path = planning.write_study(s, planned, out_, sweep.command_line(cfg))
    data = json.loads(path.read_text())
    assert data["version"] == 1 and data["env"] == PUDDLE_ID
    assert data["axes"] == {"gamma": [0.9, 0.5], "method": ["td3", "rt"]}
    assert data["seeds"] == [0, 1]
    assert data["fixed"] == {"env": PUDDLE_ID, "total_steps": 600}
    assert len(data["runs"]) == 8
    assert data["runs"][1] == {"name": "td3-g0.9-s1", "run_dir": "td3-g0.9-s1",
                               "method": "td3", "env": PUDDLE_ID, "gamma": 0.9, "seed": 1,
                               "values": {"gamma": 0.9, "method": "td3"}, "overrides": {}}
    assert data["command"] == ("rt deep sweep --grid gamma=0.9,0.5 method=td3,rt --seeds 0-1 "
                               f"'--train-args={BASE}' --out={out}")
    assert not list(out.glob(".*.tmp"))  # written atomically
    # the command line it stores plans the same study
    import shlex

    argv = shlex.split(data["command"])[1:] + ["--dry-run"]
    assert cli_main(argv) == 0


def test_study_json_keeps_the_parts_of_a_study_run_part_by_part(tmp_path):
    out = tmp_path / "o"
    for part, seeds in (("gamma=0.9", "0-1"), ("gamma=0.5", "0-1"), ("gamma=0.5", "1")):
        cfg = config(out, grid=(part, "method=td3,rt"), seeds=(seeds,))
        s, out_ = sweep.load(cfg)
        planning.write_study(s, planning.plan(s, out_), out_, sweep.command_line(cfg))
    data = json.loads((out / planning.STUDY_FILE).read_text())
    assert data["axes"] == {"gamma": [0.5, 0.9], "method": ["td3", "rt"]}
    assert sorted(r["name"] for r in data["runs"]) == sorted(
        f"{m}-g{g}-s{k}" for m in ("td3", "rt") for g in (0.9, 0.5) for k in (0, 1))
    assert "gamma=0.5" in data["command"] and data["seeds"] == [0, 1]
    # another study (other fixed options) in the folder is added beside it (version 2)
    cfg = config(out, grid=("gamma=0.7", "method=td3"), seeds=("0",),
                 train_args=BASE.replace("600", "300"))
    s, out_ = sweep.load(cfg)
    planning.write_study(s, planning.plan(s, out_), out_, sweep.command_line(cfg))
    data = json.loads((out / planning.STUDY_FILE).read_text())
    assert data["version"] == 2 and len(data["studies"]) == 2
    first, second = planning.read_study_json(out / planning.STUDY_FILE)
    assert len(first["runs"]) == 8 and first["fixed"]["total_steps"] == 600
    assert [r["name"] for r in second["runs"]] == ["td3-g0.7-s0"]
    assert second["fixed"]["total_steps"] == 300
    # the first study again, part by part: merged into its own entry, the second kept
    cfg = config(out, grid=("gamma=0.3", "method=td3"), seeds=("0",))
    s, out_ = sweep.load(cfg)
    planning.write_study(s, planning.plan(s, out_), out_, sweep.command_line(cfg))
    first, second = planning.read_study_json(out / planning.STUDY_FILE)
    assert len(first["runs"]) == 9 and [r["name"] for r in second["runs"]] == ["td3-g0.7-s0"]


@pytest.mark.parametrize("payload, match", [
    ([], "expected a JSON object.*got list"),
    (None, "expected a JSON object.*got NoneType"),
    ({"version": 1, "runs": "x"}, "'runs' is 'x', expected a list"),
    ({"version": 1}, "no 'runs' list"),
    ({"version": 1, "runs": [3]}, r"runs\[0\] is 3, expected an object"),
    ({"version": 1, "runs": [{"name": "a", "run_dir": "a", "method": "td3", "gamma": "0.9",
                              "seed": 0}]}, "'gamma' is '0.9', expected a number"),
    ({"version": 1, "runs": [{"name": "a", "run_dir": "a", "method": "td3", "gamma": 0.9,
                              "seed": True}]}, "'seed' is True, expected an integer"),
    ({"version": 1, "runs": [{"name": "a", "run_dir": "../a", "method": "td3", "gamma": 0.9,
                              "seed": 0}]}, "inside the study folder"),
    ({"version": 1, "runs": [], "fixed": []}, "'fixed' is \\[\\], expected an object"),
    ({"version": 2, "studies": []}, "'studies' is \\[\\], expected a non-empty list"),
    ({"version": 2, "studies": [{"runs": []}, 5]}, r"studies\[1\]: expected an object"),
    ({"version": 7, "runs": []}, "version 7"),
])
def test_a_damaged_study_json_is_named_by_the_sweep_and_the_report(tmp_path, payload, match):
    from rt.deep import records

    out = tmp_path / "o"
    out.mkdir()
    (out / planning.STUDY_FILE).write_text(json.dumps(payload))
    with pytest.raises(ValueError, match=match):
        sweep.plan(config(out))
    with pytest.raises(ValueError, match=match):
        records.collect([out])


def test_plan_refuses_a_run_with_only_the_previous_checkpoint(tmp_path):
    """checkpoint.pt deleted (after a 'damaged' error, say), checkpoint.prev.pt still there:
    planning it as new would add --overwrite and delete the way back."""
    out = tmp_path / "o"
    [first, _] = sweep.plan(config(out))
    first.run_dir.mkdir(parents=True)
    run_files.write_config(first.run_dir, first.config)
    (first.run_dir / runs.PREVIOUS).write_bytes(b"a checkpoint")
    with pytest.raises(ValueError, match=r"checkpoint.prev.pt but no checkpoint.pt.*`mv "):
        sweep.plan(config(out))
    assert (first.run_dir / runs.PREVIOUS).read_bytes() == b"a checkpoint"


def test_seeds_are_parsed_in_linear_time_and_their_number_is_capped():
    t0 = time.perf_counter()
    assert len(study.parse_seeds(f"0-{study.MAX_SEEDS - 1}")) == study.MAX_SEEDS
    assert time.perf_counter() - t0 < 5  # was quadratic: 0-100000 took 122 s
    with pytest.raises(ValueError, match=f"more than {study.MAX_SEEDS} seeds"):
        study.parse_seeds(["0-5000", "6000-12000"])  # the total over ranges
    with pytest.raises(ValueError, match="more than"):
        study.parse_seeds("0-99999999999999999999")  # refused before it is expanded
    with pytest.raises(ValueError, match="seeds=1.5: expected seeds"):
        study.parse_seeds(1.5)


def test_the_grid_size_is_checked_before_any_run_is_built(tmp_path, monkeypatch):
    built = []
    monkeypatch.setattr(planning, "_train_config", lambda argv: built.append(argv))
    big = ",".join(str(1e-4 * (i + 1)) for i in range(1000))
    with pytest.raises(ValueError, match=r"10000000 runs \(1000 lr x 1000 tau x 10 seeds\)"):
        sweep.plan(config(tmp_path / "o", grid=(f"lr={big}", f"tau={big}"), seeds=("0-9",)))
    assert built == []


@pytest.mark.parametrize("text, match", [
    ("seeds = 1.5\n[grid]\ngamma = [0.9]\n", "seeds=1.5: expected seeds"),
    ("[grid]\ngamma = [0.9]\nlr = {a = 1, b = 2}\n", "grid axis 'lr' is a table"),
    ('[grid]\ngamma = [0.9]\nreward_from = ["runs/a\\u0000b"]\n', "control character"),
    ('[grid]\ngamma = [0.9]\n[train]\nreward_from = "a\\u0007"\n', "control character"),
])
def test_more_bad_study_files_are_named_before_anything_is_written(tmp_path, text, match):
    out = tmp_path / "o"
    with pytest.raises(ValueError, match=match):
        sweep.run(sweep.Config(study=write(tmp_path, text), out=str(out)))
    assert not out.exists()


def test_a_restart_with_another_fixed_option_names_the_folder(tmp_path):
    out = tmp_path / "o"
    cfg = config(out)
    s, out_ = sweep.load(cfg)
    planned = planning.plan(s, out_)
    planning.write_study(s, planned, out_, sweep.command_line(cfg))
    run_dir = planned[0].run_dir
    run_dir.mkdir(parents=True)
    run_files.write_config(run_dir, planned[0].config)  # started, stopped before a checkpoint
    [first, _] = sweep.plan(cfg)
    assert first.status == "new" and first.argv[-1] == "--overwrite"  # nothing to continue
    with pytest.raises(ValueError, match=r"td3-g0.9-s3 belongs to the study.*fixed "
                                         r"total_steps: stored 600 vs now 700"):
        sweep.plan(config(out, train_args=BASE.replace("600", "700")))
    # an option at its default, now given explicitly, is the same study
    assert len(sweep.plan(config(out, train_args=f"{BASE} --threads 1"))) == 2


# ------------------------------------------------------------------------ Ray address
def test_a_ray_address_that_does_not_answer_is_named_quickly(tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "o"
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=f"ray_address='127.0.0.1:{port}' does not answer"):
        sweep.run(config(out, engine="ray", ray_address=f"127.0.0.1:{port}"))
    assert time.perf_counter() - t0 < 10
    assert not out.exists()
    with pytest.raises(ValueError, match="expected HOST:PORT"):
        engines.check_ray_address("head:port")


def test_a_cancelled_ray_task_stops_its_training_even_with_sigint_ignored(tmp_path,
                                                                          monkeypatch):
    """ray.cancel raises KeyboardInterrupt in the task through SIGINT's handler; a sweep
    started in the background by a script passed SIGINT *ignored* on to its workers, and the
    cancelled training trained on. (The task without Ray: a child that exits 7 on SIGTERM.)"""
    import _thread
    import signal
    import subprocess
    import sys
    import threading

    started = []

    def fake_start(argv, log_path):
        code = ("import signal, sys, time; signal.signal(signal.SIGTERM, lambda *a: "
                "sys.exit(7)); time.sleep(20)")
        started.append(subprocess.Popen([sys.executable, "-c", code]))
        return started[-1]

    monkeypatch.setattr(engines, "_start", fake_start)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    timer = threading.Timer(1.5, _thread.interrupt_main)  # what ray.cancel does
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            engines._ray_task(["--seed", "0"], str(tmp_path / "run"), str(tmp_path / "log"))
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert started[0].returncode == 7  # SIGTERM-ed (it checkpoints), waited for


def test_a_failed_ray_init_writes_nothing(tmp_path, monkeypatch):
    import importlib.util
    import sys
    import types

    fake = types.ModuleType("ray")
    fake.__spec__ = importlib.util.find_spec("ray")

    def init(**kw):
        raise RuntimeError("no Ray here")

    fake.is_initialized, fake.init = (lambda: False), init
    monkeypatch.setitem(sys.modules, "ray", fake)
    out = tmp_path / "o"
    with pytest.raises(ValueError, match="ray.init failed.*no Ray here"):
        sweep.run(config(out, engine="ray"))
    assert not out.exists()  # neither study.json nor logs/
