"""Export a trained run as a shipped policy: ``python -m train.export RUN_DIR --out PREFIX``.

Writes ``PREFIX.zip`` (the model, without optimizer state for a small file),
``PREFIX_vecnormalize.pkl`` (observation statistics) and ``PREFIX.json`` (drive, env id, the
interface env kwargs to evaluate it with and the registered id whose defaults are that
interface, if any, the training command(s), wall time, seed, timesteps, hyperparameters).
``--model`` picks ``final`` (default), ``best`` or a checkpoint step count.

Shipped metadata holds no absolute path (:func:`portable`): a path inside the repository is
written relative to it, one inside the run's log folder as ``logs/...`` (the command then
reproduces the run from the repository root with ``-f logs``), any other as its file name.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import sys
from pathlib import Path

import yaml

from millenv.io import atomic_write_text

from .common import env_slug, plain

#: the repository (the directory holding the ``train`` package)
REPO_ROOT = Path(__file__).resolve().parents[1]
_ABS_PATH = re.compile(r"(?<![\w.~-])/(?:[\w.+@~-]+/)*[\w.+@~-]+")


def _portable_path(path: str, log_root: Path | None) -> str:
    """``path`` if relative; else relative to the repository, ``logs/<relative to log_root>``
    inside ``log_root``, or the file name."""
    if not os.path.isabs(path):
        return path
    p = Path(path).resolve()
    for base, prefix in ((REPO_ROOT, ""), (log_root, "logs")):
        if base is not None and (p == base or base in p.parents):
            rel = p.relative_to(base).as_posix()
            return "/".join(x for x in (prefix, rel if rel != "." else "") if x) or "."
    return p.name


def portable(text: str, log_root: str | os.PathLike | None = None, *, command: bool = False) -> str:
    """``text`` with every absolute path made portable (see the module docstring).

    Parameters
    ----------
    text : str
        A command line (``command=True``: rewritten token by token, including ``--opt=PATH``
        and ``key:PATH`` tokens, then re-quoted) or free text (absolute paths found by pattern).
    log_root : path, optional
        The run's log folder (``-f``), written as ``logs``.
    """
    root = Path(log_root).resolve() if log_root else None
    if not command:
        return _ABS_PATH.sub(lambda m: _portable_path(m.group(0), root), text)
    out = []
    for tok in shlex.split(text):
        m = re.fullmatch(r"([^/=:]+[=:])(/.*)", tok)
        out.append(m.group(1) + _portable_path(m.group(2), root) if m else _portable_path(tok, root))
    return shlex.join(out)


def export(run_dir: str | Path, out_prefix: str | Path, model: str = "final", note: str = "") -> Path:
    """Export ``run_dir``'s model; returns the ``.zip`` path (``ValueError`` on a bad run)."""
    from stable_baselines3 import PPO, SAC
    run = Path(run_dir)
    cfg_p, meta_p = run / "config.yml", run / "run.json"
    if not cfg_p.is_file() or not meta_p.is_file():
        raise ValueError(f"{run} is not a train run directory (config.yml, run.json)")
    cfg = yaml.safe_load(cfg_p.read_text())
    meta = json.loads(meta_p.read_text())
    slug = env_slug(meta["env"])
    if model == "final":
        src, vn = run / f"{slug}.zip", run / "vecnormalize.pkl"
    elif model == "best":
        src, vn = run / "best_model.zip", run / "vecnormalize.pkl"
    else:
        n = int(model)
        src = run / "checkpoints" / f"rl_model_{n}_steps.zip"
        vn = run / "checkpoints" / f"rl_model_vecnormalize_{n}_steps.pkl"
    if not src.is_file():
        raise ValueError(f"model file not found: {src}")
    algo_cls = {"ppo": PPO, "ppo_lag": PPO, "dagger": PPO, "sac": SAC}[meta["algo"]]   # PPOLag and a distilled student save PPO models
    m = algo_cls.load(str(src), device="cpu")
    out = Path(out_prefix)
    out.parent.mkdir(parents=True, exist_ok=True)
    m.save(str(out.with_suffix(".zip")), exclude=["replay_buffer", "rollout_buffer"])
    if vn.is_file():
        shutil.copyfile(vn, out.with_name(out.name + "_vecnormalize.pkl"))
    import gymnasium as gym

    from millenv.envs import interface_env_id
    from millenv.envs.config import INTERFACE_CONFIGS, merge
    env_kwargs = merge(gym.spec(meta["env"]).kwargs if meta["env"] in gym.registry else {},
                       cfg.get("env_kwargs") or {})
    drive = env_kwargs.get("drive") or ("dual" if "DualMotor" in meta["env"] else "traditional")
    interface = {k: v for k, v in env_kwargs.items() if k in INTERFACE_CONFIGS}
    log_root = run.resolve().parents[1]            # {log_folder}/{algo}/{env_slug}_{exp_id}
    commands = [portable(s["command"], log_root, command=True) for s in meta.get("segments", [])]
    info = {"algo": meta["algo"], "env": meta["env"], "drive": drive, "eval_env_kwargs": interface,
            "interface_env_id": interface_env_id({"drive": drive, **interface}),
            "num_timesteps": int(m.num_timesteps), "seed": meta.get("seed"),
            "commands": commands, "command": commands[0] if commands else "",
            "wall_time_s": meta.get("wall_time_s_total"), "torch_threads": meta.get("torch_threads"),
            "n_envs": meta.get("n_envs"), "source": _portable_path(str(src.absolute()), log_root),
            "hyperparams": cfg, "note": portable(note, log_root)}
    atomic_write_text(out.with_suffix(".json"), json.dumps(plain(info), indent=2, sort_keys=True) + "\n")
    return out.with_suffix(".zip")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.export", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--out", required=True, help="output prefix, e.g. agents/policies/Traditional-MRR-v2")
    p.add_argument("--model", default="final", help="final | best | <checkpoint steps>")
    p.add_argument("--note", default="")
    a = p.parse_args(argv)
    try:
        z = export(a.run_dir, a.out, a.model, a.note)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"exported {z} ({z.stat().st_size / 1024:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
