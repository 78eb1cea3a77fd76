"""The hyperparameter recipes (``train/hyperparams/*.yml``): the MRR-v2 recipes name its interface,
hold only RL Zoo keys and each is the one before with one change; the realistic recipes differ from
the first sensor-only recipe in their domain randomisation or their reward only."""

from __future__ import annotations

import gymnasium as gym
import pytest
import yaml

import millenv  # noqa: F401  (registers the ids)
from millenv.envs import MRR_TASK, REALISTIC_TASKS

V2 = "millenv/RoboticMilling-Traditional-MRR-v2"


def _recipe(name: str) -> dict:
    """The YAML table of ``train/hyperparams/<name>`` (of ppo.yml: its MRR-v2 entry alone, the shipped recipe)."""
    from pathlib import Path
    table = yaml.safe_load((Path(__file__).resolve().parents[2] / "train" / "hyperparams" / name).read_text())
    if name == "ppo.yml":
        table = {V2: table[V2], "train": {V2: table["train"][V2]}}
    return table


def _gap_shaping(table: dict) -> dict:
    """The kwargs of the MRR-v2 entry's DeviationGapShaping wrapper (the table's own dict)."""
    return [w for w in table[V2]["env_wrapper"] if "train.wrappers.DeviationGapShaping" in w][0][
        "train.wrappers.DeviationGapShaping"]


@pytest.mark.parametrize("recipe", ["ppo_iso.yml", "ppo_iso_hold.yml", "ppo_iso_zv.yml", "ppo.yml"])
def test_recipe_yaml_names_the_v2_interface_and_holds_only_rl_zoo_keys(recipe):
    from stable_baselines3 import PPO

    from train.zoo import PROJECT_SECTION, zoo_unknown_keys
    table = _recipe(recipe)
    assert V2 in table and V2 in gym.registry
    assert all(zoo_unknown_keys(e, PPO) == [] for k, e in table.items() if k != PROJECT_SECTION)
    assert _gap_shaping(table)["target"] == (0.9875 if recipe == "ppo.yml" else 0.985)
    # the hold recipe is ppo_iso.yml with the hold and half the steps, nothing else
    if recipe == "ppo_iso_hold.yml":
        base = _recipe("ppo_iso.yml")
        assert table[V2]["env_kwargs"]["action"].pop("mrr_hold_on_change") == 0.05 and table[V2].pop("n_timesteps") == 2e6
        assert base[V2]["env_kwargs"]["action"].pop("mrr_hold_on_change") is None   # ppo_iso.yml undoes MRR-v2's hold
        base[V2].pop("n_timesteps")
        assert table == base
    # the ZV recipe is the hold recipe with the shaper and the settle hold, nothing else; its
    # shaper is the nominal model's dominant mode
    if recipe == "ppo_iso_zv.yml":
        from millenv.sim.linear import LinearModel
        base = _recipe("ppo_iso_hold.yml")
        kw, kb = table[V2]["env_kwargs"]["action"], base[V2]["env_kwargs"]["action"]
        period, zeta = LinearModel("traditional").dominant_mode()
        assert kw.pop("feed_zv_period_s") == pytest.approx(period, abs=1e-4)
        assert kw.pop("feed_zv_damping") == pytest.approx(zeta, abs=1e-3)
        assert kw.pop("mrr_hold_settle_intervals") == 1
        assert (kb.pop("feed_zv_period_s"), kb.pop("feed_zv_damping"), kb.pop("mrr_hold_settle_intervals")) == (0, 0, 0)
        assert table == base
    # the shipped recipe is the ZV recipe with the shaping target 0.9875 (asserted above), nothing else:
    # the ZV recipe's env_kwargs are MRR-v2's registered kwargs, which the shipped recipe leaves to the id
    if recipe == "ppo.yml":
        base = _recipe("ppo_iso_zv.yml")
        _gap_shaping(table).pop("target")
        _gap_shaping(base).pop("target")
        assert all(MRR_TASK[c][k] == v for c, d in base[V2].pop("env_kwargs").items() for k, v in d.items())
        assert table == base


def test_randomised_recipe_is_the_shipped_one_plus_domain_randomisation():
    """train/hyperparams/ppo_realistic_dr.yml differs from ppo_realistic_sensors.yml (the first
    sensor-only recipe) by the domain-randomisation ranges only, and each range is valid."""
    from train.cli import HYPERPARAMS_DIR, load_hyperparams
    for env_id in REALISTIC_TASKS:
        v2 = load_hyperparams("ppo", env_id, HYPERPARAMS_DIR / "ppo_realistic_sensors.yml")
        v3 = load_hyperparams("ppo", env_id, HYPERPARAMS_DIR / "ppo_realistic_dr.yml")
        dr = v3["env_kwargs"].pop("domain_randomization")
        assert "domain_randomization" not in v2["env_kwargs"] and v3 == v2
        env = gym.make(env_id, domain_randomization=dr)
        assert set(env.reset(seed=0)[1]["domain"]) == {"k_f_scale", "backlash_scale", "gear_stiffness_scale",
                                                        "reach_offset_m"}
        env.close()


def test_request_recipe_differs_from_the_realistic_recipe_only_in_its_reward():
    """``ppo.yml``'s realistic entries (the shipped request recipe, behind the safety filter) are
    ``ppo_realistic_sensors.yml``'s (the first sensor-only recipe) with the light violation
    weights (the task id's own) and the gap shaping at delta_ADM, nothing else."""
    import yaml

    from millenv.envs import SHIPPED_REWARD
    from train.cli import HYPERPARAMS_DIR
    base, req = (yaml.safe_load((HYPERPARAMS_DIR / n).read_text()) for n in ("ppo_realistic_sensors.yml", "ppo.yml"))
    assert set(base) - {"train"} == set(REALISTIC_TASKS) <= set(req)
    for task in REALISTIC_TASKS:
        a, b = dict(base[task]), dict(req[task])
        assert "env_kwargs" not in b and gym.spec(task).kwargs["reward"] == SHIPPED_REWARD
        assert a.pop("env_kwargs") == {"reward": {"w_mrr": 40.0, "w_violation": 10.0, "w_excess": 20.0}}
        wa, wb = a.pop("env_wrapper"), b.pop("env_wrapper")
        assert a == b and wa[0] == wb[0]                           # the same PPO and workpiece mixture
        assert wb[1] == {"train.wrappers.DeviationGapShaping": {"w_gap": 1.0, "target": 1.0, "w_above": 1.0}}
        assert req["train"][task] == base["train"][task]
