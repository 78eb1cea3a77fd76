"""Seeds x hyperparameter grids of ``python -m train`` as Ray Tune trials.

Example
-------
::

    python -m train.sweep --algo ppo --env millenv/RoboticMilling-Traditional-v0 --seeds 0 1 2 \\
        -params learning_rate:1e-4,3e-4 n_epochs:5,10 -n 1000000 -f logs/sweep --cpus-per-trial 1
    python -m train.sweep -f logs/sweep --resume          # after a Ctrl-C, a crash or a reboot

Every trial is one ordinary run of :func:`train.cli.train` (``python -m train --seed S
-params K:V ... -f DIR/<trial> --exp-id 1 -tb DIR/<trial>/tb -n N``), so each has its own run
folder ``DIR/<trial>/{algo}/{env_slug}_1/`` with ``config.yml``, ``run.json``, checkpoints and
models, and TensorBoard events under ``DIR/<trial>/tb`` (``tensorboard --logdir DIR`` shows every
trial).  Ray Tune schedules the trials (``--cpus-per-trial`` CPUs each, also the trial's torch
threads) and keeps the experiment state in ``DIR/tune``; ``DIR/sweep.json`` holds the sweep's
spec and, at the end, the summary (per trial: params, seed, status, final timesteps, wall time,
error).

``-params`` takes ``key:v1,v2,...`` (values parsed as YAML, commas inside ``[]``, ``{}``, ``()``
or quotes do not split); the trials are the Cartesian product of the lists times ``--seeds``.
Keys with one value apply to every trial.

Where it runs: without ``--address`` (and without ``RAY_ADDRESS``) a private Ray instance on
this machine (``ray.init(address="local")``; a head started by hand is not joined, use
``--address auto`` for that).  ``--address HOST:PORT`` / ``auto`` / ``ray://HOST:10001``, or the
``RAY_ADDRESS`` environment variable, submits to a running cluster; the trials then write to
``DIR`` on the node they run on, so on a multi-node cluster ``DIR`` must be a shared file system
mounted at the same path on every node, and every node needs this project installed in the
same environment.

``--resume`` continues a sweep from ``DIR`` (Tune's experiment restore): finished trials stay
done, errored and unfinished ones run again, each continuing its run from the newest intact
checkpoint (``python -m train --resume``).  The sweep's settings come from ``DIR/sweep.json``.
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import os
import re
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from millenv.io import atomic_write_text

from .cli import (ALGOS, _META_KEYS, _ZOO_ONLY_KEYS, check_cli_args, check_config, env_slug, load_hyperparams,
                  parse_kv, resolve_hyperparams)

__all__ = ["main", "build_parser", "parse_grid", "allowed_hyperparams", "check_params", "check_values", "plan_trials",
           "check_address", "resolve_address", "init_ray", "trial_argv", "run_sweep"]

TUNE_NAME = "tune"                 #: Tune's experiment folder inside DIR
SUMMARY_FILE = "sweep.json"
TRIAL_FILE = "trial.json"          #: per-trial record the trainable writes next to its run folder
CONNECT_TIMEOUT_S = 5.0
HEARTBEAT_S = 10.0                 #: how often a running trial updates its trial.json
#: HTTP/2 client preface and an empty SETTINGS frame (RFC 9113, 3.4 and 6.5)
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 0x4, 0, 0, 0, 0, 0])
#: constructor arguments python -m train sets itself (a -params value would clash with them)
_SET_BY_CLI = ("self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model")
#: the settings of a sweep that --resume reads back from sweep.json (and that must not change)
_SPEC_KEYS = ("algo", "env", "seeds", "params", "n_timesteps", "cpus_per_trial", "env_kwargs", "yaml_file",
              "eval_freq", "eval_episodes", "save_freq")


# ---------------------------------------------------------------------------------- parsing
def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m train.sweep``."""
    p = argparse.ArgumentParser(prog="python -m train.sweep", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", choices=ALGOS, default=None, help="RL algorithm (required unless --resume)")
    p.add_argument("--env", default=None, help="Gymnasium env id (default millenv/RoboticMilling-Traditional-v0)")
    p.add_argument("--seeds", type=int, nargs="*", default=None, metavar="S", help="seeds (integers >= 0)")
    p.add_argument("-params", "--hyperparams", nargs="+", default=None, metavar="K:V1,V2",
                   help="hyperparameter grid: each key with one or more comma-separated YAML values")
    p.add_argument("-n", "--n-timesteps", type=int, default=None, help="total timesteps of each trial")
    p.add_argument("-f", "--log-folder", required=True, help="sweep folder DIR")
    p.add_argument("--address", default=None,
                   help="Ray cluster (HOST:PORT, auto, ray://HOST:PORT); default: RAY_ADDRESS, else local")
    p.add_argument("--cpus-per-trial", type=int, default=None, help="CPUs (and torch threads) per trial (default 1)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in DIR")
    p.add_argument("--env-kwargs", nargs="+", default=None, metavar="K:V", help="env kwargs of every trial")
    p.add_argument("-yaml", "-conf", "--yaml-file", "--conf-file", dest="yaml_file", default=None,
                   help="hyperparameter YAML (default train/hyperparams/{algo}.yml)")
    p.add_argument("--eval-freq", type=int, default=None, help="as python -m train (default 100000)")
    p.add_argument("--eval-episodes", type=int, default=None, help="as python -m train")
    p.add_argument("--save-freq", type=int, default=None, help="as python -m train (default 100000)")
    return p


def _split_top(s: str) -> list[str]:
    """Split at the commas outside brackets and quotes (``[a, b],c`` -> ``["[a, b]", "c"]``)."""
    out, depth, quote, cur = [], 0, "", []
    for ch in s:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur))
    return [v.strip() for v in out]


