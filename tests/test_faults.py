"""``benchmarks/faults.py`` with a tiny budget: every injected fault is handled.

One SIGKILL inside a ``checkpoint.pt`` write (half of the temporary file written), one run
under ``ulimit -f`` that fails at a later checkpoint, 20 single-bit flips and 5 truncations
of ``.pt`` files, 20 fuzzed ``rt deep train`` options, 200 malformed tabular MDPs. The
recorded, larger run is in ``docs/reliability.md``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]


def _load_faults():
    name = "rt_benchmarks_faults"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / "faults.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


faults = _load_faults()


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The trials and summary of one tiny run of the script (seed 3: no fuzzed value among
    the known findings of ``test_known_findings``)."""
    out = tmp_path_factory.mktemp("faults")
    argv = ["--kills", "1", "--max-kills", "1", "--write-first", "--sigterms", "0",
            "--flips", "20", "--truncations", "5", "--disk", "1", "--fuzz", "20",
            "--mdps", "200", "--text-flips", "0", "--no-end-to-end", "--seed", "3",
            "--no-progress", "--out", str(out)]
    trials, summary = faults.run(faults.parse_args(argv), argv)
    return trials, summary


def _section(trials, name):
    return [t for t in trials if t.section == name]


def test_every_fault_was_handled(study):
    trials, summary = study
    assert summary["unhandled"] == [], [t["detail"] for t in summary["unhandled"]]
    assert {t.section for t in trials} == {"kills", "flips", "truncations", "disk", "fuzz",
                                           "mdps"}
    assert (Path(summary["out"]) / "summary.json").exists()
    assert "| kills |" in (Path(summary["out"]) / "summary.md").read_text()


def test_a_kill_inside_the_checkpoint_write_is_survived_identically(study):
    trials, _ = study
    (kill,) = _section(trials, "kills")
    assert kill.handled and kill.landed, kill.detail
    first = kill.extra["events"][0]
    assert first["rc"] == -9  # SIGKILL
    assert first["spec"]["file"] == "checkpoint.pt" and first["spec"]["stage"] == "partial"
    # the half-written temporary file existed when the kill came ...
    assert first["tmp_existed"] and first["tmp"].startswith(".checkpoint.pt.")
    assert first["tmp"] in first["files"] and "checkpoint.pt" in first["where"]
    # ... and the recovery (--resume) finished with the reference's results: compare()
    # checked evals.csv, final.json (bytes), the whole final state and best_actor.pt
    assert kill.commands[-1].endswith("--resume")
    assert kill.extra["inside_write"] == 1


def test_every_flip_and_truncation_of_a_checkpoint_is_detected(study):
    trials, _ = study
    flips, cuts = _section(trials, "flips"), _section(trials, "truncations")
    assert len(flips) == 20 and all(t.handled for t in flips)
    assert len(cuts) == 5 and all(t.handled for t in cuts)
    assert any("cut to 0 of" in t.detail for t in cuts)
    sizes = {int(t.detail.split(" of ")[1].split()[0]) for t in cuts}
    assert any(f"cut to {n - 1} of {n} bytes" in t.detail for t in cuts for n in sizes)


def test_a_full_disk_fails_cleanly_and_the_resume_is_identical(study):
    trials, _ = study
    (disk,) = _section(trials, "disk")
    assert disk.handled, disk.detail
    assert disk.extra["failed_file"] == "checkpoint.pt"
    assert disk.extra["kept_step"] and disk.extra["kept_step"] % 50 == 0  # the previous one
    assert "file size limit exceeded" in disk.detail
    assert disk.commands[0].startswith(f"bash -c 'ulimit -f {disk.extra['kb']}; exec rt deep")
    assert disk.commands[-1].endswith("--resume")


def test_fuzzed_options_and_mdps_are_refused(study):
    trials, _ = study
    fuzz, mdps = _section(trials, "fuzz"), _section(trials, "mdps")
    assert len(fuzz) == 20 and all(t.handled for t in fuzz)
    assert any(t.kind == "rt: error" for t in fuzz)  # refused by the config checks
    assert len(mdps) == 200 and all(t.handled for t in mdps)
    assert len({t.kind for t in mdps}) == len(faults._mutations())  # every defect tried


def test_the_kills_can_target_every_file_a_run_writes():
    """A file missing from WRITE_TARGETS made the kill draw raise KeyError (last_actor.pt)."""
    from rt.deep import runs

    assert set(faults.WRITE_TARGETS) == set(runs.RUN_FILES) - {runs.TB}


def test_the_harness_catches_a_checkpoint_that_loads_silently(tmp_path, monkeypatch):
    """The checks are not vacuous: with the digest check off, flips go undetected."""
    from rt.deep import checkpoints

    truth = {"w": torch.arange(100, dtype=torch.float32)}
    checkpoints.save_atomic(truth, tmp_path / "good.pt")
    data = bytearray((tmp_path / "good.pt").read_bytes())
    pos = data.index(truth["w"].numpy().tobytes())  # a byte of the tensor
    data[pos + 5] ^= 1
    t = faults.load_trial("flips", tmp_path / "checkpoint.pt", bytes(data), "flip",
                          same_as=truth)
    assert t.handled  # refused by the digest
    monkeypatch.setattr(checkpoints, "load", lambda path: {
        k: v for k, v in torch.load(path, weights_only=True).items() if k != checkpoints.DIGEST})
    t = faults.load_trial("flips", tmp_path / "checkpoint.pt", bytes(data), "flip",
                          same_as=truth)
    assert not t.handled and "other content" in t.detail
    t = faults.load_trial("flips", tmp_path / "checkpoint.pt", bytes(data), "flip")
    assert not t.handled and "loaded without error" in t.detail
    monkeypatch.setattr(checkpoints, "load", lambda path: None)
    t = faults.load_trial("flips", tmp_path / "checkpoint.pt", b"garbage", "garbage")
    assert not t.handled


def test_huge_integer_options_are_refused_naming_the_option(tmp_path):
    """Finding 3 of docs/reliability.md (fixed): huge --seed / --threads / --hidden used to
    fail deep inside torch or numpy without naming the option."""
    worker = faults.FuzzWorker()
    try:
        for name, vals, kind in [("seed", [str(2**64)], "int"),
                                 ("threads", [str(2**40)], "int"),
                                 ("hidden", [str(2**62)], "seq")]:
            argv = faults.fuzz_argv(tmp_path / name, name, vals, kind)
            res = worker.run(argv)
            assert res["rc"] == 2 and f"{name}=" in res["stderr"], (name, res)
    finally:
        worker.close()


def test_fuzzed_study_files_give_a_plan_or_one_line(tmp_path):
    """The study part's fuzzed TOML study files (``--parts study``; the rest of that part
    trains sweeps and is recorded in docs/reliability.md): each gives a plan or one
    ``rt: error:`` line, no traceback, nothing written."""
    import numpy as np

    trials = list(faults.toml_trials(30, np.random.default_rng([3, 11]), tmp_path))
    assert len(trials) == 30 and all(t.handled for t in trials), [
        t.detail for t in trials if not t.handled]
    kinds = {t.kind for t in trials}
    assert "plan" in kinds and "one-line error" in kinds
