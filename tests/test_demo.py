"""``rt demo``'s testbed section is a sweep of the testbed study file (the one home of the
testbed's settings), not a loop of its own."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch")
pytestmark = pytest.mark.deep


def test_the_demo_sweeps_three_cells_of_the_testbed_study(tmp_path, capsys):
    from rt import demo
    from rt.cli import main
    from rt.deep.study import load_study_file

    (title, argv), = [s for s in demo.sections(demo.Config(out=str(tmp_path)))
                      if s[1][:2] == ["deep", "sweep"]]
    assert "studies/testbed.toml" in title and str(demo.TESTBED_STUDY) in argv
    assert main([*argv, "--dry-run"]) == 0
    lines = [ln.split() for ln in capsys.readouterr().out.splitlines() if ln.startswith("   new")]
    names = sorted(Path(ln[1]).name for ln in lines)
    assert names == sorted(f"ContinuousPuddle-v0-{m}-g0.5-s{s}" for m in ("td3", "rt")
                           for s in range(3))
    assert all(Path(ln[1]).parent == tmp_path / "runs" for ln in lines)
    train = load_study_file(demo.TESTBED_STUDY)["train"]  # the study file's settings
    for ln in lines:
        assert ln[ln.index("--total-steps") + 1] == str(train["total_steps"])
        assert ln[ln.index("--hidden") + 1:ln.index("--hidden") + 3] == \
            [str(h) for h in train["hidden"]]
    assert not (tmp_path / "runs").exists()  # a dry run writes nothing


def test_without_the_study_file_the_demo_skips_the_testbed(tmp_path, monkeypatch, capsys):
    from rt import demo

    monkeypatch.setattr(demo, "TESTBED_STUDY", tmp_path / "missing.toml")
    assert all(argv[:2] != ["deep", "sweep"] for _, argv in demo.sections(demo.Config()))
    assert "skipping the testbed" in capsys.readouterr().out