def parse_grid(items: list[str] | None) -> dict[str, list[str]]:
    """``["lr:1e-4,3e-4", "n_envs:1"]`` -> ``{"lr": ["1e-4", "3e-4"], "n_envs": ["1"]}``.

    The values stay the strings as typed (each trial passes them on as ``-params K:V``); each
    must parse as YAML.

    Raises
    ------
    ValueError
        On an item without ``key:``, an empty value, a value that is not YAML, or a repeated key.
    """
    grid: dict[str, list[str]] = {}
    for item in items or []:
        key, sep, rest = item.partition(":")
        if not sep or not key:
            raise ValueError(f"-params: expected key:v1,v2,..., got {item!r}")
        if key in grid:
            raise ValueError(f"-params: key {key!r} given twice ({grid[key]} and {rest!r}); give one list per key")
        values = _split_top(rest)
        for v in values:
            if v == "":
                raise ValueError(f"-params {key}: empty value in {rest!r}; allowed: comma-separated YAML values")
            try:
                yaml.safe_load(v)
            except yaml.YAMLError as e:
                raise ValueError(f"-params {key}: value {v!r} is not valid YAML ({e.__class__.__name__})") from None
        grid[key] = values
    return grid


def allowed_hyperparams(algo: str, env_id: str, yaml_file: str | None = None) -> set[str]:
    """Keys ``-params`` may set: the YAML entry's, the run settings :mod:`train.cli` reads
    (``_META_KEYS``) and the algorithm's constructor arguments (minus those the CLI sets)."""
    from stable_baselines3 import PPO, SAC

    from .lagrangian import PPOLag
    ctor: set[str] = set()
    for cls in {"ppo": PPO, "sac": SAC, "ppo_lag": PPOLag}[algo].__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        ctor |= {p.name for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break                               # **kwargs: the base class's arguments count too
    keys = set(load_hyperparams(algo, env_id, yaml_file)) | set(_META_KEYS) | (ctor - set(_SET_BY_CLI))
    return keys - set(_ZOO_ONLY_KEYS)


def check_params(algo: str, env_id: str, grid: dict[str, list[str]], yaml_file: str | None = None) -> None:
    """Refuse unknown hyperparameter names (a typo would fail every trial, or silently do nothing).

    Raises
    ------
    ValueError
        Naming the unknown keys and the allowed ones.
    """
    if "n_timesteps" in grid:
        raise ValueError(f"-params n_timesteps:{','.join(grid['n_timesteps'])}: use -n for the trials' length")
    allowed = allowed_hyperparams(algo, env_id, yaml_file)
    unknown = sorted(k for k in grid if k not in allowed)
    if unknown:
        raise ValueError(f"-params: unknown hyperparameter(s) {unknown} for --algo {algo} on {env_id}; "
                         f"allowed: {sorted(allowed)}")


def check_values(algo: str, env_id: str, grid: dict[str, list[str]], env_kwargs: list[str],
                 yaml_file: str | None = None) -> None:
    """Check every grid point as its trial's ``python -m train`` will, before Ray starts: the
    hyperparameters each trial resolves (YAML entry, its ``-params``, ``--env-kwargs``) go
    through :func:`train.cli.check_config` (:func:`train.cli.check_hyperparams` and the env
    kwargs' check), so a bad value fails here and not in every trial after Ray's start-up.

    Raises
    ------
    ValueError
        Naming the parameter and the bad value (and, for a combination, the grid point).
    """
    try:
        env_kv = [parse_kv(kv) for kv in env_kwargs]
    except argparse.ArgumentTypeError as e:
        raise ValueError(f"--env-kwargs: {e}") from None
    keys = list(grid)
    for combo in itertools.product(*(grid[k] for k in keys)):
        point = [(k, yaml.safe_load(v)) for k, v in zip(keys, combo)]
        hp = resolve_hyperparams(algo, env_id, yaml_file, point, env_kv)
        try:
            check_config(algo, env_id, hp)
        except ValueError as e:
            where = f" (grid point {' '.join(f'{k}:{v}' for k, v in zip(keys, combo))})" if len(keys) > 1 else ""
            raise ValueError(f"-params: {e}{where}") from None


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "-", s).strip("-")[:40]


