"""The physical parameter set of the joint: its config schema and its compiled form.

`PlantConfig` is what `config/joint.yaml` states (SI units, validated). `ModelParams` is
the flat tuple of floats that the model equations take, derived once at start-up, so the
compiled integrator and the controller's model read plain floats and never touch pydantic.
The controller builds its own `ModelParams` from its own (possibly mis-tuned) copy.
"""

from __future__ import annotations

import math
from types import UnionType
from typing import Annotated, Any, NamedTuple, Union, get_args, get_origin

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from hal.configfile import FieldProblems

G_STANDARD = 9.80665
SAFE_CENTRE_TOLERANCE = 0.05  # V: a safe voltage this close to the valve centre counts as closed


class Plausible:
    """The plausible range of a physical value, checked after the schema's hard limits.

    The hard limits (`gt=0`, ...) say what is possible; this says what a real rig can have,
    so that a typo (a bore of 1e200, a supply of 1e300 Pa) is refused before it overflows or
    lifts a safety limit. `why` gives the reason for the range and appears in the message.
    """

    def __init__(self, lo: float | None, hi: float | None, why: str):
        self.lo, self.hi, self.why = lo, hi, why

    def __call__(self, v: float | None) -> float | None:
        if v is None:  # an optional field left to its default (`key: null`, or a dumped config)
            return v
        if self.lo is not None and v < self.lo:
            raise ValueError(f"must be >= {_num(self.lo)} (got {_num(v)}); {self.why}")
        if self.hi is not None and v > self.hi:
            raise ValueError(f"must be <= {_num(self.hi)} (got {_num(v)}); {self.why}")
        return v


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def plausible(lo: float | None, hi: float | None, why: str) -> AfterValidator:
    """[lo, hi] as the plausible range of a float field (see Plausible):
    `bore: Annotated[float, plausible(1e-3, 0.2, "...")] = Field(0.01, gt=0)`."""
    return AfterValidator(Plausible(lo, hi, why))


class Derived:
    """Marks a numeric field whose bound comes from other fields (a stroke margin below half
    the stroke, a threshold below tau_max): the validator named in `why` checks it, and
    tests/test_value_ranges.py counts it as the field's bound."""

    def __init__(self, why: str, lower: bool = False, upper: bool = True):
        self.why, self.lower, self.upper = why, lower, upper


def derived(why: str, lower: bool = False, upper: bool = True) -> Derived:
    """`Annotated[float, derived("below tau_max (checked with the controller's model)")]`."""
    return Derived(why, lower, upper)


class Unbounded:
    """Marks a numeric field that needs no bound on one side, with the reason (a fault that
    lasts past the run's end lasts to its end): tests/test_value_ranges.py accepts the reason
    in place of the bound."""

    def __init__(self, why: str):
        self.why = why


def unbounded(why: str) -> Unbounded:
    return Unbounded(why)


class Cycles:
    """Marks an int field that counts loop cycles: at the config's loop.period it must last at
    most `seconds` (a count is a time at the loop rate; checked by the root config, which
    knows the period). `why` appears in the message."""

    def __init__(self, seconds: float, why: str):
        self.seconds, self.why = seconds, why


def cycle_count(seconds: float, why: str) -> Cycles:
    return Cycles(seconds, why)


