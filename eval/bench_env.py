"""Benchmark of the Gymnasium environment and validation of its fast fidelity.

Run ``python -m eval.bench_env`` (``--seconds`` per case, ``--no-validate`` to skip the
fidelity check).  Prints:

0. a fresh process's ``import gymnasium, millenv`` and first ``reset`` for both drives (median
   of 3 processes, ``--first-reset`` for this part only);

1. env steps per second on one core with a random policy, through ``gymnasium.make`` (so the
   TimeLimit/OrderEnforcing/PassiveEnvChecker wrappers are included), for both drives and both
   fidelities, on the default 200 mm flat pass with resets at the end of each pass;
2. the paper's indicator d (eq. 10) at ``fidelity="fast"`` against ``"reference"`` over the
   paper's grid (S = 2, 4.5, 7 mm/s; h0 = 0.5, 1, 1.5 mm; both drives; flat 200 mm passes)
   and over the step / ramp / random workpieces through the environment (fixed feed), with the
   worst relative error (acceptance: 5 %), plus a 50 mm pass under a seeded random feed
   sequence (feed steps every 50 ms: acceleration transients);
3. env steps per second through the traditional drive's two removal-rate interfaces side by
   side (``--interfaces`` for this part only): the removal-rate feed-forward
   (``action_mode="mrr"`` on ``...-Traditional-v0``) and ``...-Traditional-MRR-v2`` (the nominal
   steady deviation map's feed-forward, the hold and the ZV shaper), random stock of the
   training mixture's depths (0.15-1.6 mm), random policy;
4. the cost of :class:`agents.PredictiveSafetyFilter` per env step (``--filter``): the filter
   around a constant S_max request (every step intervenes: the worst case) and around the
   shipped PPO policy, on ``...-Traditional-MRR-v2``'s step workpiece, as wall time per step
   minus the unfiltered step;
5. the cost of each realistic task's shipped controller per env step on the task itself, with its
   shipped filter (measured states, the CNC's observers on) and with the same filter planning
   against the gear-stiffness sets of ``--filter-gear-scales`` side by side
   (``--filter-realistic``), against the 50 ms control interval a cell gives it.
"""

from __future__ import annotations

import argparse
import time
from typing import Sequence

import gymnasium as gym
import numpy as np

import millenv
from millenv.envs.milling_feed import MillingFeedEnv
from millenv.validation import check_int, check_number

from .bench import pin_to_core
from .suites import ENCODER_FIT, ENCODER_LINK_GAIN, LINK_ENCODER_PARAMS

#: ``ENCODER_FIT`` as the help and the report spell it
_FIT_LABEL = ", ".join(f"{k} {v:g}" for k, v in ENCODER_FIT.items())


