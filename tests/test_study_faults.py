"""Faults of the study layer found by ``benchmarks/faults.py --parts study``
(``docs/reliability.md``, "Studies"), each reproduced without training.

* a ``study.json`` whose gamma is an integer too large for a float (``10**400``);
* TOML study files nested past Python's recursion limit, with an integer of more than 4300
  digits, or with such a huge integer for a number option;
* damaged ``evals.csv``: not UTF-8, no rows, no ``step`` / ``return_mean`` column, a
  non-finite or blank step or return (read as NaN / inf and silently dropped from the
  report's learning curves, or a ``KeyError`` traceback in the sweep's closing table);
* two sweeps at once on one ``--out``: ``study.json`` updated by both at the same time (one
  study lost), and a study whose run has the folder name of another study's run that is
  being trained, or was planned first (the record then listed the run under the wrong
  study's fixed options).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from rt.cli import console_main
from rt.deep import engines, planning, records, run_files, runs
from rt.deep.commands import sweep
from rt.deep.envs import PUDDLE_ID

BASE = f"--env {PUDDLE_ID} --total-steps 600"


def config(out: Path, **kw) -> sweep.Config:
    base = dict(grid=("gamma=0.9", "method=td3,rt"), seeds=("3",), out=str(out),
                train_args=BASE)
    return sweep.Config(**{**base, **kw})


def one_line_error(capsys, argv: list[str]) -> str:
    """``rt ARGV`` must exit 2 with one ``rt: error:`` line; that line."""
    capsys.readouterr()
    assert console_main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("rt: error:"), err
    return err[0]


# ------------------------------------------------------------------------ study.json
def test_a_gamma_too_large_for_a_float_in_study_json_is_named(tmp_path, capsys):
    """Was an OverflowError traceback (``float(10**400)`` in the type check)."""
    out = tmp_path / "o"
    cfg = config(out)
    s, out_ = sweep.load(cfg)
    path = planning.write_study(s, planning.plan(s, out_), out_, sweep.command_line(cfg))
    path.write_text(path.read_text().replace('"gamma": 0.9,', '"gamma": 1' + "0" * 400 + ",",
                                             1))
    with pytest.raises(ValueError, match=r"study.json: runs\[0\]: 'gamma' is 1000.*expected "
                                         "a number"):
        sweep.plan(cfg)
    with pytest.raises(ValueError, match="expected a number"):
        records.collect([out])
    assert "study.json" in one_line_error(capsys, ["deep", "report", str(out), "--out",
                                                   str(tmp_path / "r")])


# ------------------------------------------------------------------------ TOML files
@pytest.mark.parametrize("text, match", [
    ("[grid]\ngamma = [0.9]\n[train]\nhidden = " + "[" * 3000 + "1" + "]" * 3000 + "\n",
     "nested too deeply"),
    ("[grid]\ngamma = [0.9]\n[train]\nseed_unused = 1" + "0" * 5000 + "\n",
     "4300 digits"),
])
def test_a_study_file_past_the_readers_limits_is_named(tmp_path, capsys, text, match):
    """Valid TOML that ``tomllib`` cannot read: was a RecursionError traceback, and an
    error from ``int()`` that did not name the file."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"study='{path}' cannot be read: .*{match}"):
        sweep.run(sweep.Config(study=str(path), out=str(tmp_path / "o"), dry_run=True))
    one_line_error(capsys, ["deep", "sweep", "--study", str(path), "--dry-run"])
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("text, match", [
    ("[grid]\ngamma = [1" + "0" * 400 + "]\n", r"grid gamma=1000.*too large for a number"),
    ("[grid]\ngamma = [0.9]\n[train]\nlr = -1" + "0" * 400 + "\n",
     r"\[train\] lr=-1000.*too large for a number"),
])
def test_an_integer_too_large_for_a_number_option_is_named(tmp_path, capsys, text, match):
    """Was an OverflowError traceback (``float(10**400)`` in the value parser)."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        sweep.run(sweep.Config(study=str(path), out=str(tmp_path / "o"), dry_run=True))
    one_line_error(capsys, ["deep", "sweep", "--study", str(path), "--dry-run"])


# ------------------------------------------------------------------------ evals.csv
GOOD = ("step,return_mean,episode_length,forward_distance\r\n"
        "200.0,-100.0,100.0,\r\n400.0,-99.0,100.0,\r\n")


@pytest.mark.parametrize("data, match", [
    (b"\xc0\xff" + GOOD.encode()[2:], "not UTF-8"),
    (b"", "no header"),
    (b"step,return_mean\r\n", "no rows"),
    (GOOD.replace("step,", "stop,").encode(), "no column 'step'"),
    (GOOD.replace(",return_mean", "").replace(",-100.0", "").replace(",-99.0", "").encode(),
     "no column 'return_mean'"),
    (GOOD.replace("-99.0", "inf").encode(), r"line 3, column 'return_mean' holds 'inf'"),
    (GOOD.replace("-99.0", "1e400").encode(), r"column 'return_mean' holds '1e400'"),
    (GOOD.replace("-99.0", "nan").encode(), r"column 'return_mean' holds 'nan'"),
    (GOOD.replace("400.0,-99.0", "400.0,").encode(), r"column 'return_mean' is empty"),
    (GOOD.replace("200.0", "NaN").encode(), r"line 2, column 'step' holds 'NaN'"),
    (GOOD[:-3].encode(), "truncated"),  # ends in "100.0": read as a whole row
    (GOOD[:-2].encode(), "truncated"),  # ends in "100.0,": a blank distance
])
def test_a_damaged_evals_csv_is_named_not_read_as_nan(tmp_path, data, match):
    """Each used to read (NaN / inf / no rows: the report then dropped the run's points
    from its learning curves without a word) or to fail without the file's name."""
    (tmp_path / runs.EVALS).write_bytes(data)
    with pytest.raises(runs.RunFolderError, match=rf"{tmp_path / runs.EVALS}.*{match}"):
        run_files.read_evals(tmp_path)


