"""Physical and numerical parameters of millenv.

Every value lives here once, as a field of a frozen dataclass, with its unit and its source in
the field metadata.  Source tags:

``paper``
    stated in the paper (``shared/paper.md``, "An Increase in Accuracy of Robotic Milling").
``datasheet:NAME``
    taken from, or typical of, the named datasheet or reference.
``assumed``
    not given anywhere; a plausible engineering choice, explained in ``note``.
``calibrated:eval.calibrate``
    fitted by ``python -m eval.calibrate`` to the paper's figures; the fitted values are stored
    in ``millenv/data/calibration_paper.json`` and loaded here.

Presets
-------
``preset("paper")`` returns the parameter set of the paper's computing experiment.  Models are
never mutated: use :func:`replace` (dotted paths) to derive variants.

Examples
--------
>>> from millenv import params
>>> p = params.preset("paper")
>>> p.joints[0].gear.stiffness_nm_per_rad
400000.0
>>> q = params.replace(p, {"cell.reach_mid_m": 0.95})
>>> q.cell.reach_mid_m
0.95
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Iterator, Mapping

ARCMIN = math.pi / (180.0 * 60.0)


def _p(default: Any, unit: str, source: str, note: str = "") -> Any:
    """A dataclass field carrying its unit and source tag."""
    return field(default=default, metadata={"unit": unit, "source": source, "note": note})


CAL = "calibrated:eval.calibrate"


def _load_calibration() -> dict[str, float]:
    try:
        text = resources.files("millenv").joinpath("data/calibration_paper.json").read_text()
    except FileNotFoundError:  # pragma: no cover - the file ships with the package
        return {}
    return {k: float(v) for k, v in json.loads(text).get("values", {}).items()}


_CALIBRATED = _load_calibration()


def _cal(key: str, fallback: float) -> float:
    return _CALIBRATED.get(key, fallback)


# --------------------------------------------------------------------------------------------
# Robot (geometry and masses; the URDF in millenv/assets is generated from this)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RobotParams:
    """4-DOF manipulator: column yaw + planar shoulder/elbow/wrist pitch (paper Fig. 2)."""

    column_height_m: float = _p(1.25, "m", "assumed", "base to shoulder axis")
    shoulder_offset_m: float = _p(0.15, "m", "assumed", "horizontal offset of shoulder axis from column axis")
    column_mass_kg: float = _p(60.0, "kg", "assumed", "rotating part of the column")
    column_izz_kgm2: float = _p(3.0, "kg m^2", "assumed", "column yaw inertia (0.3 m radius housing)")
    shoulder_length_m: float = _p(0.68, "m", "paper")
    shoulder_mass_kg: float = _p(38.0, "kg", "paper")
    elbow_length_m: float = _p(0.68, "m", "paper")
    elbow_mass_kg: float = _p(35.0, "kg", "paper")
    link_radius_m: float = _p(0.06, "m", "assumed", "links modelled as uniform solid rods")
    wrist_mass_kg: float = _p(18.0, "kg", "assumed", "wrist housing + ~2 kW HF spindle")
    wrist_com_m: float = _p(0.12, "m", "assumed", "wrist+spindle COM below the wrist axis")
    wrist_inertia_kgm2: float = _p(0.15, "kg m^2", "assumed", "about the COM, each axis")
    tool_offset_m: float = _p(0.25, "m", "assumed", "wrist axis to the centre of the engaged flute")


# --------------------------------------------------------------------------------------------
# Drives
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MotorParams:
    name: str = _p("KEB 44.SM.203-34B5", "-", "paper")
    rated_power_w: float = _p(2670.0, "W", "paper")
    rated_torque_nm: float = _p(8.5, "N m", "paper")
    rated_speed_rpm: float = _p(3000.0, "rpm", "paper")
    peak_torque_nm: float = _p(25.5, "N m", "assumed", "3x rated, typical PM servo overload")
    rotor_inertia_kgm2: float = _p(
        1.2e-3, "kg m^2", "datasheet:typical 8-11 Nm/3000 rpm PM servo (e.g. Siemens 1FK7063 1.5e-3)",
        "value of the class, not read off the KEB sheet")
    viscous_nms_per_rad: float = _p(2e-4, "N m s/rad", "assumed", "bearing + seal friction")
    max_speed_rpm: float = _p(3000.0, "rpm", "paper", "speed limit = rated speed (used when speed saturation is on)")


@dataclass(frozen=True)
class GearParams:
    name: str = _p("Harmonic Drive HFUC-50-2A-GR", "-", "paper")
    ratio: float = _p(120.0, "-", "paper")
    stiffness_nm_per_rad: float = _p(400000.0, "N m/rad", "paper")
    backlash_rad: float = _p(_cal("backlash_arcmin", 1.0) * ARCMIN, "rad", CAL,
                             "total play at the output; paper: 'about 1 arcmin', fitted in [0.8, 1.2]")
    wg_inertia_kgm2: float = _p(
        4.0e-4, "kg m^2", "datasheet:typical Harmonic Drive HFUC-50 wave generator class",
        "added to the rotor inertia")
    damping_ratio: float = _p(0.05, "-", "assumed",
                              "internal damping chi expressed as a ratio of the link/gear mode")


@dataclass(frozen=True)
class ControllerParams:
    """Cascade position (P) / velocity (PI) controller on the motor shaft.

    Gains follow a tuning rule (velocity bandwidth omega_v with the reflected link inertia;
    T_i = 4/omega_v; K_p = omega_v/5), so the four joints are tuned consistently.
    """

    velocity_bandwidth_rad_s: float = _p(300.0, "rad/s", "assumed", "velocity-loop crossover")
    pi_integral_ratio: float = _p(4.0, "-", "assumed", "T_i = ratio/omega_v (symmetric optimum)")
    position_ratio: float = _p(5.0, "-", "assumed", "K_p = omega_v/ratio")


@dataclass(frozen=True)
class DualParams:
    """Dual-motor precision drive: primary + loader (paper section 3), arm joints.

    Only the column joint moves the tool normal to the path, so the paper's figures identify
    the column's loop alone (:class:`ColumnDualParams`); the arm joints' gains are chosen for
    a stability margin (all closed-loop poles left of -15 1/s with the 1.6 kHz current loop,
    ``LinearModel.closed_loop_poles``; the column's K_imp of ~3 would make the light wrist
    unstable)."""

    integral_time_s: float = _p(0.1, "s", "assumed", "T of W_PC = 1/(T p), eq. (9)")
    impedance_gain: float = _p(0.5, "-", "assumed",
                               "corrective link-velocity loop gain (rad/s per rad/s), stable with margin")
    preload_fraction: float = _p(0.3, "-", "assumed",
                                 "loader preload as a fraction of the motor's rated torque x ratio")
    loader_damping_ratio: float = _p(0.5, "-", "assumed",
                                     "active damping of the loader rotor on its gear")


@dataclass(frozen=True)
class ColumnDualParams(DualParams):
    """The column's dual-drive loop, fitted to the paper's dual-drive figures."""

    integral_time_s: float = _p(_cal("integral_time_s", 0.1), "s", CAL,
                                "T of W_PC = 1/(T p), eq. (9)")
    impedance_gain: float = _p(_cal("impedance_gain", 0.5), "-", CAL,
                               "corrective link-velocity loop gain (rad/s per rad/s)")


@dataclass(frozen=True)
class JointParams:
    name: str
    motor: MotorParams
    gear: GearParams
    ctrl: ControllerParams = ControllerParams()
    dual: DualParams = DualParams()


def _column() -> JointParams:
    return JointParams("column", MotorParams(), GearParams(), dual=ColumnDualParams())


def _shoulder() -> JointParams:
    return JointParams("shoulder", MotorParams(), GearParams())


def _elbow() -> JointParams:
    return JointParams(
        "elbow",
        MotorParams(name="KEB 42.SM.203-34B5", rated_power_w=1440.0, rated_torque_nm=4.6,
                    peak_torque_nm=13.8, rotor_inertia_kgm2=6.0e-4),
        GearParams(name="Harmonic Drive HFUC-40-2A-GR", stiffness_nm_per_rad=130000.0,
                   wg_inertia_kgm2=1.5e-4),
    )


def _wrist() -> JointParams:
    # The paper gives no wrist drive.  A wrist carrying ~18 kg at 0.12 m needs ~30 N m static:
    # a size-25 strain-wave gear (ratio 100) with a ~1.3 N m servo covers it with margin.
    return JointParams(
        "wrist",
        MotorParams(name="assumed 1.3 N m PM servo", rated_power_w=400.0, rated_torque_nm=1.3,
                    peak_torque_nm=3.9, rotor_inertia_kgm2=6.0e-5),
        GearParams(name="assumed HFUC-25-100 class", ratio=100.0, stiffness_nm_per_rad=50000.0,
                   wg_inertia_kgm2=1.5e-5),
    )


# --------------------------------------------------------------------------------------------
# Milling process
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CutterParams:
    teeth: int = _p(5, "-", "paper")
    diameter_m: float = _p(6e-3, "m", "paper")
    helix_deg: float = _p(20.0, "deg", "paper")
    flute_length_m: float = _p(12e-3, "m", "paper")
    spindle_rpm: float = _p(10000.0, "rpm", "paper")
    stickout_m: float = _p(0.025, "m", "assumed", "holder face to cutter tip (12 mm flutes + 13 mm shank)")
    youngs_modulus_pa: float = _p(600e9, "Pa", "datasheet:cemented carbide WC-Co (typ. 550-650 GPa)")
    core_diameter_ratio: float = _p(0.8, "-", "assumed",
                                    "equivalent bending diameter of the fluted section / D")
    allowed_stress_pa: float = _p(1.0e9, "Pa", "assumed",
                                  "bending-stress limit for overload (carbide TRS ~3.5 GPa / safety 3.5)")
    max_chip_load_m: float = _p(4e-5, "m", "datasheet:typical end-mill maker feed tables, D6 carbide in aluminium (0.03-0.06 mm/tooth)")


@dataclass(frozen=True)
class MechanisticCoeffs:
    """Altintas linear edge-force model. AA2024 (D16T) is not tabulated in the review; the
    closest carbide/dry aerospace-aluminium row is used."""

    ktc_n_mm2: float = _p(767.01, "N/mm^2", "datasheet:CJME 34 (2021) s10033-021-00536-9 Tab.5, Al7075-T6 carbide dry")
    krc_n_mm2: float = _p(168.8, "N/mm^2", "datasheet:CJME 34 (2021) s10033-021-00536-9 Tab.5, Al7075-T6 carbide dry")
    kac_n_mm2: float = _p(222.0, "N/mm^2", "datasheet:CJME 34 (2021) s10033-021-00536-9 Tab.5, Al7075-T6 carbide dry")
    kte_n_mm: float = _p(27.7, "N/mm", "datasheet:CJME 34 (2021) s10033-021-00536-9 Tab.5, Al7075-T6 carbide dry")
    kre_n_mm: float = _p(26.6, "N/mm", "datasheet:CJME 34 (2021) s10033-021-00536-9 Tab.5, Al7075-T6 carbide dry")
    kae_n_mm: float = _p(0.7, "N/mm", "datasheet:CJME 34 (2021) s10033-021-00536-9 Tab.5, Al7075-T6 carbide dry")


@dataclass(frozen=True)
class EmpiricalLaw:
    """Paper eq. (2): F_Y = k_F B^n1 h^n2 S^n3 with B, h in mm and S in mm/s, F in N.

    Positive F_Y pulls the tool into the wall (the sign the paper's force data imply: its
    traditional-drive forces exceed the dual-drive forces at equal S, h0, which requires the
    actual depth to grow with the deviation).  The force along the feed and the axial force
    are taken in the mechanistic model's ratio at the same immersion.
    """

    k_f: float = _p(_cal("k_f", 0.5), "N mm^-(n1+n2) (mm/s)^-n3", CAL)
    n1: float = _p(1.0, "-", "assumed", "B is constant (12 mm) in the paper: n1 is not identifiable")
    n2: float = _p(_cal("n2", 1.0), "-", CAL)
    n3: float = _p(_cal("n3", 0.8), "-", CAL)
    sign: float = _p(1.0, "-", "paper", "inferred from F_Y(traditional) > F_Y(dual)")
    ripple: float = _p(1.0, "-", "assumed",
                       "scale of the tooth-passing ripple shape from the helical geometry (1 = as computed)")


@dataclass(frozen=True)
class ProcessParams:
    width_m: float = _p(12e-3, "m", "paper", "B, width of the removed layer (axial engagement)")
    up_milling: bool = _p(True, "-", "paper")
    force_model: str = _p("empirical", "-", "assumed",
                          "'empirical' (eq. 2 + helical ripple shape) or 'mechanistic' (Altintas)")
    empirical: EmpiricalLaw = EmpiricalLaw()
    mechanistic: MechanisticCoeffs = MechanisticCoeffs()
    axial_slices: int = _p(24, "-", "assumed", "slices of the helical flute in the mechanistic model")
    spindle_power_w: float = _p(2000.0, "W", "assumed", "rating of the wrist's HF spindle (process limit)")


# --------------------------------------------------------------------------------------------
# Cell layout, effects, numerics
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CellParams:
    reach_mid_m: float = _p(_cal("reach_mid_m", 0.9), "m", CAL,
                            "horizontal distance column axis -> tool at mid-path")
    elbow_angle_mid_deg: float = _p(45.0, "deg", "paper",
                                    "angle between shoulder and elbow link directions mid-path")
    path_length_m: float = _p(0.2, "m", "paper")
    max_path_accel_m_s2: float = _p(0.5, "m/s^2", "assumed", "CNC path-acceleration limit on feed changes")


@dataclass(frozen=True)
class EffectParams:
    """Switchable effects beyond the paper's idealised model (all off in ``"paper"``)."""

    backlash: bool = _p(True, "-", "paper")
    resolver_counts: int = _p(0, "counts/rev", "assumed", "0 = ideal; paper's resolver: 2047")
    encoder_counts: int = _p(0, "counts/rev", "assumed", "0 = ideal; paper's encoder: 250000")
    torque_saturation: bool = _p(False, "-", "assumed", "motor torque limited to peak_torque_nm")
    speed_saturation: bool = _p(False, "-", "assumed", "motor speed reference limited to max_speed_rpm")
    sensor_noise_counts: float = _p(0.0, "counts (1 sigma)", "assumed",
                                    "white noise on resolver and encoder readings, in counts of each")
    sensor_rate_hz: float = _p(16000.0, "Hz", "paper",
                               "feedback sampling at the PWM frequency; noise is drawn per sample")
    observer_hz: float = _p(150.0, "Hz", "assumed",
                            "bandwidth of the resolver's tracking speed observer (~3x the velocity loop)")
    link_observer_hz: float = _p(20.0, "Hz", "assumed",
                                 "bandwidth of the link-encoder speed observer feeding the impedance loop")
    current_loop_hz: float = _p(0.0, "Hz", "assumed", "0 = ideal torque; else first-order current loop")
    cutter_compliance: bool = _p(False, "-", "assumed", "cutter as a carbide cantilever in series with the robot")


