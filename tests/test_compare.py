"""``rt deep compare``: groups seeds, prints the right numbers, plots one line per run."""

import json

import pytest

from rt.cli import main
from rt.deep import runs


def _fake_run(path, returns, final=None):
    path.mkdir(parents=True)
    rows = [{"step": 1000.0 * (i + 1), "return_mean": r, "return_std": 0.0}
            for i, r in enumerate(returns)]
    runs.write_evals(path, rows)
    if final is not None:
        (path / runs.FINAL).write_text(json.dumps({"best": {"mean": final[0]},
                                                   "last": {"mean": final[1]}}))


def test_compare_groups_seeds_and_prints_tail_means(tmp_path, capsys):
    _fake_run(tmp_path / "a-s0", [1, 2, 3, 4], final=(10, 8))
    _fake_run(tmp_path / "a-s1", [1, 2, 5, 6], final=(20, 12))
    _fake_run(tmp_path / "b-s0", [0, 0, 1, 1])
    out_png = tmp_path / "c.png"
    assert main(["deep", "compare", "--runs", str(tmp_path / "a-s0"), str(tmp_path / "a-s1"),
                 str(tmp_path / "b-s0"), "--tail", "2", "--out", str(out_png)]) == 0
    lines = {line.split()[0] if not line.startswith("mean of") else line.split()[2]:
             line.split() for line in capsys.readouterr().out.splitlines()[1:-1]}
    assert lines["a-s1"][1:] == ["4000", "6.0", "5.5", "20.0", "12.0"]
    assert lines["a"][-4:] == ["5.0", "4.5", "15.0", "10.0"]  # means over the two seeds
    assert lines["b"][-2:] == ["nan", "nan"]  # no final.json: unfinished
    assert out_png.stat().st_size > 0


def test_compare_rejects_folders_without_evals(tmp_path):
    with pytest.raises(ValueError, match="has no evals.csv"):
        main(["deep", "compare", "--runs", str(tmp_path)])