def plan_trials(seeds: list[int], grid: dict[str, list[str]]) -> list[dict[str, Any]]:
    """One entry per (grid point, seed), in a fixed order: ``{"name", "seed", "params"}``.

    The name (also the trial's folder) numbers the trial and shows its seed and the values of
    the keys that vary: ``t001_seed1_learning_rate=1e-4``.
    """
    keys = list(grid)
    varying = [k for k in keys if len(grid[k]) > 1]
    out = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        params = dict(zip(keys, combo))
        for seed in seeds:
            tag = "".join(f"_{_slug(k)}={_slug(params[k])}" for k in varying)
            # the number keeps names unique, so the tag may be cut (file names have a length limit)
            out.append({"name": f"t{len(out):03d}_seed{seed}{tag[:120]}", "seed": seed, "params": params})
    return out


def _check_spec(spec: dict[str, Any]) -> None:
    """All bad-input checks that need no Ray (raised before anything starts)."""
    seeds = spec["seeds"]
    if not seeds:
        raise ValueError(f"--seeds: expected at least one seed, got {seeds!r}; allowed: integers >= 0")
    bad = [s for s in seeds if s < 0]
    if bad:
        raise ValueError(f"--seeds: seeds must be integers >= 0, got {bad}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: repeated seeds in {seeds}; each seed once")
    if spec["cpus_per_trial"] < 1:
        raise ValueError(f"--cpus-per-trial must be an integer >= 1, got {spec['cpus_per_trial']}")
    if spec["n_timesteps"] is not None and spec["n_timesteps"] < 1:
        raise ValueError(f"-n must be an integer >= 1, got {spec['n_timesteps']}")
    check_cli_args(eval_episodes=spec["eval_episodes"])
    check_params(spec["algo"], spec["env"], spec["params"], spec["yaml_file"])
    check_values(spec["algo"], spec["env"], spec["params"], spec["env_kwargs"], spec["yaml_file"])