@dataclass(frozen=True)
class SimParams:
    dt_s: float = _p(5e-5, "s", "assumed", "fixed step; convergence shown in tests (halving: <1 %)")
    divergence_rad: float = _p(0.2, "rad", "assumed", "any |q - q_ref| beyond this is a numerical or control blow-up")
    record_dt_s: float = _p(2e-3, "s", "assumed", "decimated output window (min/mean/max kept)")
    node_spacing_m: float = _p(1e-3, "m", "assumed",
                               "Pinocchio refresh along the path (M, g, dg/dq, J); M changes 0.2 %/mm")
    divergence_m: float = _p(0.05, "m", "assumed", "|deviation| beyond this is a numerical blow-up")


@dataclass(frozen=True)
class MillingParams:
    name: str
    robot: RobotParams
    joints: tuple[JointParams, JointParams, JointParams, JointParams]
    cutter: CutterParams
    process: ProcessParams
    cell: CellParams
    effects: EffectParams
    sim: SimParams


PRESETS = ("paper", "realistic")


def preset(name: str = "paper") -> MillingParams:
    """Return a named, consistent parameter set.

    Parameters
    ----------
    name : {"paper", "realistic"}
        ``"paper"``: the paper's idealised computing experiment (ideal sensors and current loop,
        eq. (2) force law, calibrated unknowns).  ``"realistic"``: the same robot and drives
        with the effects that bind on a real cell, each switchable in ``effects``: the paper's
        resolver (2047 counts/rev) and link encoder (250 000 counts/rev) with 0.1-count noise
        and tracking speed observers, a 1.6 kHz current loop (PWM 16 kHz / 10), torque and
        speed saturation, the cutter's cantilever compliance, and the mechanistic force model
        with published edge coefficients.
    """
    if name not in PRESETS:
        raise ValueError(f"preset name must be one of {list(PRESETS)}, got {name!r}")
    p = MillingParams(
        name="paper",
        robot=RobotParams(),
        joints=(_column(), _shoulder(), _elbow(), _wrist()),
        cutter=CutterParams(),
        process=ProcessParams(),
        cell=CellParams(),
        effects=EffectParams(),
        sim=SimParams(),
    )
    if name == "realistic":
        p = dataclasses.replace(p, name="realistic", effects=REALISTIC_EFFECTS,
                                process=dataclasses.replace(p.process, force_model="mechanistic"))
    return p