def test_blank_optional_evals_columns_still_read(tmp_path):
    (tmp_path / runs.EVALS).write_text(GOOD)
    rows = run_files.read_evals(tmp_path)
    assert [r["return_mean"] for r in rows] == [-100.0, -99.0]
    assert all(r["forward_distance"] != r["forward_distance"] for r in rows)  # NaN: blank


# ------------------------------------------------------------------ sweeps at once
def test_two_sweeps_writing_study_json_at_once_keep_both_studies(tmp_path, monkeypatch):
    """write_study read study.json, merged and wrote it back with no lock: a second sweep
    (another study) writing in between was lost. Now the update is done under a lock."""
    out = tmp_path / "o"
    plans = {}
    for name, cfg in (("first", config(out, grid=("gamma=0.9", "method=td3"))),
                      ("second", config(out, grid=("gamma=0.8", "method=td3"),
                                        train_args=BASE + " --lr 0.001"))):
        s, out_ = sweep.load(cfg)
        plans[name] = (s, planning.plan(s, out_), out_, sweep.command_line(cfg))
    planning.write_study(*plans["first"])  # the first study is recorded ...
    reading, proceed = threading.Event(), threading.Event()
    real = planning.read_study_json

    def slow_read(path):
        data = real(path)
        if threading.current_thread().name == "first":
            reading.set()
            proceed.wait(timeout=2.0)  # the second sweep writes here, if it can
        return data

    monkeypatch.setattr(planning, "read_study_json", slow_read)
    # ... and is swept again while the second study starts
    first = threading.Thread(target=planning.write_study, args=plans["first"], name="first")
    second = threading.Thread(target=planning.write_study, args=plans["second"], name="second")
    first.start()
    assert reading.wait(timeout=30)
    second.start()
    second.join(timeout=1.0)  # with the lock it waits for the first
    proceed.set()
    first.join(timeout=30)
    second.join(timeout=30)
    listed = {r["name"] for st in real(out / planning.STUDY_FILE) for r in st["runs"]}
    assert listed == {"td3-g0.9-s3", "td3-g0.8-s3"}


