"""The CNC's log of the link encoders over each control interval's end, and the twin's fit to it
(``PassSimulator.link_encoder_log``, ``write_measured(link_window_ms=...)``): a sensor log that
changes no dynamics, whose line through the encoders less the twin's links corrects the twin's
link angles and speeds."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents.estimation import StateEstimator
from agents.safety_filter import FilterConfig, PredictiveSafetyFilter
from millenv import params as P
from millenv.sim import kernel as K
from millenv.sim.simulate import LINK_LOG_DT_S, LINK_LOG_ROWS, PassSimulator, check_link_fit
from millenv.sim.workpiece import Workpiece

TASK = "millenv/RoboticMilling-Traditional-Realistic-v2"
ENCODERS = {"effects.secondary_link_encoders": True}
B = K.S_JOINT0 + np.arange(K.N_JOINTS) * K.S_JSTRIDE
Q, QD = B + K.J_Q, B + K.J_QD
N = 1000                         # one 50 ms interval at 50 us


def _plant(encoders: bool = True, drive: str = "traditional") -> PassSimulator:
    p = P.replace(P.preset("realistic"), {"effects.secondary_link_encoders": encoders})
    sim = PassSimulator(drive, Workpiece.flat(3.2, 60.0), p, length_mm=60.0, admissible_deviation_um=500.0)
    sim.reset(6.0, seed=0)
    return sim


def test_the_log_holds_the_encoder_readings_of_the_interval_end_every_ms():
    """Row by row what ``link_encoder_reading`` gives at that instant (a twin plant advanced in
    1 ms pieces, which refreshes its matrices at other steps: equal to a count), the last row at
    the interval's end; and the log changes no dynamics (bit for bit against no log)."""
    logged, pieces, plain = _plant(), _plant(), _plant()
    logged.run_interval(N, 6.0)
    plain.advance(N, np.array([6e-3]))
    assert np.array_equal(logged.state, plain.state)
    every = int(round(LINK_LOG_DT_S / logged.dt))
    pieces.advance(N - (LINK_LOG_ROWS - 1) * every, np.array([6e-3]))
    want = [pieces.link_encoder_reading()]
    for _ in range(LINK_LOG_ROWS - 1):
        pieces.advance(every, np.array([6e-3]))
        want.append(pieces.link_encoder_reading())
    log = logged.link_encoder_log
    assert log.shape == (LINK_LOG_ROWS, K.N_JOINTS)
    count = 2 * np.pi / logged.params.effects.encoder_counts
    assert np.all(np.abs(log - np.array(want)) <= 1.01 * count)
    assert np.array_equal(log[-1], logged.link_encoder_reading())
    assert np.all(np.abs(np.diff(log, axis=0)) < 20 * count)      # rows 1 ms apart, not stale copies
    assert np.any(np.diff(log, axis=0) != 0.0)


def test_rows_the_log_does_not_hold_are_nan():
    sim = _plant()
    assert np.all(np.isnan(sim.link_encoder_log))              # no interval yet
    sim.run_interval(200, 6.0)                                 # 10 ms: 11 of 51 rows
    log = sim.link_encoder_log
    assert np.all(np.isfinite(log[-11:])) and np.all(np.isnan(log[:-11]))
    snap = sim.snapshot()
    sim.run_interval(N, 6.0)
    sim.restore(snap)                                          # the log was of another state
    assert np.all(np.isnan(sim.link_encoder_log))
    sim.run_interval(N, 6.0)
    sim.reset(6.0, seed=0)
    assert np.all(np.isnan(sim.link_encoder_log))


def test_without_encoders_the_log_is_refused_by_name():
    with pytest.raises(ValueError, match="secondary_link_encoders"):
        _plant(False).link_encoder_log
    with pytest.raises(ValueError, match="link_log_read needs link encoders"):
        _plant(False).advance(10, np.array([6e-3]), link_log=np.zeros((3, 4)), link_log_read=True)
    with pytest.raises(ValueError, match="link_log must be"):
        _plant().advance(10, np.array([6e-3]), link_log=np.zeros((3, 5)))
    assert _plant(drive="dual").link_encoder_log.shape == (LINK_LOG_ROWS, K.N_JOINTS)


