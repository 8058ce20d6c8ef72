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
    assert lines["b"][-4:] == ["nan", "nan", "nan", "nan"]  # unfinished; an older evals.csv
    assert out_png.stat().st_size > 0


def test_compare_rejects_folders_without_evals(tmp_path):
    with pytest.raises(ValueError, match="has no evals.csv"):
        main(["deep", "compare", "--runs", str(tmp_path)])
