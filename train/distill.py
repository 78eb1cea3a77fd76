"""Distil a filtered policy into a standalone one: DAgger with the predictive safety filter as
the expert.

Example
-------
::

    python -m train.distill --teacher agents/policies/Traditional-MRR-v2.zip --seed 0 -f logs
    python -m train.distill --teacher agents/policies/Traditional-MRR-v2.zip --seed 0 -f logs --resume
    python -m train.export logs/dagger/millenv-RoboticMilling-Traditional-v0_1 --out agents/policies/NAME

Why: behind :class:`agents.PredictiveSafetyFilter` a policy keeps ``|delta_T| <= delta_ADM`` on
unseen work, but the filter costs a twin rollout per interval and needs the plant's state.  The
filtered policy is a controller that can be imitated: at every state, the expert's action is what
the filter applies for the teacher's request.  Behaviour cloning alone learns it only on the
expert's own states, and a student's small errors lead it to states the expert never visited
(the compounding error of Ross & Bagnell 2010); DAgger (Ross, Gordon & Bagnell, AISTATS 2011)
labels the states the *student* visits and refits on the aggregate, so the student learns what to
do after its own mistakes (here: how to brake when it is too fast before a deeper cut).

The algorithm, per iteration ``i = 0 .. iterations-1``:

1. roll out ``episodes`` passes on the training mixture (:class:`train.wrappers.WorkpieceMixture`,
   and the material randomised by ``domain_randomization``): at iteration 0 the expert acts
   (``beta = 1``), afterwards the student does (``beta = 0``, DAgger's usual schedule); at every
   step the expert labels the state (the filter is told the applied action,
   :meth:`~agents.PredictiveSafetyFilter.applied`, so its online force estimate stays right);
2. fit the student on all the labels so far: the squared error of its deterministic action
   (``overshoot_weight`` > 1 weighs errors above the label, too fast, more than those below;
   the default is 1 because in the "mrr" action mode the action is a rate of change, so a
   biased action integrates into a slow feed: weight 3 gave 0.64 of the expert's mean feed after
   the first iteration, weight 1 0.89, on the same evaluation passes);
3. evaluate the student alone on ``eval_episodes`` passes of the mixture drawn apart from the
   training ones (nominal plant): mean feed, violation share, peak / delta_ADM.

The student is an SB3 PPO model with the teacher's network, warm-started from the teacher's
weights, with the teacher's observation statistics (frozen): it loads with
:func:`agents.load_policy`, and :mod:`eval.compare` evaluates it like any other model.  The
twin plans with the nominal parameters, so the labels need nothing a controller cannot know.

Measured (``docs/ablations.md``, three seeds of the defaults): the students reach
0.83-0.90 of the Oracle alone on the held-out suite with 0.12-3.4 % violation, and overshoot
where the depth steps up, like the PPO they were distilled from; the filter at run time is
still the safe controller.

Layout of a run ``{f}/dagger/{env_slug}_{exp_id}/``: ``{env_slug}.zip`` (the student),
``vecnormalize.pkl`` (the teacher's statistics), ``dataset.npz`` (observations, labels,
iteration, whether the filter intervened), ``progress.csv`` and TensorBoard events (``-tb``),
``config.yml``, ``run.json`` (commands, wall time, iterations done).  Every file is written
atomically after each iteration; ``--resume`` continues from the last complete iteration.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from millenv.io import atomic_write, atomic_write_json, atomic_write_text
from millenv.validation import check_number

from .cli import new_run_dir, resumable_run
from .common import dump_yaml, env_slug

__all__ = ["distill", "build_parser", "main", "fit_student", "DEFAULTS"]

#: the training mixture of the shipped recipes (train/hyperparams/ppo*.yml)
DEFAULTS: dict[str, Any] = {
    "kinds": ["flat", "step", "ramp", "random"], "depth_range_mm": [0.15, 1.6],
    "k_f_range": [0.8, 1.2], "margin": 0.995, "horizon_s": 1.0, "iterations": 5, "episodes": 30,
    "epochs": 15, "batch_size": 512, "learning_rate": 3e-4, "overshoot_weight": 1.0, "eval_episodes": 8,
}
ALGO = "dagger"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.distill", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--teacher", required=True, help="the policy to put behind the filter (a model .zip)")
    p.add_argument("--env", default=None, help="env id (default: the teacher's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-f", "--log-folder", default="logs")
    p.add_argument("-tb", "--tensorboard-log", default="")
    p.add_argument("--exp-id", type=int, default=0, help="0: a new run (or, with --resume, the latest)")
    p.add_argument("--resume", action="store_true")
    for k in ("margin", "horizon_s", "learning_rate", "overshoot_weight"):
        p.add_argument("--" + k.replace("_", "-"), type=float, default=DEFAULTS[k])
    for k in ("iterations", "episodes", "epochs", "batch_size", "eval_episodes"):
        p.add_argument("--" + k.replace("_", "-"), type=int, default=DEFAULTS[k])
    p.add_argument("--k-f-range", type=float, nargs=2, default=DEFAULTS["k_f_range"],
                   help="the material coefficient's randomisation during the rollouts (1 1: nominal)")
    p.add_argument("--length-mm", type=float, default=200.0)
    p.add_argument("--no-progress", action="store_true")
    return p


def _check(a: argparse.Namespace) -> None:
    """ValueError naming the argument, before anything runs."""
    check_number("margin", a.margin, 0.0, 1.0, lo_open=True)
    check_number("horizon_s", a.horizon_s, 0.0, 10.0, lo_open=True)
    check_number("learning_rate", a.learning_rate, 0.0, 1.0, lo_open=True)
    check_number("overshoot_weight", a.overshoot_weight, 0.0, 100.0, lo_open=True)
    check_number("length_mm", a.length_mm, 1.0, 2000.0)
    for k, lo in (("iterations", 1), ("episodes", 1), ("epochs", 1), ("batch_size", 1), ("eval_episodes", 0)):
        check_number(k, getattr(a, k), lo, 1_000_000)          # integers already (argparse)
    check_number("seed", a.seed, 0, 2**32 - 1)
    from millenv.envs.milling_feed import DR_LIMITS
    lo, hi = a.k_f_range
    kmin, kmax = DR_LIMITS["k_f_scale"]                   # the env's own limits, checked before any work
    if not kmin <= lo <= hi <= kmax:
        raise ValueError(f"--k-f-range must satisfy {kmin:g} <= low <= high <= {kmax:g}, got {a.k_f_range}")
    if not Path(a.teacher).is_file():
        raise ValueError(f"--teacher: model file not found: {a.teacher}")


def _make_env(env_id: str, interface: dict, length_mm: float, k_f_range: tuple[float, float] | None,
              cycle: bool = False) -> Any:
    import gymnasium as gym

    from train.wrappers import WorkpieceMixture
    from millenv.envs.config import override
    kw: dict[str, Any] = override(interface, length_mm=length_mm)
    if k_f_range is not None and tuple(k_f_range) != (1.0, 1.0):     # (x, x): pinned at x
        kw["domain_randomization"] = {"k_f_scale": tuple(k_f_range)}
    env = gym.make(env_id, **kw)
    return WorkpieceMixture(env, kinds=DEFAULTS["kinds"], depth_range_mm=DEFAULTS["depth_range_mm"], cycle=cycle)


def _actor_mean(policy: Any, obs_norm: Any) -> Any:
    """The deterministic (pre-clip) action of an SB3 ActorCriticPolicy for normalised observations."""
    feats = policy.extract_features(obs_norm, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(feats))


def fit_student(model: Any, obs_norm: np.ndarray, labels: np.ndarray, *, epochs: int, batch_size: int,
                learning_rate: float, overshoot_weight: float, seed: int) -> float:
    """Fit the actor of ``model`` (SB3 PPO) to ``labels`` (actions in [-1, 1]); returns the last
    epoch's mean weighted squared error.  A prediction above its label (a faster feed than the
    expert's) weighs ``overshoot_weight``; a prediction beyond the action bounds on the side of
    its label costs nothing (the env clips it)."""
    import torch
    pol = model.policy
    params = [p for n, p in pol.named_parameters() if not n.startswith(("value_net", "mlp_extractor.value_net"))
              and n != "log_std"]
    opt = torch.optim.Adam(params, lr=learning_rate)
    x = torch.as_tensor(obs_norm, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.float32).reshape(-1, 1)
    g = torch.Generator().manual_seed(int(seed))
    pol.set_training_mode(True)
    last = math.nan
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=g)
        tot, n = 0.0, 0
        for i in range(0, len(x), batch_size):
            idx = perm[i:i + batch_size]
            pred = _actor_mean(pol, x[idx])
            yb = y[idx]
            # the env clips actions to [-1, 1]: past a bound on the label's side there is no error
            pred = torch.where((yb >= 1.0) & (pred > 1.0), yb, pred)
            pred = torch.where((yb <= -1.0) & (pred < -1.0), yb, pred)
            err = pred - yb
            w = torch.where(err > 0, torch.full_like(err, overshoot_weight), torch.ones_like(err))
            loss = (w * err ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
            n += len(idx)
        last = tot / max(n, 1)
    pol.set_training_mode(False)
    return last


def _rollout(env: Any, expert: Any, student: Any, *, expert_acts: bool, seed: int) -> tuple[list, list, list]:
    """One pass: the observations, the expert's labels and whether the filter intervened."""
    obs, _ = env.reset(seed=seed)
    expert.new_episode()
    obs_l, lab_l, int_l = [], [], []
    done = False
    while not done:
        label, _ = expert.predict(obs)
        a_label = float(label[0])
        if expert_acts:
            a = a_label
        else:
            sa, _ = student.predict(obs, deterministic=True)
            a = float(np.clip(np.asarray(sa, float).reshape(-1)[0], -1.0, 1.0))
            expert.applied(a)
        obs_l.append(np.asarray(obs, np.float32))
        lab_l.append(a_label)
        int_l.append(bool(expert.last.get("intervened", False)))
        obs, _, term, trunc, info = env.step(np.array([a], np.float32))
        done = term or trunc or bool(info.get("diverged", False))
    return obs_l, lab_l, int_l