# ---------------------------------------------------------------------------------- cluster
def resolve_address(address: str | None) -> str | None:
    """``--address``, else ``RAY_ADDRESS``, else None (a private local instance); an address is
    checked with :func:`check_address` first (ConnectionError, ValueError)."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is not None:
        check_address(address)
    return address


def check_address(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Fail fast on a Ray address nothing listens at (``ray.init`` would retry for minutes).

    ``auto`` is looked up the way ``ray.init`` does (the head last started on this machine).

    Raises
    ------
    ConnectionError
        If no TCP connection to the head opens within ``timeout_s``, or the port does not answer
        a gRPC (HTTP/2) handshake within ``timeout_s``.
    ValueError
        If ``address`` is not ``HOST:PORT``, ``auto`` or ``ray://HOST:PORT``.
    """
    target = address
    if address == "auto":
        try:
            from ray._private.services import canonicalize_bootstrap_address
            target = canonicalize_bootstrap_address("auto", None)
        except ConnectionError as e:
            raise ConnectionError(f"--address auto: no running Ray head on this machine ({e}); start one with "
                                  f"`ray start --head --port 6379` or give --address HOST:PORT") from None
        except (ImportError, AttributeError):      # private API moved: let ray.init resolve it
            return
        if target is None:
            raise ConnectionError("--address auto: no running Ray head on this machine; start one with "
                                  "`ray start --head --port 6379` or give --address HOST:PORT")
    hostport = target.split("://", 1)[-1].rstrip("/")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--address {address!r}: expected HOST:PORT, auto or ray://HOST:PORT")
    host = host.strip("[]")
    try:
        conn = socket.create_connection((host, int(port)), timeout=timeout_s)
    except OSError as e:
        raise ConnectionError(f"--address {address}: cannot reach a Ray head at {host}:{port} within "
                              f"{timeout_s:g} s ({e.__class__.__name__}: {e}); start one there with "
                              f"`ray start --head --port {port}` or check the address") from None
    # The head's GCS (and the Ray Client server) speak gRPC: an HTTP/2 server answers the client
    # preface with a SETTINGS frame at once.  A port that accepts and stays silent would keep
    # ray.init retrying for minutes.
    try:
        with conn:
            conn.settimeout(timeout_s)
            conn.sendall(_H2_PREFACE)
            head = conn.recv(9)
    except OSError:
        head = b""
    if len(head) < 4 or head[3] != 0x4:
        raise ConnectionError(f"--address {address}: {host}:{port} accepts connections but does not answer "
                              f"as a Ray head within {timeout_s:g} s (no gRPC handshake); give the port of "
                              f"`ray start --head --port PORT` (6379 by default)")


def init_ray(address: str | None) -> None:
    """Start a private local Ray instance (``address`` None) or connect to a cluster.

    Raises
    ------
    ConnectionError
        If ``address`` accepts connections but no Ray head answers within :data:`CONNECT_TIMEOUT_S`.
    """
    import ray
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None:
        # a private instance: never silently join a head someone started on this machine
        ray.init(address="local", include_dashboard=False)
        return
    # ray.init retries a silent GCS about once a second, 20 times by default; this is its knob
    os.environ.setdefault("RAY_gcs_server_port_wait_time_s", str(int(CONNECT_TIMEOUT_S)))
    try:
        ray.init(address=address)
    except ConnectionError as e:
        raise ConnectionError(f"--address {address}: the port is open but no Ray head let this driver in ({e}); "
                              f"is it the head's GCS port (ray start --head --port PORT)?  If the cluster "
                              f"uses token authentication (ray start's default), set RAY_AUTH_MODE=token and "
                              f"its token (RAY_AUTH_TOKEN, or the file ~/.ray/auth_token)") from None


# ---------------------------------------------------------------------------------- trials
def _run_dir(cfg: dict[str, Any]) -> Path:
    return Path(cfg["log_root"]) / cfg["name"] / cfg["algo"] / f"{env_slug(cfg['env'])}_1"


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _resumable(run_dir: Path) -> bool:
    """Whether the run folder has an intact checkpoint to continue from."""
    from .checkpoints import intact_checkpoints
    if not (run_dir / "config.yml").is_file():
        return False
    hp = yaml.safe_load((run_dir / "config.yml").read_text(encoding="utf-8")) or {}
    ok, _ = intact_checkpoints(run_dir, need_vecnormalize=bool(hp.get("normalize")),
                               need_replay_buffer=(Path(run_dir).parent.name == "sac"))
    return bool(ok)


