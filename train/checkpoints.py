"""Training artefacts that survive a kill: atomic saves, checkpoint integrity, the newest intact
checkpoint for ``--resume``.

Every model zip, VecNormalize pickle and replay buffer is written to a temporary file in the
same folder and renamed onto its name (``os.replace`` is atomic on POSIX), so a reader sees the
old file or the new one, never half of one.  ``--resume`` verifies a checkpoint before it uses
it (the zip's CRCs and its ``data`` and ``policy.pth`` members; the pickles unpickle) and falls
back to the newest intact one.
"""

from __future__ import annotations

import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any, Callable

from stable_baselines3.common.callbacks import BaseCallback

from millenv.io import atomic_write

__all__ = ["atomic_save", "save_model", "save_vecnormalize", "save_replay_buffer", "checkpoint_files",
           "checkpoint_intact", "intact_checkpoints", "AtomicCheckpointCallback", "SaveBestWithStats"]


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


def _pkl_ok(path: Path) -> str | None:
    try:
        with open(path, "rb") as f:
            pickle.load(f)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means damaged
        return f"{path.name}: {type(e).__name__}: {e}"
    return None


def checkpoint_intact(ck_dir: Path, n: int, *, need_vecnormalize: bool, need_replay_buffer: bool) -> str | None:
    """``None`` if the checkpoint at ``n`` steps is intact, else what is wrong with it."""
    f = checkpoint_files(ck_dir, n)
    if not f["model"].is_file():
        return f"{f['model'].name} is missing"
    err = _zip_ok(f["model"])
    if err:
        return err
    for key, need in (("vecnormalize", need_vecnormalize), ("replay_buffer", need_replay_buffer)):
        if need:
            if not f[key].is_file():
                return f"{f[key].name} is missing"
            err = _pkl_ok(f[key])
            if err:
                return err
    return None


def intact_checkpoints(run_dir: str | os.PathLike, *, need_vecnormalize: bool,
                       need_replay_buffer: bool = False) -> tuple[list[int], dict[int, str]]:
    """Step counts of the run's checkpoints, newest first, split into intact ones and damaged
    ones (with the reason)."""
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
                                need_replay_buffer=need_replay_buffer)
        if err is None:
            ok.append(n)
        else:
            bad[n] = err
    return ok, bad


class AtomicCheckpointCallback(BaseCallback):
    """Save a checkpoint every ``save_freq`` calls, each file written atomically (SB3's
    CheckpointCallback writes in place: a kill mid-write leaves a truncated zip)."""

    def __init__(self, save_freq: int, save_path: str | os.PathLike, *, save_vecnormalize: bool,
                 save_replay_buffer: bool, verbose: int = 0):
        super().__init__(verbose)
        self.save_freq = int(save_freq)
        self.save_path = Path(save_path)
        self.save_vecnormalize = bool(save_vecnormalize)
        self.save_replay_buffer = bool(save_replay_buffer)

    def save_now(self) -> Path:
        f = checkpoint_files(self.save_path, int(self.model.num_timesteps))
        # the statistics first: a model file whose companions are missing is not picked on resume
        if self.save_vecnormalize and self.model.get_vec_normalize_env() is not None:
            save_vecnormalize(self.model.get_vec_normalize_env(), f["vecnormalize"])
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            save_replay_buffer(self.model, f["replay_buffer"])
        return save_model(self.model, f["model"])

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