class Strict(BaseModel):
    """Base of every config section: unknown keys are errors, values are immutable, and a
    number is a number: YAML's true/false where a number belongs is refused (pydantic would
    read `kp: true` as 1)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans_for_numbers(cls, v: Any, info: ValidationInfo) -> Any:
        if isinstance(v, bool) or (isinstance(v, (list, tuple)) and any(isinstance(x, bool) for x in v)):
            name = info.field_name
            if name is not None and _numeric(cls.model_fields[name].annotation):
                raise ValueError(f"must be a number, not a boolean (got {str(v).lower()})")
        return v


def _numeric(tp: Any) -> bool:
    """An annotation of numbers (int, float, their Optional, lists and tuples of them) that
    admits no bool."""
    if tp is bool:
        return False
    if tp in (int, float):
        return True
    args = [a for a in get_args(tp) if a is not type(None) and a is not Ellipsis]
    if get_origin(tp) is Annotated:
        return _numeric(args[0])
    if not args or any(a is bool for a in args):
        return False
    return all(_numeric(a) for a in args) if get_origin(tp) in (tuple, list, Union, UnionType) else False


_VOLTS = "valve inputs are 0..10 V or +-10 V and 24 V is the supply: beyond +-24 V is a typo"


class GasConfig(Strict):
    p_supply: Annotated[float, plausible(None, 1.2e6,
            "cylinders and proportional valves are rated to 10 bar gauge")] = Field(
        7.013e5, gt=0, description="supply pressure, Pa absolute; above p_atm, at most 12 bar abs: cylinders "
        "and proportional valves (DSNU, MPYE) are rated to 10 bar gauge")
    p_atm: Annotated[float, plausible(5.0e4, 1.1e5,
            "0.5 bar (5500 m altitude) .. 1.1 bar (above any weather high)")] = Field(
        1.013e5, gt=0, description="ambient pressure, Pa absolute; 0.5 bar (5500 m altitude) .. 1.1 bar")
    temperature: Annotated[float, plausible(233.0, 373.0,
            "-40 .. 100 C, beyond what pneumatic seals are rated for")] = Field(
        293.0, gt=0, description="ambient temperature T_atm, K; 233 .. 373 K (-40 .. 100 C)")
    gas_constant: Annotated[float, plausible(50.0, 4200.0, "SF6 (57) .. hydrogen (4124); air 287")] = Field(
        287.0, gt=0, description="specific gas constant R, J/(kg K); 50 .. 4200 (SF6 .. hydrogen)")
    kappa: Annotated[float, plausible(1.05, None,
            "real gases have 1.05 .. 1.67; near 1 the flow constant C2 ~ 1/sqrt(k - 1) "
                     "loses its precision")] = Field(
        1.4, gt=1.0, lt=2.0, description="ratio of specific heats k; 1.05 .. 1.67 for real gases (air 1.4)")
    alpha: Annotated[float, plausible(1.0, None, "between isothermal (1) and adiabatic (k)")] = Field(
        1.2, gt=0, le=2.0, description="polytropic coefficient for piston motion in (3); 1 (isothermal) .. k")
    alpha_in: Annotated[float, plausible(1.0, None, "between isothermal (1) and adiabatic (k)")] = Field(
        1.4, gt=0, le=2.0, description="coefficient for inflow in (3); 1 .. k")
    alpha_out: Annotated[float, plausible(1.0, None, "between isothermal (1) and adiabatic (k)")] = Field(
        1.0, gt=0, le=2.0, description="coefficient for outflow in (3); 1 .. k")

    @model_validator(mode="after")
    def _supply_above_atm(self):
        if self.p_supply <= self.p_atm:
            raise ValueError(f"p_supply must be above p_atm (got {self.p_supply} <= {self.p_atm})")
        return self


class CylinderConfig(Strict):
    bore: Annotated[float, plausible(1.0e-3, 0.2, "catalogue cylinders have 1 mm .. 200 mm")] = Field(
        0.010, gt=0, description="piston diameter, m; 1 mm .. 200 mm (2.5 mm micro cylinders .. ISO 15552)")
    rod: Annotated[float, plausible(None, 0.1, "thinner than the bore, at most 100 mm")] = Field(
        0.004, gt=0, description="rod diameter, m; thinner than the bore, at most 100 mm")
    stroke: Annotated[float, plausible(5.0e-3, 1.0, "catalogue strokes are 5 mm .. 1 m")] = Field(
        0.050, gt=0, description="stroke L, m; 5 mm .. 1 m")
    dead_volume: Annotated[float, plausible(1.0e-8, 1.0e-3,
            "0.01 cm3 (a port drilled into the cylinder) .. 1 l (long hoses, a "
                           "tank)")] = Field(
        1.3e-6, gt=0, description="dead volume V0 per chamber, m^3; 0.01 cm3 (a drilled port) .. 1 l (long hoses)")
    piston_mass: Annotated[float, plausible(None, 10.0, "a 200 mm piston with a long rod weighs less")] = Field(
        0.015, ge=0, description="moving mass of piston and rod M_p, kg; at most 10 kg")

    @model_validator(mode="after")
    def _rod_in_bore(self):
        if self.rod >= self.bore:
            raise ValueError(f"rod must be thinner than bore (got rod {self.rod} >= bore {self.bore})")
        return self


class ValveConfig(Strict):
    area_max: Annotated[float, plausible(1.0e-8, 1.0e-4,
            "0.01 mm2 (micro valves) .. 100 mm2 (1/2 inch valves)")] = Field(
        2.083e-6, gt=0, description="orifice area at full spool opening, m^2 (with c_f 0.8: c_f A_max 1.666 mm^2, "
        "the MPYE-5-M5's 100 l/min ANR; config/joint.yaml); 0.01 mm2 .. 100 mm2 (micro valves .. 1/2 inch valves)")
    discharge_coefficient: Annotated[float, plausible(0.1, None,
            "real orifices have 0.1 .. 1 (sharp-edged: about 0.6)")] = Field(
        0.8, gt=0, le=1.0, description="attenuation factor c_f in (4); 0.1 .. 1")
    leak_fraction: float = Field(0.015, ge=0, lt=0.2,
                                 description="orifice area of every path at the centre, as a fraction of area_max")
    leak_overlap: Annotated[float, plausible(0.001, None,
            "a spool overlap below 0.1 % of its travel is below machining "
                            "tolerance")] = Field(
        0.05, gt=0, le=0.5, description="spool travel (fraction of full) over which a closing path's leak "
        "vanishes; 0.001 .. 0.5")
    u_min: Annotated[float, plausible(-24.0, 24.0,
            _VOLTS)] = Field(0.0, description="lowest valve voltage, V; within +-24 V")
    u_max: Annotated[float, plausible(-24.0, 24.0,
            _VOLTS)] = Field(10.0, description="highest valve voltage, V; within +-24 V")
    u_center: Annotated[float, plausible(-24.0, 24.0,
            _VOLTS)] = Field(5.0, description="voltage of the closed centre position, V")
    spool_frequency: Annotated[float, plausible(1.0, 2000.0,
            "1 Hz .. 2 kHz (fast servo valves reach a few hundred Hz)")] = Field(
        100.0, gt=0, description="spool natural frequency, Hz; 1 Hz .. 2 kHz; the plant's step must resolve it")
    spool_damping: Annotated[float, plausible(0.05, 10.0,
            "a spool is damped between 0.05 and 10 times critically")] = Field(
        0.7, gt=0, description="spool damping ratio; 0.05 .. 10")
    flow_linear_above: float = Field(0.999, gt=0.5283, lt=1.0,
                                     description="pressure ratio above which the flow function is linearised to 0 at 1")
    safe_voltage: list[Annotated[float, derived("in [u_min, u_max] (ValveConfig._voltage_order)",
                                                lower=True)]] | None = Field(None, min_length=2, max_length=2,
                                             description="[u1, u2] of the safe state, V, written on every fault and "
                                             "exit path and armed in hardware where it can be; default: both at "
                                             "u_center (closed valves)")
    safe_off_centre: bool = Field(False, description="allow a safe_voltage away from the closed centre (the "
                                  "valves then move the joint in the safe state); off unless you mean it")

    @model_validator(mode="after")
    def _voltage_order(self):
        if not (self.u_min < self.u_center < self.u_max):
            raise ValueError(f"need u_min < u_center < u_max (got {self.u_min}, {self.u_center}, {self.u_max})")
        for i, u in enumerate(self.safe_voltage or ()):
            if not self.u_min <= u <= self.u_max:
                raise ValueError(f"safe_voltage[{i}] must lie in the valve's range [u_min, u_max] = "
                                 f"[{self.u_min:g}, {self.u_max:g}] V (got {u:g})")
            if abs(u - self.u_center) > SAFE_CENTRE_TOLERANCE and not self.safe_off_centre:
                raise ValueError(f"safe_voltage[{i}] must be the closed centre u_center = {self.u_center:g} V "
                                 f"within {SAFE_CENTRE_TOLERANCE:g} V (got {u:g}); an open valve in the safe state "
                                 f"moves the joint: set safe_off_centre: true only if that is what you want")
        return self

    @property
    def safe_command(self) -> tuple[float, float]:
        """The one safe command (u1, u2), V, of every fault and exit path."""
        if self.safe_voltage is None:
            return (self.u_center, self.u_center)
        return (float(self.safe_voltage[0]), float(self.safe_voltage[1]))


class LinkConfig(Strict):
    pulley_radius: Annotated[float, plausible(1.0e-3, 0.5, "1 mm .. 0.5 m")] = Field(
        0.018, gt=0, description="tendon radius r on the pulley, m; 1 mm .. 0.5 m")
    inertia: Annotated[float, plausible(1.0e-7, 10.0,
            "1e-7 (a bare 10 mm pulley) .. 10 kg m^2 (a 1 m arm of 10 kg)")] = Field(
        3.0e-4, gt=0, description="inertia J of pulley and link about the axis, kg m^2; 1e-7 (a bare 10 mm "
        "pulley) .. 10 (a 1 m arm of 10 kg); the plant's step must resolve contact and end stop on it")
    mass: Annotated[float, plausible(None, 100.0,
            "at most 100 kg")] = Field(0.10, ge=0, description="link mass M_j, kg; <= 100 kg")
    com_distance: Annotated[float, plausible(None, 2.0, "at most 2 m")] = Field(
        0.05, ge=0, description="distance l_CM of the centre of mass from the axis, m; at most 2 m")
    gravity: Annotated[float, plausible(None, 30.0, "at most 3 g")] = Field(
        G_STANDARD, ge=0, description="gravitational acceleration, m/s^2 (0 disables gravity; at most 3 g)")


class TendonConfig(Strict):
    force_min: Annotated[float, derived("below force_max (PlantConfig._tension_range)")] = Field(
        5.0, gt=0, description="lowest allowed tendon tension F_min, N (no slack)")
    force_max: Annotated[float, derived("below the cylinder's pull at supply (PlantConfig._tension_range)")] = Field(
        34.0, gt=0, description="highest allowed tendon tension F_max, N; below what the "
                             "cylinder can pull at supply pressure (checked)")


class EndStopConfig(Strict):
    stiffness: Annotated[float, plausible(None, 1.0e6, "at most 1e6")] = Field(
        200.0, ge=0, description="end stop stiffness at the stroke ends, N m/rad; stiff enough to hold the full "
        "cylinder torque within the margin (checked), at most 1e6, resolved by the plant's step (checked)")
    damping: Annotated[float, plausible(None, 1.0e4, "at most 1e4")] = Field(
        2.0, ge=0, description="end stop damping, N m s/rad; at most 1e4, resolved by the plant's step (checked)")
    margin: Annotated[float, derived("below half the stroke (PlantConfig._tension_range)")] = Field(
        0.002, ge=0, description="piston travel before the stroke end where the stop engages, m")


class PlantConfig(Strict):
    """The physical joint: two cylinders, two valves, tendons, pulley and link."""

    gas: GasConfig = GasConfig()
    cylinder: CylinderConfig = CylinderConfig()
    valve: ValveConfig = ValveConfig()
    link: LinkConfig = LinkConfig()
    tendon: TendonConfig = TendonConfig()
    end_stop: EndStopConfig = EndStopConfig()

    @model_validator(mode="after")
    def _tension_range(self):
        p = ModelParams.from_config(self)
        t = self.tendon
        if t.force_min >= t.force_max:
            raise ValueError(f"tendon.force_min must be below tendon.force_max (got {t.force_min} >= {t.force_max})")
        if t.force_max >= p.F_pull_max:
            raise ValueError(f"tendon.force_max must be below the largest tension the cylinder can make "
                             f"({p.F_pull_max:.1f} N at supply pressure) (got {t.force_max})")
        if self.end_stop.margin >= self.cylinder.stroke / 2:
            raise ValueError(f"end_stop.margin must be below half the stroke (got {self.end_stop.margin})")
        # the stops must hold what the cylinders and gravity can push before a piston reaches its
        # stroke end (beyond it the chamber volumes of the model run out, and the plant diverges)
        e = self.end_stop
        travel = e.margin / p.r
        tau = p.r * (p.F_pull_max + (p.P_sup - p.P_atm) * p.A1) + p.gml
        if e.stiffness * travel < tau:
            raise FieldProblems([([("end_stop", "stiffness"), ("end_stop", "margin")],
                                  f"the end stops cannot hold the cylinders: k_stop x margin / r = {e.stiffness:g} x "
                                  f"{e.margin:g} / {p.r:g} = {e.stiffness * travel:.3g} N m at the stroke end, below "
                                  f"the largest torque of both cylinders and gravity, {tau:.3g} N m; need k_stop >= "
                                  f"{tau / travel:.3g} N m/rad" if travel > 0 else
                                  "the end stops cannot hold the cylinders with margin 0: they must engage before "
                                  "the stroke end")])
        return self


class ModelParams(NamedTuple):
    """Flat float parameters of the model equations (SI); derived, never edited by hand."""

    # gas
    P_sup: float
    P_atm: float
    T: float
    R: float
    kappa: float
    alpha: float
    alpha_in: float
    alpha_out: float
    C1: float  # choked flow constant of Psi
    C2: float  # subsonic flow constant of Psi
    r_crit: float  # critical pressure ratio
    r_lin: float  # start of the linear branch of Psi
    psi_lin_slope: float  # Psi(r_lin) / (1 - r_lin)
    inv_sqrt_T: float
    psi_poly: tuple  # polynomial fit of Psi's subsonic branch, see hal.model.gas.psi_poly_coefficients
    psi_s_sum: float
    psi_s_inv_span: float
    # cylinder
    A1: float
    A2: float
    Ar: float
    L: float
    V0: float
    M_p: float
    # valve
    cfA_max: float  # c_f * area_max
    leak: float  # leak_fraction
    leak_overlap: float
    u_min: float
    u_max: float
    u_center: float
    u_half: float  # voltage from the centre to full opening
    w_spool: float  # rad/s
    z_spool: float
    # link and tendons
    r: float
    J_c: float  # J + 2 M_p r^2, (1)
    gml: float  # M_j * g * l_CM
    F_min: float
    F_max: float
    F_pull_max: float  # tension with rod side at supply, bore side at atmosphere
    # end stops
    q_stop: float  # angle where the end stop engages (symmetric)
    k_stop: float
    d_stop: float

    @classmethod
    def from_config(cls, c: PlantConfig) -> "ModelParams":
        """The parameters of a plant config, memoised on its values: one command derives them
        ~14 times (each validation of a config, the plant, the controller's copy, the watchdog)."""
        key = c.model_dump_json()
        p = _FROM_CONFIG.get(key)
        if p is None:
            if len(_FROM_CONFIG) >= 64:
                _FROM_CONFIG.clear()
            p = _FROM_CONFIG[key] = cls._derive(c)
        return p

    @classmethod
    def _derive(cls, c: PlantConfig) -> "ModelParams":
        g, cy, v, lk = c.gas, c.cylinder, c.valve, c.link
        k = g.kappa
        r_crit = (2.0 / (k + 1.0)) ** (k / (k - 1.0))
        C1 = math.sqrt(k / g.gas_constant * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))
        C2 = math.sqrt(2.0 * k / (g.gas_constant * (k - 1.0)))
        rl = v.flow_linear_above
        psi_rl = C2 * rl ** (1.0 / k) * math.sqrt(1.0 - rl ** ((k - 1.0) / k))
        A1 = math.pi * cy.bore ** 2 / 4.0
        Ar = math.pi * cy.rod ** 2 / 4.0
        A2 = A1 - Ar
        r = lk.pulley_radius
        F_pull_max = -g.p_atm * A1 + g.p_supply * A2 + g.p_atm * Ar
        half = cy.stroke / 2.0
        p = cls(
            P_sup=g.p_supply, P_atm=g.p_atm, T=g.temperature, R=g.gas_constant, kappa=k,
            alpha=g.alpha, alpha_in=g.alpha_in, alpha_out=g.alpha_out,
            C1=C1, C2=C2, r_crit=r_crit, r_lin=rl, psi_lin_slope=psi_rl / (1.0 - rl),
            inv_sqrt_T=1.0 / math.sqrt(g.temperature), psi_poly=(0.0,), psi_s_sum=0.0, psi_s_inv_span=0.0,
            A1=A1, A2=A2, Ar=Ar, L=cy.stroke, V0=cy.dead_volume, M_p=cy.piston_mass,
            cfA_max=v.discharge_coefficient * v.area_max, leak=v.leak_fraction, leak_overlap=v.leak_overlap,
            u_min=v.u_min, u_max=v.u_max, u_center=v.u_center,
            u_half=min(v.u_max - v.u_center, v.u_center - v.u_min),
            w_spool=2.0 * math.pi * v.spool_frequency, z_spool=v.spool_damping,
            r=r, J_c=lk.inertia + 2.0 * cy.piston_mass * r * r, gml=lk.mass * lk.gravity * lk.com_distance,
            F_min=c.tendon.force_min, F_max=c.tendon.force_max, F_pull_max=F_pull_max,
            q_stop=(half - c.end_stop.margin) / r, k_stop=c.end_stop.stiffness, d_stop=c.end_stop.damping,
        )
        lo, hi = math.sqrt(1.0 - rl), math.sqrt(1.0 - r_crit)
        return p._replace(psi_poly=_psi_poly(p), psi_s_sum=lo + hi, psi_s_inv_span=1.0 / (hi - lo))

    @property
    def tau_max(self) -> float:
        """Largest joint torque with both tendons inside [F_min, F_max]: r (F_max - F_min)."""
        return self.r * (self.F_max - self.F_min)

    @property
    def q_limit(self) -> float:
        """Joint angle at which a piston reaches its stroke end."""
        return self.L / 2.0 / self.r


_FROM_CONFIG: dict[str, ModelParams] = {}
_PSI_POLY: dict[tuple[float, float, float], tuple] = {}


def _psi_poly(p: ModelParams) -> tuple:
    """The fit of Psi for p's gas, memoised: it depends only on kappa, R and the start of the
    linear branch, and is slow enough to count in a command's start-up (4001 evaluations of
    psi_exact and a least-squares fit; docs/design.md, "Start-up and exit"), while a config
    is validated with several ModelParams."""
    from hal.model.gas import psi_poly_coefficients  # needs the scalar fields of p

    key = (p.kappa, p.R, p.r_lin)
    if key not in _PSI_POLY:
        if len(_PSI_POLY) >= 64:
            _PSI_POLY.clear()
        _PSI_POLY[key] = psi_poly_coefficients(p)
    return _PSI_POLY[key]