def test_the_fit_recovers_a_line_between_the_model_and_the_encoders():
    """With a model log that is the plant's log less a known line a + b t (t = 0 at the end), the
    links move gain * a and the speeds speed_gain * b, joint by joint."""
    plant = _plant()
    plant.run_interval(N, 6.0)
    a = np.array([3e-5, -2e-5, 1e-5, 4e-5])
    b = np.array([1e-3, -5e-4, 2e-4, 0.0])
    t = (np.arange(LINK_LOG_ROWS) - (LINK_LOG_ROWS - 1)) * LINK_LOG_DT_S
    model_log = plant.link_encoder_log - (a + np.outer(t, b))
    st0 = plant.state.copy()
    st = st0.copy()
    plant.write_measured(st, link_gain=0.5, link_source="encoder", link_window_ms=20, link_speed_gain=0.25,
                         model_log=model_log)
    np.testing.assert_allclose(st[Q] - st0[Q], 0.5 * a, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(st[QD] - st0[QD], 0.25 * b, rtol=1e-6, atol=1e-10)


def test_a_window_the_log_lacks_falls_back_to_the_last_reading():
    plant = _plant()
    plant.run_interval(200, 6.0)                               # 10 ms logged, a 30 ms window asked
    model_log = np.zeros((LINK_LOG_ROWS, K.N_JOINTS))
    fit, last = plant.state.copy(), plant.state.copy()
    fit[QD] += 1e-3                                            # the speeds must stay the twin's
    last[QD] += 1e-3
    plant.write_measured(fit, link_gain=0.6, link_source="encoder", link_window_ms=30, link_speed_gain=0.6,
                         model_log=model_log)
    plant.write_measured(last, link_gain=0.6, link_source="encoder")
    assert np.array_equal(fit, last)


@pytest.mark.parametrize("kwargs, match", [
    ({"link_window_ms": 30}, "needs link_source 'encoder'"),
    ({"link_window_ms": 51, "link_source": "encoder", "link_gain": 0.5}, r"link_window_ms.*\[0, 50\]"),
    ({"link_window_ms": 2.5, "link_source": "encoder", "link_gain": 0.5}, "link_window_ms"),
    ({"link_speed_gain": 0.5, "link_source": "encoder", "link_gain": 0.5}, "link_window_ms is 0"),
    ({"link_speed_gain": 1.5, "link_window_ms": 5, "link_source": "encoder", "link_gain": 0.5},
     r"link_speed_gain must lie in \[0.0, 1.0\], got 1.5"),
    ({"link_window_ms": 30, "link_source": "encoder", "link_gain": 0.5}, "needs model_log"),
])
def test_bad_fit_settings_are_refused_by_name(kwargs, match):
    plant = _plant()
    with pytest.raises(ValueError, match=match):
        plant.write_measured(plant.state.copy(), **kwargs)


def test_the_filter_settings_are_checked_once_and_round_trip():
    cfg = FilterConfig(state_source="measured", link_gain=0.6, link_source="encoder", link_window_ms=30,
                       link_speed_gain=0.6)
    assert FilterConfig.from_dict(cfg.to_dict()) == cfg
    assert FilterConfig.from_args(_parse(cfg.cli_args())) == cfg
    plain = FilterConfig(state_source="measured", link_gain=0.4).to_dict()
    assert "link_window_ms" not in plain and "link_speed_gain" not in plain   # old blocks stay as they were
    with pytest.raises(ValueError, match="link_window_ms = 30 fits the link encoders' log"):
        FilterConfig(state_source="measured", link_gain=0.4, link_window_ms=30)
    with pytest.raises(ValueError, match="link_speed_gain = 0.5"):
        FilterConfig(state_source="measured", link_gain=0.4, link_source="encoder", link_speed_gain=0.5)
    with pytest.raises(ValueError, match="link_window_ms"):
        check_link_fit(-1, 0.0, 0.5, "encoder")


def _parse(args: list[str]):
    import argparse
    ap = argparse.ArgumentParser()
    FilterConfig.add_arguments(ap)
    return ap.parse_args(args)


def test_the_filter_runs_the_fit_on_the_env_and_it_moves_the_twin_speeds():
    """Behind the filter on the traditional realistic task with encoders: the fit changes the
    twin's link speeds (the last reading alone leaves them the twin's own), every step's action is
    in the action space, and the estimator repeats itself from the same seed."""
    def run(window: int, speed: float) -> tuple[list, np.ndarray]:
        env = gym.make(TASK, params=ENCODERS)
        env.reset(seed=4)
        cfg = FilterConfig(margin=0.98, horizon_s=1.0, state_source="measured", link_gain=0.6,
                           link_source="encoder", link_window_ms=window, link_speed_gain=speed)
        filt = PredictiveSafetyFilter(_Full(), env, cfg)
        obs, acts = None, []
        obs, _ = env.reset(seed=4)
        filt.new_episode()
        for _ in range(6):
            a, _ = filt.predict(obs)
            acts.append(float(a[0]))
            obs, *_ = env.step(a)
        return acts, np.array([m.state[QD] for m in filt.estimator.states()])

    acts, qd = run(30, 0.6)
    acts2, qd2 = run(30, 0.6)
    _, qd_last = run(0, 0.0)
    assert acts == acts2 and np.array_equal(qd, qd2)
    assert all(-1.0 <= a <= 1.0 for a in acts)
    assert not np.allclose(qd[:, 0], qd_last[:, 0], rtol=0, atol=1e-9)


class _Full:
    """A policy that always asks for the fastest feed."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.ones(1, np.float32), state


def test_the_estimator_names_the_fit_and_refuses_it_without_encoders():
    cfg = FilterConfig(state_source="measured", link_gain=0.6, link_source="encoder", link_window_ms=30,
                       link_speed_gain=0.6)
    est = StateEstimator.from_config(gym.make(TASK, params=ENCODERS), cfg)
    assert (est.link_window_ms, est.link_speed_gain) == (30, 0.6) and "link_window_ms=30" in repr(est)
    with pytest.raises(ValueError, match="needs link encoders on the plant"):
        StateEstimator.from_config(gym.make(TASK), cfg)