def _colliding(out: Path) -> tuple[sweep.Config, sweep.Config]:
    """Study A (td3 at gamma 0.9) and study C: the same grid, another fixed option: the
    same folder name."""
    return (config(out, grid=("gamma=0.9", "method=td3")),
            config(out, grid=("gamma=0.9", "method=td3"), train_args=BASE + " --lr 0.001"))


def _plan_and_write(cfg: sweep.Config) -> list[planning.PlannedRun]:
    s, out_ = sweep.load(cfg)
    planned = planning.plan(s, out_)
    planning.write_study(s, planned, out_, sweep.command_line(cfg))
    return planned


def _no_training(monkeypatch) -> list:
    started: list = []
    monkeypatch.setattr(engines, "_start", lambda argv, log: started.append(argv) or
                        pytest.fail(f"a training was started: {argv}"))
    return started


def _fixed_of(out: Path, name: str) -> dict:
    [fixed] = [st["fixed"] for st in planning.read_study_json(out / planning.STUDY_FILE)
               for r in st["runs"] if r["name"] == name]
    return fixed


def test_a_study_does_not_take_over_a_folder_another_sweep_is_training(tmp_path,
                                                                         monkeypatch, capsys):
    """Sweep A trains td3-g0.9-s3 (its sweep lock held, no config.json yet); sweep C (other
    fixed options, the same folder name) started then: its study.json update listed the
    run under C's options (silently wrong: the folder holds A's run) and A could not be
    rerun. Now the record keeps it under A, and C does not train it."""
    out = tmp_path / "o"
    a, c = _colliding(out)
    [run_a] = _plan_and_write(a)
    lock = engines._lock(run_a.run_dir)  # A is training it
    try:
        [run_c] = _plan_and_write(c)
        assert "lr" not in _fixed_of(out, run_a.name)  # still A's
        _no_training(monkeypatch)
        failed, interrupted, skipped = engines.run_local([run_c], out, 1)
        assert skipped == [run_c.name] and not failed and not interrupted
    finally:
        lock.release()
    # A is done with it now (nothing trained here): C still does not train it
    failed, interrupted, skipped = engines.run_local([run_c], out, 1)
    assert skipped == [run_c.name]
    assert "another study" in capsys.readouterr().out
    assert "lr" not in _fixed_of(out, run_a.name)
    assert sweep.plan(a)[0].status == "new"  # A can be rerun


def test_a_run_taken_over_by_another_study_before_it_started_is_not_trained(tmp_path,
                                                                             monkeypatch,
                                                                             capsys):
    """Sweep A planned td3-g0.9-s3 (queued, nothing on disk); sweep C took the folder name
    over in study.json. A, reaching it, used to train it anyway under a record that named
    C's options. Now A skips it, saying why."""
    out = tmp_path / "o"
    a, c = _colliding(out)
    [run_a] = _plan_and_write(a)
    _plan_and_write(c)
    assert _fixed_of(out, run_a.name).get("lr") == 0.001  # C's now
    _no_training(monkeypatch)
    failed, interrupted, skipped = engines.run_local([run_a], out, 1)
    assert skipped == [run_a.name] and not failed
    assert "another study" in capsys.readouterr().out


def test_a_run_another_sweep_finished_meanwhile_is_not_started_again(tmp_path, monkeypatch,
                                                                     capsys):
    """Planned as new, finished by another sweep of the same study before this one reached
    it: it used to start rt deep train --resume on it (which only says "already
    finished")."""
    out = tmp_path / "o"
    cfg = config(out, grid=("gamma=0.9", "method=td3"))
    [r] = _plan_and_write(cfg)
    r.run_dir.mkdir(parents=True, exist_ok=True)
    run_files.write_config(r.run_dir, r.config)
    (r.run_dir / runs.FINAL).write_text("{}")
    _no_training(monkeypatch)
    failed, interrupted, skipped = engines.run_local([r], out, 1)
    assert (failed, interrupted, skipped) == ([], False, [])
    assert "finished by another sweep" in capsys.readouterr().out


