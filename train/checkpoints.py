"""Training artefacts that survive a kill: atomic saves, checkpoint integrity, the newest intact
checkpoint for ``--resume``.

Every model zip, VecNormalize pickle and replay buffer is written to a temporary file in the
same folder and renamed onto its name (``os.replace`` is atomic on POSIX), so a reader sees the
old file or the new one, never half of one.  ``--resume`` verifies a checkpoint before it uses
it (the zip's CRCs and its ``data`` and ``policy.pth`` members; the pickles unpickle to the
right class, and the VecNormalize statistics are finite, bounded and of the env's observation
shape: :func:`vecnormalize_problem`) and falls back to the newest intact one.

RL Zoo's ``rl_zoo3.enjoy --load-checkpoint N`` / ``--load-last-checkpoint`` look for
``rl_model_{N}_steps.zip`` in the run folder itself, and read the statistics from
``{run}/{env_slug}/vecnormalize.pkl``; :class:`AtomicCheckpointCallback` can mirror every
checkpoint there (hard links into ``checkpoints/``, which stays the one ``--resume`` reads) and
keep those statistics at the newest checkpoint's.
"""

from __future__ import annotations

import math
import os
import pickle
import re
import shutil
import zipfile
from pathlib import Path
from typing import Any, Callable

from stable_baselines3.common.callbacks import BaseCallback

from millenv.io import atomic_write

__all__ = ["MAX_ABS_MEAN", "MAX_VAR", "AtomicCheckpointCallback", "SaveBestWithStats", "atomic_save",
           "checkpoint_files", "checkpoint_intact", "intact_checkpoints", "mirror_file", "replay_buffer_problem",
           "save_model", "save_replay_buffer", "save_vecnormalize", "vecnormalize_problem"]

#: Bounds of sane running statistics (observations and returns): far beyond anything these envs
#: produce, far below where the running-variance update overflows (a mean of 1.78e307 turns the
#: variance into inf at the next update).
MAX_ABS_MEAN = 1e6
MAX_VAR = 1e12


def atomic_save(path: str | os.PathLike, writer: Callable[[str], None]) -> Path:
    """``writer(tmp)`` writes the file, which is then renamed onto ``path``
    (:func:`millenv.io.atomic_write`: the temporary name keeps the suffix, as SB3 appends
    ``.zip``/``.pkl`` to names without one)."""
    atomic_write(path, writer)
    return Path(path)


def save_model(model: Any, path: str | os.PathLike) -> Path:
    return atomic_save(path, model.save)


def save_vecnormalize(venv: Any, path: str | os.PathLike) -> Path:
    return atomic_save(path, venv.save)


def save_replay_buffer(model: Any, path: str | os.PathLike) -> Path:
    return atomic_save(path, model.save_replay_buffer)