def steps_per_second(env, seconds: float, seed: int = 0, warmup: int = 50) -> float:
    """Env steps/s of ``env`` under a seeded random policy, resetting at the end of each pass,
    after ``warmup`` untimed steps (JIT, caches)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(warmup):
        _, _, te, tr, _ = env.step(env.action_space.sample())
        if te or tr:
            env.reset()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, te, tr, _ = env.step(env.action_space.sample())
        n += 1
        if te or tr:
            env.reset()
    return n / (time.perf_counter() - t0)


def bench(drive: str, fidelity: str, seconds: float, seed: int = 0) -> float:
    return steps_per_second(gym.make("millenv/RoboticMilling-v0", drive=drive, fidelity=fidelity), seconds, seed)


#: the interfaces :func:`bench_interface` compares: label -> (env id, kwargs)
INTERFACE_BENCH = {
    "removal-rate feed-forward (Traditional-v0, mrr)": (
        "millenv/RoboticMilling-Traditional-v0", {"action": {"mode": "mrr", "max_feed_change": 0.04},
                                                  "observation": {"preview_points": 10}}),
    "millenv/RoboticMilling-Traditional-MRR-v2": ("millenv/RoboticMilling-Traditional-MRR-v2", {}),
}


def bench_interface(label: str, seconds: float, seed: int = 0) -> float:
    """Env steps/s through an interface of :data:`INTERFACE_BENCH` on random stock (0.15-1.6 mm),
    random policy."""
    env_id, kw = INTERFACE_BENCH[label]
    env = gym.make(env_id, **kw, task={"workpiece": "random", "depth_range_mm": (0.15, 1.6)})
    return steps_per_second(env, seconds, seed, warmup=300)     # the map's rows come in the warm-up


def env_d(drive: str, fidelity: str, workpiece: str, feed: float, seed: int) -> float:
    env = MillingFeedEnv(drive, fidelity=fidelity, task={"workpiece": workpiece},
                         action={"initial_feed_mm_s": feed, "feed_min_mm_s": feed - 1.0, "feed_max_mm_s": feed + 1.0})
    env.reset(seed=seed)
    a = np.array([0.0], np.float32)
    while True:
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            return info["d_um"]


def env_d_random_actions(drive: str, fidelity: str, seed: int) -> float:
    """d over a pass driven by a seeded random feed sequence (feed changes, accel. transients)."""
    env = MillingFeedEnv(drive, fidelity=fidelity, task={"length_mm": 50.0})
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    while True:
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        if term or trunc:
            return info["d_um"]


def validate() -> float:
    fast = MillingFeedEnv(fidelity="fast").base_params
    ref = MillingFeedEnv(fidelity="reference").base_params
    print(f"\nfidelity validation: d (um), fast (dt = {fast.sim.dt_s:g} s) vs reference "
          f"(dt = {ref.sim.dt_s:g} s)")
    print(f"{'drive':12s} {'scenario':22s} {'d_ref':>10s} {'d_fast':>10s} {'rel.err':>9s}")
    worst = 0.0
    rows = []
    for drive in ("traditional", "dual"):
        for S in (2.0, 4.5, 7.0):
            for h0 in (0.5, 1.0, 1.5):
                a = millenv.simulate_pass(drive, S, h0, params=ref, record=False).d_um
                b = millenv.simulate_pass(drive, S, h0, params=fast, record=False).d_um
                rows.append((drive, f"flat S={S:g} h0={h0:g}", a, b))
        for wp, S in (("step", 3.0), ("ramp", 3.0), ("random", 3.0)):
            a = env_d(drive, "reference", wp, S, seed=1)
            b = env_d(drive, "fast", wp, S, seed=1)
            rows.append((drive, f"{wp} S={S:g} h0=0.5", a, b))
        rows.append((drive, "random feeds, 50 mm", env_d_random_actions(drive, "reference", 3),
                     env_d_random_actions(drive, "fast", 3)))
    for drive, name, a, b in rows:
        e = b / a - 1.0
        worst = max(worst, abs(e))
        print(f"{drive:12s} {name:22s} {a:10.4g} {b:10.4g} {e * 100:+8.2f}%")
    print(f"worst |relative error| of d: {worst * 100:.2f} % (acceptance 5 %)")
    return worst


#: the task :func:`filter_cost` times the filter on (with its shipped policy)
FILTER_BENCH_ID = "millenv/RoboticMilling-Traditional-MRR-v2"


def filter_cost(seconds: float, seed: int = 0, horizons: Sequence[float | None] = (None,),
                state_source: str = "plant", ensemble: int = 1) -> dict:
    """Wall time (ms) per env step of the predictive safety filter (its checks only), around a
    constant S_max request and around each shipped traditional-drive policy, for each prediction
    horizon in ``horizons`` (s; None: the filter's default), with predictions from the plant's
    state or the twin's own (``state_source``), with ``ensemble`` members.  Returns ``{horizon: {case: ms,
    case + " interventions": fraction}}``; each policy is loaded, and timed unfiltered, once."""
    from agents import ConstantAction, PredictiveSafetyFilter, load_policy
    kw = {"task": {"workpiece": "step"}}
    cases = [("constant S_max request", ConstantAction(1.0)), ("shipped PPO", load_policy(FILTER_BENCH_ID))]
    out: dict = {h: {} for h in horizons}
    for name, pol in cases:
        env = gym.make(FILTER_BENCH_ID, **kw)
        plain = _seconds_per_step(env, pol, seconds, seed)
        for h in horizons:
            filt = PredictiveSafetyFilter(pol, env, horizon_s=h, state_source=state_source, ensemble=ensemble)
            out[h][name] = 1e3 * (_seconds_per_step(env, filt, seconds, seed) - plain)
            out[h][name + " interventions"] = filt.interventions / max(filt.steps, 1)
    return out


def _seconds_per_step(env, actor, seconds: float, seed: int) -> float:
    """Wall time (s) per env step of ``actor`` in ``env`` over about ``seconds``, resetting at
    each episode's end."""
    obs, _ = env.reset(seed=seed)
    n, start, t0 = 0, True, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a, _ = actor.predict(obs, episode_start=np.array([start]))
        obs, _, te, tr, _ = env.step(a)
        n += 1
        start = te or tr
        if start:
            obs, _ = env.reset()
    return (time.perf_counter() - t0) / max(n, 1)