def trial_argv(cfg: dict[str, Any], resume: bool) -> list[str]:
    """The ``python -m train`` arguments of one trial.

    On ``resume`` the hyperparameters come from the run's saved ``config.yml`` (``python -m
    train --resume`` refuses changes to most of them), so ``-params`` and ``--env-kwargs`` are
    left out.
    """
    root = Path(cfg["log_root"]) / cfg["name"]
    argv = ["--algo", cfg["algo"], "--env", cfg["env"], "--seed", str(cfg["seed"]), "-f", str(root),
            "--exp-id", "1", "-tb", str(root / "tb"), "--n-threads", str(cfg["cpus_per_trial"]), "--no-progress"]
    if cfg.get("n_timesteps") is not None:
        argv += ["-n", str(cfg["n_timesteps"])]
    for opt, key in (("--eval-freq", "eval_freq"), ("--eval-episodes", "eval_episodes"),
                     ("--save-freq", "save_freq"), ("-yaml", "yaml_file")):
        if cfg.get(key) is not None:
            argv += [opt, str(cfg[key])]
    if resume:
        return argv + ["--resume"]
    if cfg.get("env_kwargs"):
        argv += ["--env-kwargs", *cfg["env_kwargs"]]
    if cfg["params"]:
        argv += ["-params", *(f"{k}:{v}" for k, v in cfg["params"].items())]
    return argv


def _trainable(config: dict[str, Any], trials: dict[str, dict[str, Any]]) -> None:
    """Ray Tune function trainable: one :func:`train.cli.train` run, continued if its folder
    already holds a checkpoint; keeps ``DIR/<trial>/trial.json`` up to date and reports the
    outcome.

    ``config["trial"]`` is the trial's name (Tune's search space is the list of names, so its
    progress table stays readable); ``trials`` maps names to the trial settings.
    """
    import threading

    from ray import tune

    from .cli import parse_args, train
    cfg = trials[config["trial"]]
    run_dir = _run_dir(cfg)
    record_path = run_dir.parents[1] / TRIAL_FILE
    prev = _read_json(record_path)
    meta = _read_json(run_dir / "run.json")
    done = meta.get("status") == "finished" and (cfg.get("n_timesteps") is None
                                                 or meta.get("num_timesteps", 0) >= cfg["n_timesteps"])
    t0 = time.time()
    state = {"status": "running", "error": None}

    def write() -> dict[str, Any]:
        rec = {"name": cfg["name"], "seed": cfg["seed"], "params": cfg["params"], **state,
               "timesteps": int(_read_json(run_dir / "run.json").get("num_timesteps", 0)),
               "run_dir": str(run_dir), "attempts": int(prev.get("attempts", 0)) + (0 if done else 1),
               "wall_time_s": round(float(prev.get("wall_time_s", 0.0)) + time.time() - t0, 1)}
        atomic_write_text(record_path, json.dumps(rec, indent=2, sort_keys=True) + "\n")
        return rec

    # a heartbeat, so that the wall time of an attempt killed with its worker is not lost
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(HEARTBEAT_S):
            write()
    write()
    threading.Thread(target=beat, daemon=True, name="trial-heartbeat").start()
    try:
        if not done:
            resume = run_dir.is_dir() and _resumable(run_dir)
            if run_dir.is_dir() and not resume:     # killed before its first checkpoint: start over
                shutil.rmtree(run_dir)
            argv = trial_argv(cfg, resume)
            print("python -m train " + " ".join(argv), file=sys.stderr)
            args = parse_args(argv)
            args._argv = argv
            try:
                train(args)
            except SystemExit as e:               # the CLI's "error: ..." exits: a failed trial
                raise RuntimeError(str(e.code)) from None
            meta = _read_json(run_dir / "run.json")
            if meta.get("status") != "finished":
                raise RuntimeError(f"run {meta.get('status', 'stopped')} at {meta.get('num_timesteps')} timesteps")
        state["status"] = "finished"
    except BaseException as e:
        state.update(status="failed", error=f"{type(e).__name__}: {e}")
        raise
    finally:
        stop.set()
        rec = write()
    tune.report({"timesteps": rec["timesteps"], "trial_wall_time_s": rec["wall_time_s"], "run_dir": rec["run_dir"]})


