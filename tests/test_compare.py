"""``rt deep compare``: groups seeds, prints the right numbers (the last policy first), draws
the report's learning-curve figure (IQM over each group's seeds, its band labelled)."""

import json

import numpy as np
import pytest
from scipy import stats

from rt.cli import main
from rt.deep import figures, run_files, runs
from rt.deep.commands import compare
from rt.deep.config import TrainConfig


def _fake_run(path, returns, final=None, length=None):
    path.mkdir(parents=True)
    rows = [{"step": 1000.0 * (i + 1), "return_mean": r, "return_std": 0.0}
            for i, r in enumerate(returns)]
    if length is not None:  # evals.csv of this version: length and distance logged
        for row in rows:
            row.update(episode_length=length, forward_distance=length / 100)
    run_files.write_evals(path, rows)
    if final is not None:
        (path / runs.FINAL).write_text(json.dumps({"best": {"mean": final[0]},
                                                   "last": {"mean": final[1]}}))


def test_compare_groups_seeds_and_prints_tail_means(tmp_path, capsys):
    _fake_run(tmp_path / "a-s0", [1, 2, 3, 4], final=(10, 8), length=100.0)
    _fake_run(tmp_path / "a-s1", [1, 2, 5, 6], final=(20, 12), length=300.0)
    _fake_run(tmp_path / "b-s0", [0, 0, 1, 1])
    out_png = tmp_path / "c.png"
    assert main(["deep", "compare", "--runs", str(tmp_path / "a-s0"), str(tmp_path / "a-s1"),
                 str(tmp_path / "b-s0"), "--tail", "2", "--out", str(out_png)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-2] == compare.NOTE and "optimistic" in out[-2]
    lines = {line.split()[0] if not line.startswith("mean of") else line.split()[2]:
             line.split() for line in out[1:-2]}
    # last (final) before best (final): the last policy is the headline
    assert lines["a-s1"][1:] == ["4000", "6.0", "5.5", "12.0", "20.0", "300.0", "3.00"]
    assert lines["a"][-6:] == ["5.0", "4.5", "10.0", "15.0", "200.0", "2.00"]  # seed means
    # unfinished, and an older evals.csv: final, length and distance columns blank
    assert lines["b-s0"][1:] == ["4000", "1.0", "1.0"]
    assert lines["b"] == ["mean", "of", "b", "1.0", "1.0"]
    assert out_png.stat().st_size > 0


def _columns(out: str) -> dict[str, dict[str, str]]:
    """The table of ``rt deep compare`` by header column positions: row name -> column ->
    text (stripped; blank = not there)."""
    lines = [line for line in out.splitlines() if line and not line.startswith("wrote")
             and line != compare.NOTE]
    head = lines[0]
    names = ["run", "steps", "last eval", "tail mean", "last (final)", "best (final)", "length",
             "distance"]
    # the run column is left-aligned, 34 wide; the others are right-aligned to their header
    ends = [34] + [head.index(n) + len(n) for n in names[1:]]
    starts = [0] + [e + 1 for e in ends[:-1]]
    table = {}
    for line in lines[1:]:
        cells = {n: line[a:b].strip() for n, a, b in zip(names, starts, ends, strict=True)}
        table[cells["run"]] = cells
    return table


def test_compare_shows_length_and_distance_of_the_last_evaluation(tmp_path, capsys):
    """Issue 14: the table has the last evaluation's episode length and forward distance;
    blank where the column is absent (older evals.csv) or NaN (env without a position)."""
    _fake_run(tmp_path / "a-s0", [1, 2, 3], final=(10, 8))
    rows = run_files.read_evals(tmp_path / "a-s0")
    for i, row in enumerate(rows):  # the last row's values must be shown, not the first's
        row.update(episode_length=100.0 * (i + 1), forward_distance=0.5 * (i + 1))
    run_files.write_evals(tmp_path / "a-s0", rows)
    _fake_run(tmp_path / "n-s0", [1, 2], length=float("nan"))  # blank in evals.csv
    _fake_run(tmp_path / "old-s0", [4, 5])  # no such columns at all
    assert main(["deep", "compare", "--runs", *(str(tmp_path / n) for n in
                                                 ("a-s0", "n-s0", "old-s0"))]) == 0
    out = capsys.readouterr().out
    assert "length" in out.splitlines()[0] and "distance" in out.splitlines()[0]
    t = _columns(out)
    assert (t["a-s0"]["length"], t["a-s0"]["distance"]) == ("300.0", "1.50")
    assert (t["mean of a"]["length"], t["mean of a"]["distance"]) == ("300.0", "1.50")
    for name in ("n-s0", "old-s0", "mean of n", "mean of old"):
        assert (t[name]["length"], t[name]["distance"]) == ("", ""), name
    assert "nan" not in out
    assert t["old-s0"]["last eval"] == "5.0" and t["n-s0"]["best (final)"] == ""


def test_compare_rejects_folders_without_evals(tmp_path):
    with pytest.raises(ValueError, match="is neither a run folder"):
        main(["deep", "compare", "--runs", str(tmp_path)])
    (tmp_path / "r").mkdir()
    run_files.write_config(tmp_path / "r", TrainConfig.flat(gamma=0.9))  # not evaluated yet
    with pytest.raises(ValueError, match="has no evals.csv"):
        main(["deep", "compare", "--runs", str(tmp_path / "r")])


def test_compare_draws_the_reports_iqm_curves(tmp_path, monkeypatch):
    """The figure is :func:`rt.deep.figures.plot_learning_curves`, in one panel titled
    --title: per group the IQM over its seeds at each step, the band named in the legend."""
    five = [[1, 2, 3], [2, 3, 4], [3, 4, 5], [4, 5, 6], [100, 100, 100]]
    for s, returns in enumerate(five):
        _fake_run(tmp_path / f"a-s{s}", returns)
    _fake_run(tmp_path / "b-s0", [0, 1, 2])  # one seed: a line, no band
    drawn = []
    plot = figures.plot_learning_curves

    def spy(*args, **kwargs):
        drawn.append(plot(*args, **kwargs))
        return drawn[-1]

    monkeypatch.setattr(figures, "plot_learning_curves", spy)
    assert main(["deep", "compare", "--runs", *(str(tmp_path / f"a-s{s}") for s in range(5)),
                 str(tmp_path / "b-s0"), "--out", str(tmp_path / "c.png"), "--title", "T"]) == 0
    (fig,) = drawn
    (ax,) = [a for a in fig.axes if a.get_visible()]
    assert ax.get_title() == "T"
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    label = "a: IQM, 95% bootstrap CI over 5 seeds"
    np.testing.assert_allclose(lines[label].get_ydata(),
                               stats.trim_mean(np.array(five), 0.25, axis=0))  # not the mean
    assert [c.get_label() for c in ax.collections] == [label]  # b has one seed: no band
    assert "b: 1 seed (no CI)" in lines
    assert (tmp_path / "c.png").read_bytes().count(b"rt deep compare") == 1  # its command