def _with_encoders(task_id: str, link_encoders: bool) -> bool:
    """Whether ``task_id``'s plant gets the optional link encoders: the traditional drive's only."""
    from millenv.tasks import TASKS
    return link_encoders and TASKS[task_id].drive == "traditional"


def realistic_filter_cost(seconds: float, gear_scale_sets: Sequence[Sequence[float]] = ((),),
                          seed: int = 0, plausibilities: Sequence[float] | None = None,
                          link_encoders: bool = False, request_floors: Sequence[float | None] = (None,),
                          link_fit: bool = False) -> dict:
    """Wall time (ms) per env step of each realistic task's shipped filter (its checks only: the
    step with the filter less the policy's step alone), on the task itself, for each set of
    gear stiffness scales in ``gear_scale_sets`` (() : the nominal gear alone), each with its
    ``gear_plausibility`` from ``plausibilities`` (default 0), and as shipped (:func:`shipped_key`).
    With ``link_encoders`` the traditional task's plant has its optional link encoders and each
    filter takes its links from them (``link_source="encoder"``, ``link_gain``
    :data:`ENCODER_LINK_GAIN`; with ``link_fit`` they fit the encoders' log instead,
    :data:`~eval.suites.ENCODER_FIT`).  Each set is timed with each of ``request_floors`` (None: no
    floor).  Returns ``{task_id: {(set, plausibility, floor): ms}}``, the shipped settings first."""
    import dataclasses

    from agents import PredictiveSafetyFilter, load_policy
    from millenv.envs import REALISTIC_TASK_IDS
    out: dict = {}
    for tid in REALISTIC_TASK_IDS.values():
        pol = load_policy(tid)
        encoders = _with_encoders(tid, link_encoders)
        env = pol.make_env(**({"params": dict(LINK_ENCODER_PARAMS)} if encoders else {}))
        shipped = pol.controller(env)
        link = ENCODER_FIT if link_fit else {"link_gain": ENCODER_LINK_GAIN}
        cfg = dataclasses.replace(shipped.config, link_source="encoder", **link) if encoders else shipped.config
        plain = _seconds_per_step(env, pol, seconds, seed)
        combos = [shipped_key(shipped.config)] + [(tuple(gs), pl, fl) for gs, pl in
                                                   zip(gear_scale_sets, plausibilities or [0.0] * len(gear_scale_sets))
                                                   for fl in request_floors]
        out[tid] = {}
        for gs, pl, fl in dict.fromkeys(combos):
            filt = PredictiveSafetyFilter(pol, env, dataclasses.replace(cfg, gear_scales=gs, gear_plausibility=pl,
                                                                        request_floor=fl))
            out[tid][(gs, pl, fl)] = 1e3 * (_seconds_per_step(env, filt, seconds, seed) - plain)
        env.close()
    return out


def shipped_key(config) -> tuple:
    """A filter config's ``(gear set, plausibility, floor)``: a :func:`realistic_filter_cost` key."""
    return tuple(config.gear_scales), config.gear_plausibility, config.request_floor


