"""The shipped policies' first steps on fixed workpieces, as exact floats: what a refactor must
leave bit for bit (``tests/data/golden_rollouts.json``, written by ``python -m tests.golden``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

GOLDEN = Path(__file__).parent / "data" / "golden_rollouts.json"
STEPS = 200
#: task id -> (reset seed, reset options): a random stock for every task
CASES = {
    "millenv/RoboticMilling-Traditional-MRR-v2": (11, {"workpiece": "random"}),
    "millenv/RoboticMilling-Traditional-Realistic-v2": (12, None),
    "millenv/RoboticMilling-DualMotor-Realistic-v1": (13, None),
}


def rollout(task_id: str, steps: int = STEPS) -> dict[str, list[str]]:
    """The shipped controller's first ``steps`` actions, feeds, rewards and costs on the task's
    case (:data:`CASES`), each as ``float.hex``."""
    import numpy as np
    from agents import load_policy
    seed, options = CASES[task_id]
    pol = load_policy(task_id)
    env = pol.make_env()
    ctrl = pol.controller(env)
    obs, _ = env.reset(seed=seed, options=options)
    out: dict[str, list[str]] = {"action": [], "feed_mm_s": [], "reward": [], "cost": []}
    for _ in range(steps):
        a, _ = ctrl.predict(obs, deterministic=True)
        obs, r, term, trunc, info = env.step(a)
        out["action"].append(float(np.asarray(a).reshape(-1)[0]).hex())
        out["feed_mm_s"].append(float(info["feed_mm_s"]).hex())
        out["reward"].append(float(r).hex())
        out["cost"].append(float(info["cost"]).hex())
        if term or trunc:
            break
    env.close()
    return out


def main() -> int:
    import subprocess
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    data = {"command": "python -m tests.golden", "commit": commit,
            "rollouts": {tid: rollout(tid) for tid in CASES}}
    GOLDEN.write_text(json.dumps(data, indent=1) + "\n")
    counts = ", ".join(f"{k} {len(v['action'])} steps" for k, v in data["rollouts"].items())
    print(f"{GOLDEN}: {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
