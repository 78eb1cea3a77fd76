"""eval.bench_sweep: what each side of a pair runs, its figures, and its bad input.

Running a real pair takes about a minute (Ray's start-up and four training processes), so the
processes are replaced by a stand-in that writes the run records a finished run leaves; the
sweep itself is tested for real in tests/train/test_sweep.py.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from eval import bench_sweep
from train.cli import env_slug


def test_bench_sweep_pair_runs_the_trials_own_commands(monkeypatch, tmp_path):
    cmds, walls = [], iter([10.0, 12.0, 13.0])      # serial seed 0, serial seed 1, sweep

    def fake_run(cmd):
        cmds.append(cmd)
        tag = "sweep" if cmd[2] == "train.sweep" else "serial"
        names = ["t000_seed0", "t001_seed1"] if tag == "sweep" else [Path(cmd[cmd.index("-f") + 1]).name]
        for n in names:
            run = tmp_path / tag / n / "ppo" / f"{env_slug(bench_sweep.DEFAULT_ENV)}_1"
            run.mkdir(parents=True, exist_ok=True)
            learn = {"serial": 8.0, "sweep": 9.0}[tag]
            (run / "run.json").write_text(json.dumps({"status": "finished", "num_timesteps": 4096,
                                                      "wall_time_s_total": learn}))
        return next(walls)

    monkeypatch.setattr(bench_sweep, "_run", fake_run)
    r = bench_sweep.run_pair([0, 1], 3000, bench_sweep.DEFAULT_ENV, "/x/ppo_iso.yml",
                             {"eval_freq": 500, "save_freq": None}, tmp_path)
    assert [c[1:3] for c in cmds] == [["-m", "train"], ["-m", "train"], ["-m", "train.sweep"]]
    for seed, c in zip((0, 1), cmds[:2]):             # what a sweep trial runs (train.sweep.trial_argv)
        assert c[0] == sys.executable
        assert c[c.index("--seed") + 1] == str(seed) and c[c.index("-n") + 1] == "3000"
        assert c[c.index("--n-threads") + 1] == "1" and "-tb" in c and c[c.index("-yaml") + 1] == "/x/ppo_iso.yml"
        assert c[c.index("--eval-freq") + 1] == "500" and "--save-freq" not in c
    sw = cmds[2]
    assert sw[sw.index("--seeds") + 1:sw.index("--seeds") + 3] == ["0", "1"] and sw[sw.index("-n") + 1] == "3000"
    assert sw[sw.index("-conf") + 1] == "/x/ppo_iso.yml" and sw[sw.index("--eval-freq") + 1] == "500"
    assert r["serial_s"] == 22.0 and r["sweep_s"] == 13.0 and abs(r["ratio"] - 13.0 / 22.0) < 1e-12
    assert abs(r["learn_x"] - 18.0 / 16.0) < 1e-12 and r["same_steps"] and r["steps"] == [4096, 4096]
    assert r["learn_s"] == {"serial": [8.0, 8.0], "sweep": [9.0, 9.0]} and r["sweep_beyond_s"] == 4.0


def test_bench_sweep_alternates_the_order(monkeypatch, tmp_path):
    order = []
    monkeypatch.setattr(bench_sweep, "_run", lambda cmd: order.append(cmd[2]) or 1.0)
    monkeypatch.setattr(bench_sweep, "_learned", lambda *a: (4096, 1.0))
    r = bench_sweep.run_pair([3, 5], 2000, "id", None, {}, tmp_path, sweep_first=True)
    assert order == ["train.sweep", "train", "train"] and r["first"] == "sweep"


def test_bench_sweep_rejects_bad_input(capsys):
    for argv, msg in ((["--seeds", "1"], "--seeds must be >= 2 distinct integers >= 0, got [1]"),
                      (["--seeds", "0", "0"], "got [0, 0]"),
                      (["--seeds", "0", "-1"], "got [0, -1]"),
                      (["-n", "10"], "-n must be >= 1000, got 10"),
                      (["--pairs", "0"], "--pairs must be in [1, 20], got 0"),
                      (["--eval-freq", "0"], "--eval-freq must be >= 1, got 0"),
                      (["-conf", "nowhere.yml"], "-conf 'nowhere.yml': no such file")):
        assert bench_sweep.main(argv) == 2, argv
        assert msg in capsys.readouterr().err, argv
