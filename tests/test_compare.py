"""``rt deep compare``: groups seeds, prints the right numbers, plots one line per run."""

import json

import pytest

from rt.cli import main
from rt.deep import runs


def _fake_run(path, returns, final=None, length=None):
    path.mkdir(parents=True)
    rows = [{"step": 1000.0 * (i + 1), "return_mean": r, "return_std": 0.0}
            for i, r in enumerate(returns)]
    if length is not None:  # evals.csv of this version: length and distance logged
        for row in rows:
            row.update(episode_length=length, forward_distance=length / 100)
    runs.write_evals(path, rows)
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
    lines = {line.split()[0] if not line.startswith("mean of") else line.split()[2]:
             line.split() for line in capsys.readouterr().out.splitlines()[1:-1]}
    assert lines["a-s1"][1:] == ["4000", "6.0", "5.5", "20.0", "12.0", "300.0", "3.00"]
    assert lines["a"][-6:] == ["5.0", "4.5", "15.0", "10.0", "200.0", "2.00"]  # seed means
    # unfinished, and an older evals.csv: final, length and distance columns blank
    assert lines["b-s0"][1:] == ["4000", "1.0", "1.0"]
    assert lines["b"] == ["mean", "of", "b", "1.0", "1.0"]
    assert out_png.stat().st_size > 0


def _columns(out: str) -> dict[str, dict[str, str]]:
    """The table of ``rt deep compare`` by header column positions: row name -> column ->
    text (stripped; blank = not there)."""
    lines = [line for line in out.splitlines() if line and not line.startswith("wrote")]
    head = lines[0]
    names = ["run", "steps", "last eval", "tail mean", "best (final)", "last (final)", "length",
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
    rows = runs.read_evals(tmp_path / "a-s0")
    for i, row in enumerate(rows):  # the last row's values must be shown, not the first's
        row.update(episode_length=100.0 * (i + 1), forward_distance=0.5 * (i + 1))
    runs.write_evals(tmp_path / "a-s0", rows)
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
    with pytest.raises(ValueError, match="has no evals.csv"):
        main(["deep", "compare", "--runs", str(tmp_path)])