#: what a fresh process times (:func:`first_reset_seconds`): the import, then the first reset
_FIRST_RESET_CODE = """
import time
t0 = time.perf_counter()
import gymnasium, millenv
t1 = time.perf_counter()
env = gymnasium.make({env_id!r})
t2 = time.perf_counter()
env.reset(seed=0)
print(t1 - t0, time.perf_counter() - t2)
"""


def first_reset_seconds(env_id: str = "millenv/RoboticMilling-Traditional-v0", runs: int = 3) -> dict[str, float]:
    """Start-up cost of a new process: ``import gymnasium, millenv`` and the first ``reset``.

    Parameters
    ----------
    env_id : str
        The id made and reset.
    runs : int
        Fresh processes timed; one untimed process runs first, so that numba's on-disk cache is
        compiled (the first run after an install or an edit of the kernel compiles for ~20 s).

    Returns
    -------
    dict
        ``import_s`` and ``first_reset_s``: medians over the runs (s).
    """
    import statistics
    import subprocess
    import sys
    runs = check_int("runs", runs, 1, 100)
    code = _FIRST_RESET_CODE.format(env_id=env_id)
    times = []
    for _ in range(runs + 1):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        times.append([float(v) for v in out.split()[-2:]])
    imp, reset = zip(*times[1:])
    return {"import_s": statistics.median(imp), "first_reset_s": statistics.median(reset)}