def _trial_name(trial: Any) -> str:
    """Tune's trial name and folder name: the planned name (``t000_seed0...``)."""
    return trial.config["trial"]


# ---------------------------------------------------------------------------------- sweep
def _spec_from_args(a: argparse.Namespace) -> dict[str, Any]:
    """The sweep's settings from the command line (what ``sweep.json`` records as ``spec``)."""
    return {"algo": a.algo, "env": a.env or "millenv/RoboticMilling-Traditional-v0",
            "seeds": list(a.seeds) if a.seeds is not None else [], "params": parse_grid(a.hyperparams),
            "n_timesteps": a.n_timesteps, "cpus_per_trial": 1 if a.cpus_per_trial is None else a.cpus_per_trial,
            "env_kwargs": list(a.env_kwargs or []),
            # absolute: a trial runs in Tune's trial folder
            "yaml_file": str(Path(a.yaml_file).resolve()) if a.yaml_file else None, "eval_freq": a.eval_freq,
            "eval_episodes": a.eval_episodes, "save_freq": a.save_freq}


def _spec_for_resume(a: argparse.Namespace, root: Path) -> dict[str, Any]:
    """The saved spec; options given again must agree with it."""
    saved = _read_json(root / SUMMARY_FILE).get("spec")
    if not saved:
        raise ValueError(f"--resume: {root / SUMMARY_FILE} has no sweep spec; is -f {root} a sweep folder?")
    given = _spec_from_args(a)
    explicit = {"algo": a.algo, "env": a.env, "seeds": a.seeds, "params": a.hyperparams,
                "n_timesteps": a.n_timesteps, "cpus_per_trial": a.cpus_per_trial, "env_kwargs": a.env_kwargs,
                "yaml_file": a.yaml_file, "eval_freq": a.eval_freq, "eval_episodes": a.eval_episodes,
                "save_freq": a.save_freq}
    changed = {k: (saved.get(k), given[k]) for k, v in explicit.items()
               if v is not None and given[k] != saved.get(k)}
    if changed:
        raise ValueError(f"--resume: the sweep in {root} was started with other settings "
                         f"({', '.join(f'{k}: {o!r} -> {n!r}' for k, (o, n) in changed.items())}); "
                         f"resume it without them or start a new sweep in another -f folder")
    return saved


def _summary(root: Path, plan: list[dict[str, Any]], results: Any) -> list[dict[str, Any]]:
    """Per trial: params, seed, status, final timesteps, wall time, error, run folder."""
    errors, seen = {}, set()
    for r in results or []:
        name = (r.config or {}).get("trial") or Path(r.path or "").name   # no config: never started
        seen.add(name)
        if r.error is not None:
            errors[name] = str(r.error).strip().splitlines()[-1][:500]
    rows = []
    for t in plan:
        rec = _read_json(root / t["name"] / TRIAL_FILE)
        if t["name"] in errors or rec.get("status") == "failed":
            status = "failed"
        elif rec.get("status") == "finished":
            status = "finished"
        else:
            status = "interrupted" if rec or t["name"] in seen else "pending"
        rows.append({"name": t["name"], "seed": t["seed"],
                     "params": {k: yaml.safe_load(v) for k, v in t["params"].items()}, "status": status,
                     "timesteps": rec.get("timesteps", 0), "wall_time_s": rec.get("wall_time_s"),
                     "error": (rec.get("error") or errors.get(t["name"])) if status == "failed" else None,
                     "run_dir": rec.get("run_dir")})
    return rows


def _print_summary(rows: list[dict[str, Any]]) -> None:
    print(f"{'trial':<40} {'seed':>4} {'status':<11} {'timesteps':>10} {'wall_s':>8}  params")
    for r in rows:
        wall = "-" if r["wall_time_s"] is None else f"{r['wall_time_s']:.1f}"
        print(f"{r['name'][:40]:<40} {r['seed']:>4} {r['status']:<11} {r['timesteps']:>10} {wall:>8}  "
              f"{' '.join(f'{k}:{v}' for k, v in r['params'].items())}")
        if r["error"]:
            print(f"    error: {r['error']}")


