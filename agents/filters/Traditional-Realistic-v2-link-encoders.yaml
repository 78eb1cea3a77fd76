# The traditional realistic task's filter for a cell that has bought the optional link-side
# encoders (effects.secondary_link_encoders; eval.compare / eval.mismatch --link-encoders, or
# gymnasium.make(..., params={"effects.secondary_link_encoders": True})): the shipped filter
# (agents/policies/Traditional-Realistic-v2.json) with its links taken from a fit to the encoders'
# log, the identified gear set and a request floor. Read it with --filter-config PATH or
# agents.FilterConfig.read(PATH). The fit's settings were chosen on eval.predictability's walks,
# the margin and floor on calibration stock 10-12 (docs/safe-control.md, "An optional sensor").
class: agents.PredictiveSafetyFilter
margin: 0.98
horizon_s: 1.0
state_source: measured
max_feed_rise: 0.1
ensemble: 2
link_gain: 0.6
link_source: encoder
link_window_ms: 30
link_speed_gain: 0.6
gear_scales: [0.85, 1.0, 1.15]
gear_plausibility: 0.01
request_floor: 0.94