# paper's sensor resolutions; 1.6 kHz ~ PWM/10; noise and observers assumed (see the fields)
REALISTIC_EFFECTS = EffectParams(backlash=True, resolver_counts=2047, encoder_counts=250000,
                                 torque_saturation=True, speed_saturation=True,
                                 sensor_noise_counts=0.1, observer_hz=150.0, link_observer_hz=20.0,
                                 current_loop_hz=1600.0,
                                 cutter_compliance=True)


def effects_off(p: MillingParams) -> MillingParams:
    """``p`` with every switchable effect as in the paper (and the paper's force model)."""
    return dataclasses.replace(p, effects=EffectParams(),
                               process=dataclasses.replace(p.process, force_model="empirical"))


def replace(p: Any, changes: Mapping[str, Any]) -> Any:
    """Return a copy of a frozen parameter tree with dotted-path fields replaced.

    ``"joints.0.gear.backlash_rad"`` addresses a joint by index; ``"joints.*.x"`` all joints.
    """
    for path, value in changes.items():
        p = _replace_one(p, path.split("."), value, path)
    return p


def _replace_one(obj: Any, keys: list[str], value: Any, full: str) -> Any:
    head, rest = keys[0], keys[1:]
    if isinstance(obj, tuple):
        idx = range(len(obj)) if head == "*" else [int(head)]
        items = list(obj)
        for i in idx:
            items[i] = _replace_one(items[i], rest, value, full) if rest else value
        return tuple(items)
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        raise ValueError(f"unknown parameter path {full!r}")
    new = _replace_one(getattr(obj, head), rest, value, full) if rest else value
    return dataclasses.replace(obj, **{head: new})


def describe(p: Any, prefix: str = "") -> Iterator[tuple[str, Any, str, str, str]]:
    """Yield ``(path, value, unit, source, note)`` for every leaf parameter."""
    if isinstance(p, tuple):
        for i, item in enumerate(p):
            yield from describe(item, f"{prefix}{i}.")
        return
    for f in dataclasses.fields(p):
        v = getattr(p, f.name)
        if dataclasses.is_dataclass(v) or isinstance(v, tuple):
            yield from describe(v, f"{prefix}{f.name}.")
        elif f.metadata:
            yield (prefix + f.name, v, f.metadata["unit"], f.metadata["source"], f.metadata["note"])