#: PredictiveSafetyFilter.STATE_SOURCES, written out so that parsing the CLI does not import agents
FILTER_STATES = ("plant", "model", "measured")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="timing per case (s)")
    ap.add_argument("--no-validate", action="store_true", help="skip the fidelity validation")
    ap.add_argument("--filter", action="store_true", help="only measure the predictive safety filter's cost")
    ap.add_argument("--interfaces", action="store_true", help="only measure the interface ids side by side")
    ap.add_argument("--first-reset", action="store_true",
                    help="only measure a fresh process's import and first reset (median of 3 processes)")
    ap.add_argument("--filter-horizon", type=float, nargs="+", default=[None], metavar="S",
                    help="the filter's prediction horizons (s) to measure, side by side (default: the filter's)")
    ap.add_argument("--filter-state", nargs="+", default=["plant"], choices=FILTER_STATES,
                    help="the filter's state sources to measure, one after the other (default: plant)")
    ap.add_argument("--filter-ensemble", type=int, nargs="+", default=[1], metavar="K",
                    help="the filter's ensemble sizes to measure, one after the other (default: 1)")
    ap.add_argument("--filter-realistic", action="store_true",
                    help="only measure the realistic tasks' shipped filters on their tasks, and with each "
                         "--filter-gear-scales set")
    ap.add_argument("--filter-gear-scales", nargs="+", default=[], metavar="SET",
                    help="with --filter-realistic: gear stiffness sets to time beside the shipped filter, each "
                         "comma-separated, optionally with a gear_plausibility after '@' (e.g. 0.85,1.0 "
                         "0.85,1.0,1.15@0.01)")
    ap.add_argument("--link-encoders", action="store_true",
                    help="with --filter-realistic: the traditional task's plant with its optional link encoders, "
                         "each filter taking its links from them")
    ap.add_argument("--link-fit", action="store_true",
                    help=f"with --link-encoders: each filter fits the encoders' log (eval.suites.ENCODER_FIT: {_FIT_LABEL})")
    ap.add_argument("--filter-request-floor", type=float, default=None, metavar="FRACTION",
                    help="with --filter-realistic: time every set also with this request floor "
                         "(FilterConfig.request_floor)")
    args = ap.parse_args(argv)
    if args.link_fit and not (args.link_encoders and args.filter_realistic):
        ap.error("--link-fit fits the link encoders' log: give it with --filter-realistic --link-encoders")
    if args.filter_request_floor is not None:
        from agents import FilterConfig
        try:
            FilterConfig(request_floor=args.filter_request_floor)
        except ValueError as e:
            ap.error(f"--filter-request-floor: {e}")
    try:
        specs = [g.partition("@") for g in args.filter_gear_scales]
        gear_sets = [()] + [tuple(float(x) for x in g.split(",")) for g, _, _ in specs]
        plaus = [0.0] + [float(p) if p else 0.0 for _, _, p in specs]
    except ValueError:
        ap.error(f"--filter-gear-scales: each set is comma-separated numbers, optionally '@P', "
                 f"got {args.filter_gear_scales}")
    if args.filter_realistic:
        from agents.estimation import check_gear_settings
        for g, p in zip(gear_sets, plaus):
            try:                         # the realistic tasks' shipped filters run a model state
                check_gear_settings(g, p, "model", name="gear_plausibility")
            except ValueError as e:
                ap.error(f"--filter-gear-scales: {e}")
    for h in args.filter_horizon:
        if h is not None:
            check_number("--filter-horizon", h, 0.0, 10.0, lo_open=True)
    if args.filter:
        from agents import PredictiveSafetyFilter
        for k in args.filter_ensemble:
            check_int("--filter-ensemble", k, 1, PredictiveSafetyFilter.MAX_ENSEMBLE)
    pin_to_core(0)                    # one core
    for env_id in ("millenv/RoboticMilling-Traditional-v0", "millenv/RoboticMilling-DualMotor-v0"):
        t = first_reset_seconds(env_id)
        print(f"fresh process, {env_id}: import {t['import_s']:.2f} s, first reset {t['first_reset_s']:.2f} s "
              f"(median of 3, numba cache compiled; goal <= 1 s)")
    if args.first_reset:
        return
    if args.filter_realistic:
        floors = (None,) if args.filter_request_floor is None else (None, args.filter_request_floor)
        for tid, res in realistic_filter_cost(args.seconds, gear_sets, plausibilities=plaus,
                                              link_encoders=args.link_encoders, request_floors=floors,
                                              link_fit=args.link_fit).items():
            enc = _with_encoders(tid, args.link_encoders)
            print(f"shipped filter cost per env step on {tid} (its own task, its shipped state source"
                  + ((f", link encoders fitted with {_FIT_LABEL}" if args.link_fit
                      else f", link encoders with link_gain {ENCODER_LINK_GAIN:g}") if enc else "")
                  + ", one core; the control interval is 50 ms)")
            shipped = next(iter(res))                    # realistic_filter_cost times it first
            for (gs, pl, fl), v in res.items():
                label = "nominal gear" if not gs else f"gear_scales={','.join(f'{g:g}' for g in gs)}"
                label += f", gear_plausibility={pl:g}" if pl else ""
                label += f", request_floor={fl:g}" if fl is not None else ""
                label += " (as shipped)" if (gs, pl, fl) == shipped else ""
                print(f"  {label:80s} {v:8.2f} ms/step")
        return
    if args.filter:
        for src in args.filter_state:
            for k in args.filter_ensemble:
                for h, res in filter_cost(args.seconds, horizons=args.filter_horizon, state_source=src,
                                          ensemble=k).items():
                    print(f"PredictiveSafetyFilter cost per env step, horizon {'the default' if h is None else f'{h:g} s'}, "
                          f"state_source={src}, ensemble={k} (traditional, step workpiece, mrr interface, one core)")
                    for case, v in res.items():
                        print(f"  {case:40s} {v:8.3f}" + ("" if "interventions" in case else " ms/step (goal <= 5)"))
        return
    print("env steps/s through the removal-rate interfaces, random policy, one core, random stock 0.15-1.6 mm")
    for label in INTERFACE_BENCH:
        print(f"  {label:48s} {bench_interface(label, args.seconds):8.0f} steps/s")
    if args.interfaces:
        return
    print("env steps/s, random policy, one core, gymnasium.make('millenv/RoboticMilling-v0'), "
          "50 ms control interval, 200 mm flat pass")
    for fidelity in ("fast", "reference"):
        for drive in ("traditional", "dual"):
            sps = bench(drive, fidelity, args.seconds)
            print(f"  fidelity={fidelity:9s} drive={drive:11s} {sps:8.0f} steps/s "
                  f"({'meets' if sps >= 5000 else 'below'} the 5000 goal)")
    if not args.no_validate:
        validate()


if __name__ == "__main__":
    main()