def _evaluate(env: Any, student: Any, n: int, seed: int) -> dict[str, float]:
    """The student alone on ``n`` passes of the mixture (cycled families, nominal plant)."""
    from agents import run_episode
    if n == 0:
        return {}
    feeds, viol, peaks, ok = [], [], [], 0
    adm = float(env.unwrapped.admissible_um)
    for k in range(n):
        r = run_episode(env, student, seed=seed + k, on_diverge="stop")
        m = r.metrics()
        feeds.append(float(np.mean(r.feed_mm_s)) if len(r.feed_mm_s) else 0.0)
        viol.append(float(m["violation_fraction"]))
        peaks.append(float(m["peak_deviation_um"]) / adm)
        ok += int(bool(r.finished))
    return {"eval/mean_feed_mm_s": float(np.mean(feeds)), "eval/violation_fraction": float(np.mean(viol)),
            "eval/max_peak_over_adm": float(np.max(peaks)), "eval/finished": ok / n}


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    def w(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    atomic_write(path, w)


def distill(a: argparse.Namespace, argv: list[str] | None = None) -> Path:
    """Run (or resume) a distillation; returns the run directory."""
    import torch
    from stable_baselines3 import PPO

    from agents import PredictiveSafetyFilter, load_policy
    from agents.sb3 import SB3Policy, find_vecnormalize
    from train.checkpoints import save_model
    _check(a)
    torch.set_num_threads(1)
    teacher = load_policy(a.teacher, name="teacher")
    env_id = a.env or teacher.env_id
    if not env_id:
        raise ValueError(f"--env: the teacher's metadata names no env id ({a.teacher}); pass --env")
    interface = dict(teacher.env_kwargs)
    slug = env_slug(env_id)
    if a.resume:
        found = resumable_run(a.log_folder, ALGO, env_id, a.exp_id or None, "run.json")
        if found is None:
            raise ValueError(f"--resume: no {ALGO} run of {env_id} in {a.log_folder}"
                             + (f" with --exp-id {a.exp_id}" if a.exp_id else ""))
        run = found[1]
    else:
        n, run = new_run_dir(a.log_folder, ALGO, env_id, a.exp_id or None)
        if run.exists():
            raise ValueError(f"--exp-id {n}: {run} exists (use --resume)")
        run.mkdir(parents=True)
    meta_p, data_p, model_p = run / "run.json", run / "dataset.npz", run / f"{slug}.zip"
    cfg = {"teacher": a.teacher, "env_kwargs": interface, "seed": a.seed, "length_mm": a.length_mm,
           **{k: (list(getattr(a, k)) if k == "k_f_range" else getattr(a, k)) for k in DEFAULTS
              if hasattr(a, k)}, "kinds": DEFAULTS["kinds"], "depth_range_mm": DEFAULTS["depth_range_mm"]}
    command = "python -m train.distill " + shlex.join(argv if argv is not None else sys.argv[1:])
    if a.resume:
        meta = json.loads(meta_p.read_text())
        old = meta.get("config", {})
        changed = [k for k in ("teacher", "seed", "margin", "horizon_s", "k_f_range", "length_mm")
                   if k in old and old[k] != cfg[k]]
        if changed:
            raise ValueError(f"--resume: {changed} differ from the run's ({ {k: old[k] for k in changed} })")
    else:
        meta = {"algo": ALGO, "env": env_id, "seed": a.seed, "iterations_done": 0, "segments": [],
                "wall_time_s_total": 0.0, "torch_threads": 1, "n_envs": 1, "config": cfg}
    meta["segments"].append({"command": command, "start": time.strftime("%Y-%m-%dT%H:%M:%S")})
    atomic_write_json(meta_p, meta)              # a run interrupted in its first iteration resumes
    dump_yaml(run / "config.yml", {**cfg, "normalize": teacher.obs_rms is not None})
    vn = find_vecnormalize(a.teacher)
    if vn is not None and not (run / "vecnormalize.pkl").is_file():
        atomic_write(run / "vecnormalize.pkl", lambda tmp: shutil.copyfile(vn, tmp))
    done = int(meta["iterations_done"]) if a.resume else 0
    model = PPO.load(str(model_p if done and model_p.is_file() else a.teacher), device="cpu")
    student = SB3Policy(model, teacher.obs_rms, teacher.clip_obs, teacher.epsilon, name="student",
                        metadata={"env": env_id, "env_kwargs": interface})
    data: dict[str, np.ndarray] = {}
    if done and data_p.is_file():
        with np.load(data_p) as z:
            data = {k: z[k] for k in z.files}
    env = _make_env(env_id, interface, a.length_mm, tuple(a.k_f_range))
    eval_env = _make_env(env_id, interface, a.length_mm, None, cycle=True)
    expert = PredictiveSafetyFilter(teacher, env, horizon_s=a.horizon_s, margin=a.margin, name="expert")
    from stable_baselines3.common.logger import Logger, make_output_format
    # progress.csv is rewritten from run.json's history (SB3's CSV writer would truncate it on resume)
    outs = [] if a.no_progress else [make_output_format("stdout", str(run))]
    if a.tensorboard_log:
        outs.append(make_output_format("tensorboard", str(Path(a.tensorboard_log) / f"{ALGO}_{run.name}")))
    logger = Logger(str(run), outs)
    if a.eval_episodes and "expert_eval" not in meta:
        # the expert on the evaluation passes, once: what the student should approach
        ev_expert = PredictiveSafetyFilter(teacher, eval_env, horizon_s=a.horizon_s, margin=a.margin, name="expert")
        meta["expert_eval"] = _evaluate(eval_env, ev_expert, a.eval_episodes, seed=10_000_000 + a.seed * 1000)
        atomic_write_json(meta_p, meta)
    for it in range(done, a.iterations):
        t0 = time.perf_counter()
        obs_l, lab_l, int_l, it_l = [], [], [], []
        for ep in range(a.episodes):
            o, lab, iv = _rollout(env, expert, student, expert_acts=(it == 0),
                                  seed=int(a.seed) * 1_000_003 + it * 10_007 + ep)
            obs_l += o
            lab_l += lab
            int_l += iv
            it_l += [it] * len(lab)
            if not a.no_progress:
                print(f"iteration {it}: pass {ep + 1}/{a.episodes} ({len(lab)} steps)", file=sys.stderr, flush=True)
        new = {"obs": np.asarray(obs_l, np.float32), "label": np.asarray(lab_l, np.float32),
               "intervened": np.asarray(int_l, bool), "iteration": np.asarray(it_l, np.int16)}
        data = {k: np.concatenate([data[k], v]) if k in data else v for k, v in new.items()}
        t_roll = time.perf_counter() - t0
        loss = fit_student(model, student.normalize(data["obs"]), data["label"], epochs=a.epochs,
                           batch_size=a.batch_size, learning_rate=a.learning_rate,
                           overshoot_weight=a.overshoot_weight, seed=a.seed * 101 + it)
        ev = _evaluate(eval_env, student, a.eval_episodes, seed=10_000_000 + a.seed * 1000)
        _save_npz(data_p, **data)
        save_model(model, model_p)
        dt = time.perf_counter() - t0
        rec = {"iteration": it, "samples": len(data["label"]), "fit/loss": loss,
               "rollout/intervention_fraction": float(np.mean(new["intervened"])),
               "time/rollout_s": t_roll, "time/iteration_s": dt, **ev}
        meta.setdefault("history", []).append(rec)
        meta["iterations_done"] = it + 1
        meta["wall_time_s_total"] = float(meta["wall_time_s_total"]) + dt
        meta["segments"][-1]["end"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        atomic_write_json(meta_p, meta)
        keys = list(dict.fromkeys(k for r in meta["history"] for k in r))
        atomic_write_text(run / "progress.csv", ",".join(keys) + "\n" + "".join(
            ",".join(f"{r[k]:.6g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in keys) + "\n"
            for r in meta["history"]))
        for k, v in rec.items():
            logger.record(k, v)
        logger.dump(it)
    return run


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        run = distill(a, argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"distilled into {run}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