def run_sweep(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Run (or ``--resume``) the sweep; returns the summary rows (also in ``DIR/sweep.json``).

    Every bad-input check runs before Ray starts and before ``DIR`` is written.

    Raises
    ------
    ValueError
        Bad seeds, an unknown hyperparameter, too few CPUs on the cluster, nothing to resume.
    ConnectionError
        ``--address`` (or ``RAY_ADDRESS``) unreachable within :data:`CONNECT_TIMEOUT_S`.
    """
    root = Path(args.log_folder).resolve()
    if args.resume:
        spec = _spec_for_resume(args, root)
    else:
        if args.algo is None:
            raise ValueError(f"--algo is required for a new sweep; allowed: {list(ALGOS)}")
        spec = _spec_from_args(args)
        if (root / SUMMARY_FILE).exists() or (root / TUNE_NAME).exists():
            raise ValueError(f"-f {root}: a sweep exists there; add --resume to continue it or choose another folder")
    _check_spec(spec)
    address = resolve_address(args.address)

    import ray
    from ray import tune
    tune_dir = root / TUNE_NAME
    if args.resume and not tune.Tuner.can_restore(str(tune_dir)):
        raise ValueError(f"--resume: no Ray Tune experiment to restore in {tune_dir} (the sweep stopped "
                         f"before its first trial started); remove {root} and start the sweep again")
    plan = plan_trials(spec["seeds"], spec["params"])
    configs = [{**{k: spec[k] for k in _SPEC_KEYS if k not in ("seeds", "params")}, **t,
                "log_root": str(root)} for t in plan]
    init_ray(address)
    cpus = ray.cluster_resources().get("CPU", 0)
    if cpus < spec["cpus_per_trial"]:         # no trial could ever be placed: Tune would wait forever
        ray.shutdown()
        raise ValueError(f"--cpus-per-trial {spec['cpus_per_trial']}: the Ray cluster has {cpus:g} CPUs; "
                         f"allowed: 1..{int(cpus)}")
    results = None
    t0 = time.time()
    try:
        trainable = tune.with_resources(tune.with_parameters(_trainable, trials={c["name"]: c for c in configs}),
                                        {"cpu": spec["cpus_per_trial"]})
        if not args.resume:
            atomic_write_text(root / SUMMARY_FILE, json.dumps(
                {"spec": spec, "trials": _summary(root, plan, None)}, indent=2) + "\n")
            tuner = tune.Tuner(
                trainable, param_space={"trial": tune.grid_search([c["name"] for c in configs])},
                tune_config=tune.TuneConfig(trial_name_creator=_trial_name, trial_dirname_creator=_trial_name),
                run_config=tune.RunConfig(name=TUNE_NAME, storage_path=str(root), verbose=1,
                                          failure_config=tune.FailureConfig(max_failures=0)))
        else:
            tuner = tune.Tuner.restore(str(tune_dir), trainable, resume_unfinished=True,
                                       resume_errored=True, restart_errored=False)
        results = tuner.fit()
    finally:
        rows = _summary(root, plan, results)
        atomic_write_text(root / SUMMARY_FILE, json.dumps(
            {"spec": spec, "trials": rows, "wall_time_s": round(time.time() - t0, 1),
             "address": address or "local"}, indent=2) + "\n")
        ray.shutdown()
    _print_summary(rows)
    if any(r["status"] in ("interrupted", "pending") for r in rows):
        print(f"sweep incomplete; continue it with: python -m train.sweep -f {args.log_folder} --resume")
    print(f"summary: {root / SUMMARY_FILE}")
    return rows


def main(argv: list[str] | None = None) -> int:
    """Entry point; 0 if every trial finished, 1 if some did not, 2 on bad input."""
    args = build_parser().parse_args(argv)
    try:
        rows = run_sweep(args)
    except (ValueError, ConnectionError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0 if all(r["status"] == "finished" for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