@pytest.mark.parametrize("key, value, match", [
    (("seeds", 0), True, r"seeds\[0\] is True, expected an integer >= 0"),
    (("axes", "gamma", 0), True, r"axes\['gamma'\]\[0\] is true, expected a number"),
    (("axes", "method", 0), False, r"axes\['method'\]\[0\] is false, expected a string"),
    (("runs", 0, "values", "gamma"), "0.9", r"runs\[0\]: values\['gamma'\] is \"0.9\""),
    (("fixed", "total_steps"), [600], r"fixed\['total_steps'\] is \[600\], expected an integer"),
])
def test_wrong_types_in_study_json_records_are_named(tmp_path, key, value, match):
    """A damaged seed, axis value, run value or fixed option used to be read and carried
    on into the next sweep's study.json (axes, seeds) or the report's labels (values)."""
    out = tmp_path / "o"
    cfg = config(out)
    s, out_ = sweep.load(cfg)
    path = planning.write_study(s, planning.plan(s, out_), out_, sweep.command_line(cfg))
    data = json.loads(path.read_text())
    node = data
    for k in key[:-1]:
        node = node[k]
    node[key[-1]] = value
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=match):
        sweep.plan(cfg)
    with pytest.raises(ValueError, match=match):
        records.collect([out])


def test_negative_numbers_in_exponent_form_are_values_not_options(tmp_path):
    """``--alive-bonus -1e-05`` is read by argparse as an option (its negative-number
    pattern has no exponent): a valid axis or fixed value was refused as "train_args: rt
    deep train rejects it: argument --alive-bonus: expected one argument"."""
    out = tmp_path / "o"
    planned = sweep.plan(config(out, grid=("gamma=0.9", "alive_bonus=-1e-05,-2.5e-07")))
    assert [r.config.alive_bonus for r in planned] == [-1e-05, -2.5e-07]
    path = tmp_path / "s.toml"
    path.write_text("[grid]\ngamma = [0.9]\n[train]\nalive_bonus = -inf\n")
    with pytest.raises(ValueError, match="alive_bonus=-inf") as e:
        sweep.plan(sweep.Config(study=str(path), out=str(out)))
    assert "train_args" not in str(e.value)


def test_the_closing_table_leaves_out_a_run_another_study_trained(tmp_path, monkeypatch,
                                                                   capsys):
    """Sweep A skipped td3-g0.9-s3 (sweep C, other fixed options, had taken the folder over
    and trained it); A's closing table still showed C's run as one of A's."""
    from rt.deep.commands import compare

    out = tmp_path / "o"
    a, c = _colliding(out)
    c_run = sweep.plan(c)[0]

    def c_trains_it(planned, out_, jobs, **_):  # meanwhile C takes the folder over, trains it
        planning.write_study(sweep.load(c)[0], [c_run], out_, sweep.command_line(c))
        c_run.run_dir.mkdir(parents=True, exist_ok=True)
        run_files.write_config(c_run.run_dir, c_run.config)
        run_files.write_evals(c_run.run_dir, [{"step": 600.0, "return_mean": -5.0}])
        (c_run.run_dir / runs.FINAL).write_text('{"best": {"mean": -5.0}, "last": '
                                                '{"mean": -5.0}}')
        return [], False, [c_run.name]

    shown: list = []
    monkeypatch.setattr(engines, "run_local", c_trains_it)
    monkeypatch.setattr(compare, "run", lambda cfg: shown.append(cfg.runs) or 0)
    assert sweep.run(a) == 3
    assert shown == []  # nothing of A's finished: no table
    assert "finished runs" not in capsys.readouterr().out