def mirror_file(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Make ``dst`` the same file as ``src``, atomically.

    Parameters
    ----------
    src : path
        An existing file.
    dst : path
        Where it should also appear (replaced if it exists).

    Returns
    -------
    Path
        ``dst``: a hard link to ``src`` (no second copy on disk), or a copy where the file
        system has no hard links; a reader sees the old ``dst`` or the new one, never half.
    """
    def writer(tmp: str) -> None:
        os.unlink(tmp)                   # mkstemp's placeholder: os.link needs a free name
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
    return atomic_save(dst, writer)


def checkpoint_files(ck_dir: Path, n: int) -> dict[str, Path]:
    """The files of the checkpoint at ``n`` steps (SB3's CheckpointCallback names)."""
    return {"model": ck_dir / f"rl_model_{n}_steps.zip",
            "vecnormalize": ck_dir / f"rl_model_vecnormalize_{n}_steps.pkl",
            "replay_buffer": ck_dir / f"rl_model_replay_buffer_{n}_steps.pkl"}


def _zip_ok(path: Path) -> str | None:
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            if not {"data", "policy.pth"} <= names:
                return f"{path.name} lacks {sorted({'data', 'policy.pth'} - names)}"
            bad = z.testzip()
            if bad is not None:
                return f"{path.name}: corrupt member {bad}"
    except (OSError, zipfile.BadZipFile, EOFError) as e:
        return f"{path.name}: {e}"
    return None


def _rms_problem(rms: Any, shape: tuple) -> str | None:
    """What is wrong with one RunningMeanStd (``mean``, ``var``, ``count``) of the shape
    ``shape``, or None."""
    import numpy as np
    try:
        mean = np.asarray(rms.mean, dtype=np.float64)
        var = np.asarray(rms.var, dtype=np.float64)
        count = float(rms.count)
    except (AttributeError, TypeError, ValueError) as e:
        return f"not running statistics ({type(e).__name__}: {e})"
    for name, a in (("mean", mean), ("var", var)):
        if a.shape != tuple(shape):
            return f"{name} has the shape {a.shape}, the observations {tuple(shape)}"
        if not np.isfinite(a).all():
            return f"{name} is not finite ({a[~np.isfinite(a)][0]})"
    if mean.size and np.abs(mean).max() > MAX_ABS_MEAN:
        return f"|mean| reaches {np.abs(mean).max():.3g}, beyond {MAX_ABS_MEAN:g}"
    if var.size and not (var > 0).all():
        return f"var must be > 0, holds {var.min():.3g}"
    if var.size and var.max() > MAX_VAR:
        return f"var reaches {var.max():.3g}, beyond {MAX_VAR:g}"
    if not (math.isfinite(count) and count > 0):
        return f"count must be finite and > 0, got {count}"
    return None


def vecnormalize_problem(obj: Any, obs_space: Any = None) -> str | None:
    """What is wrong with an unpickled VecNormalize, or None.

    Parameters
    ----------
    obj : object
        What the statistics pickle held.
    obs_space : gymnasium.Space, optional
        The observation space of the env the statistics will normalise (default: the space
        pickled with them).

    Returns
    -------
    str or None
        Why the statistics cannot be used: not a VecNormalize, another observation shape, or
        running statistics (observations and returns) that are not finite, have a variance
        <= 0, or exceed :data:`MAX_ABS_MEAN` / :data:`MAX_VAR`.
    """
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecNormalize
    if not isinstance(obj, VecNormalize):
        return f"holds a {type(obj).__name__}, not a VecNormalize"
    saved = getattr(obj, "observation_space", None)
    space = saved if obs_space is None else obs_space
    if obs_space is not None and getattr(saved, "shape", None) != getattr(obs_space, "shape", None):
        return f"its observation shape {getattr(saved, 'shape', None)} is not the env's {obs_space.shape}"
    stats: dict[str, tuple[Any, tuple]] = {"ret_rms": (getattr(obj, "ret_rms", None), ())}
    if getattr(obj, "norm_obs", False):
        rms = getattr(obj, "obs_rms", None)
        if isinstance(space, spaces.Dict):
            if not isinstance(rms, dict):
                return f"obs_rms holds a {type(rms).__name__}, the env's observations are a Dict"
            for key, r in rms.items():
                if key not in space.spaces:
                    return f"obs_rms[{key!r}]: the env's observations have no key {key!r}"
                stats[f"obs_rms[{key!r}]"] = (r, space[key].shape)
        else:
            stats["obs_rms"] = (rms, getattr(space, "shape", ()))
    for name, (rms, shape) in stats.items():
        err = _rms_problem(rms, shape)
        if err:
            return f"{name}: {err}"
    return None


def replay_buffer_problem(obj: Any, obs_space: Any = None) -> str | None:
    """What is wrong with an unpickled replay buffer (not a ReplayBuffer, or another
    observation shape than ``obs_space``'s), or None."""
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.preprocessing import get_obs_shape
    if not isinstance(obj, ReplayBuffer):
        return f"holds a {type(obj).__name__}, not a ReplayBuffer"
    if obs_space is not None and getattr(obj, "obs_shape", None) != get_obs_shape(obs_space):
        return f"its observation shape {getattr(obj, 'obs_shape', None)} is not the env's {get_obs_shape(obs_space)}"
    return None


def _pkl_problem(path: Path, check: Callable[[Any, Any], str | None], obs_space: Any) -> str | None:
    """What is wrong with the pickle at ``path``: it does not unpickle, or ``check`` of what it
    holds says why it cannot be used."""
    try:
        with open(path, "rb") as f:
            obj = pickle.load(f)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means damaged
        return f"{path.name}: {type(e).__name__}: {e}"
    err = check(obj, obs_space)
    return f"{path.name}: {err}" if err else None


def checkpoint_intact(ck_dir: Path, n: int, *, need_vecnormalize: bool, need_replay_buffer: bool,
                      obs_space: Any = None) -> str | None:
    """``None`` if the checkpoint at ``n`` steps is intact, else what is wrong with it.

    Parameters
    ----------
    ck_dir : Path
        The checkpoint folder.
    n : int
        The checkpoint's step count.
    need_vecnormalize, need_replay_buffer : bool
        Whether the statistics / the replay buffer belong to the checkpoint (then they must
        exist and pass :func:`vecnormalize_problem` / :func:`replay_buffer_problem`).
    obs_space : gymnasium.Space, optional
        The observation space of the env the run continues in; checked against the pickles'.
    """
    f = checkpoint_files(ck_dir, n)
    if not f["model"].is_file():
        return f"{f['model'].name} is missing"
    err = _zip_ok(f["model"])
    if err:
        return err
    for key, need, check in (("vecnormalize", need_vecnormalize, vecnormalize_problem),
                             ("replay_buffer", need_replay_buffer, replay_buffer_problem)):
        if need:
            if not f[key].is_file():
                return f"{f[key].name} is missing"
            err = _pkl_problem(f[key], check, obs_space)
            if err:
                return err
    return None


def intact_checkpoints(run_dir: str | os.PathLike, *, need_vecnormalize: bool,
                       need_replay_buffer: bool = False, obs_space: Any = None) -> tuple[list[int], dict[int, str]]:
    """Step counts of the run's checkpoints, newest first, split into intact ones and damaged
    ones (with the reason); ``obs_space`` as in :func:`checkpoint_intact`."""
    ck_dir = Path(run_dir) / "checkpoints"
    steps = []
    if ck_dir.is_dir():
        for p in ck_dir.glob("rl_model_*_steps.zip"):
            m = re.fullmatch(r"rl_model_(\d+)_steps\.zip", p.name)
            if m:
                steps.append(int(m.group(1)))
    ok, bad = [], {}
    for n in sorted(steps, reverse=True):
        err = checkpoint_intact(ck_dir, n, need_vecnormalize=need_vecnormalize,
                                need_replay_buffer=need_replay_buffer, obs_space=obs_space)
        if err is None:
            ok.append(n)
        else:
            bad[n] = err
    return ok, bad


class AtomicCheckpointCallback(BaseCallback):
    """Save a checkpoint every ``save_freq`` calls, each file written atomically (SB3's
    CheckpointCallback writes in place: a kill mid-write leaves a truncated zip).

    Parameters
    ----------
    save_freq : int
        Calls (vector steps) between checkpoints.
    save_path : path
        The checkpoint folder (``{run}/checkpoints``).
    save_vecnormalize, save_replay_buffer : bool
        Also save the VecNormalize statistics / the replay buffer with each checkpoint.
    mirror_dir : path, optional
        Where RL Zoo's ``enjoy --load-checkpoint`` looks (the run folder): each checkpoint's
        model and statistics also appear there (:func:`mirror_file`).
    zoo_stats_dir : path, optional
        RL Zoo's ``{run}/{env_slug}``: its ``vecnormalize.pkl``, which ``enjoy`` applies to any
        model it loads, is kept at the newest checkpoint's statistics (the final save of a
        finished run overwrites it with the same), so a run stopped early replays too.
    verbose : int
    """

    def __init__(self, save_freq: int, save_path: str | os.PathLike, *, save_vecnormalize: bool,
                 save_replay_buffer: bool, mirror_dir: str | os.PathLike | None = None,
                 zoo_stats_dir: str | os.PathLike | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.save_freq = int(save_freq)
        self.save_path = Path(save_path)
        self.save_vecnormalize = bool(save_vecnormalize)
        self.save_replay_buffer = bool(save_replay_buffer)
        self.mirror_dir = None if mirror_dir is None else Path(mirror_dir)
        self.zoo_stats_dir = None if zoo_stats_dir is None else Path(zoo_stats_dir)

    def save_now(self) -> Path:
        """Save the checkpoint at the model's ``num_timesteps``; returns the model file."""
        f = checkpoint_files(self.save_path, int(self.model.num_timesteps))
        # the statistics first: a model file whose companions are missing is not picked on resume
        venv = self.model.get_vec_normalize_env() if self.save_vecnormalize else None
        if venv is not None:
            save_vecnormalize(venv, f["vecnormalize"])
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            save_replay_buffer(self.model, f["replay_buffer"])
        model = save_model(self.model, f["model"])
        if self.mirror_dir is not None:       # statistics first again, for the same reason
            if venv is not None:
                mirror_file(f["vecnormalize"], self.mirror_dir / f["vecnormalize"].name)
            mirror_file(model, self.mirror_dir / model.name)
        if self.zoo_stats_dir is not None and venv is not None:
            # a fresh file, not a link: nothing written there can reach the checkpoint's own
            save_vecnormalize(venv, self.zoo_stats_dir / "vecnormalize.pkl")
        return model

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            p = self.save_now()
            if self.verbose:
                print(f"saved checkpoint {p}")
        return True


class SaveBestWithStats(BaseCallback):
    """``callback_on_new_best`` of the evaluation: ``best_model.zip`` with the observation
    statistics of that moment beside it (``best_model_vecnormalize.pkl``, which
    :func:`agents.sb3.find_vecnormalize` prefers), both written atomically."""

    def __init__(self, run_dir: str | os.PathLike, normalize: bool):
        super().__init__(0)
        self.run_dir = Path(run_dir)
        self.normalize = bool(normalize)

    def _on_step(self) -> bool:
        if self.normalize and self.model.get_vec_normalize_env() is not None:
            save_vecnormalize(self.model.get_vec_normalize_env(), self.run_dir / "best_model_vecnormalize.pkl")
        save_model(self.model, self.run_dir / "best_model.zip")
        return True
