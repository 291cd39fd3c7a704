"""The root config schema and `load_config`: one validated, typed object per run.

The root config names no driver. The sections owned by `hal` (the physical `plant`; the
plant simulation's `sil:`, which every simulated driver reads; each driver's own section:
`can`, `daqmx`, or a lab's driver from an installed package) are defined there, and this module
composes them with the runtime's own sections, whose schemas live in `pneuctl.schema`. Every
driver section comes from `hal.registry` (`sections`: the simulation's and each
`DriverSpec`'s), so adding a driver edits no file here; after validation the registry adds the
checks of the selected driver's sections (`check_start`: e.g. that the simulated plant starts
stable; `check_config`: e.g. sil's RK4 step against the loop period, a CAN bus-load budget) and
their summary lines.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from functools import lru_cache
from typing import Annotated, Any

import pydantic
from pydantic import Field, create_model, field_validator, model_validator

from hal import registry
from hal.configfile import (
    ConfigError,
    ConfigTree,
    FieldProblems,
    deep_merge,
    error_message,
    load_tree,
    parse_sets,
    shorten,
    validate,
    with_sets,
)
from hal.model.params import ModelParams, PlantConfig, Strict, derived, plausible
from pneuctl.control.config import ControllerConfig, SupervisorConfig
from pneuctl.control.limits import JointLimits, LimitError, LimitsConfig
from pneuctl.schema.bounds import controller_problems, watchdog_problems
from pneuctl.schema.realtime import RealtimeConfig
from pneuctl.schema.watchdog import WatchdogConfig, plausibility_limits, sensor_model_of

__all__ = ["Config", "ConfigError", "LoopConfig", "OperatorConfig", "config_model", "load_config"]


class LoopConfig(Strict):
    period: Annotated[float, plausible(5.0e-5, None, "the loop's Python around its compiled step takes tens of us "
                                       "per cycle")] = Field(
        4.0e-4, gt=0, le=0.1, description="control cycle time Ts, s (paper: 0.4 ms); 50 us .. 0.1 s")
    realtime: RealtimeConfig = RealtimeConfig()


class SetpointConfig(Strict):
    position: Annotated[float, derived("inside the soft angle limits (Config._limit_problems)", lower=True)] = Field(
        0.0, description="desired trajectory q_d2 at start, rad")
    torque: Annotated[float, derived("within +-tau_max (Config._limit_problems)", lower=True)] = Field(
        0.0, description="desired contact torque tau_d_f at start, N m")
    stiffness_ramp: float = Field(0.0, ge=0, le=60.0, description="a commanded stiffness change follows a quintic "
                                  "ramp over this long, s (0: the new stiffness from the next cycle)")


Id = Annotated[int, Field(ge=0, le=2 ** 32 - 2)]  # a uid or gid: uid_t, without (uid_t) -1


class OperatorConfig(Strict):
    """The operator socket of `pneuctl run` (pneuctl.operator.endpoint and .server): where it is, who may
    use it, and the bounds that keep any client from costing the loop its timing."""

    enabled: bool = Field(True, description="open the operator socket while `pneuctl run` runs")
    socket: str | None = Field(None, description="path of the Unix socket; default "
                               "$XDG_RUNTIME_DIR/pneuctl/NAME.sock (NAME: the config's name), else a private "
                               "directory under /run or the temp folder")
    group: Id | str | None = Field(None, description="a group (name or gid) that may reach the socket "
                                    "(directory 0710, socket 0660); default owner-only (0700, 0600)")
    command_uids: list[Id] = Field([], description="uids allowed to command, besides the loop's own user")
    command_gids: list[Id] = Field([], description="gids whose members may command")
    observe_uids: list[Id] = Field([], description="uids allowed to observe (status, watch)")
    observe_gids: list[Id] = Field([], description="gids whose members may observe")
    max_message: int = Field(4096, ge=256, le=65536, description="longest request line, bytes (longer ones are "
                             "refused unread and the connection closed)")
    max_clients: int = Field(8, ge=1, le=256, description="connections at once")
    rate: float = Field(50.0, gt=0, le=10000.0, description="requests per second per client process (its "
                        "connections share them), sustained")
    burst: int = Field(50, ge=1, le=10000, description="requests a client process may send at once above the rate")
    idle_timeout: float = Field(300.0, gt=0, le=86400.0, description="a connection with no request for this "
                                "long is closed, s")
    reply_timeout: float = Field(2.0, gt=0, le=60.0, description="how long a command waits for the loop to take "
                                 "it before the client is told it was not, s")


class Config(Strict):
    """A whole run: which driver, the loop, the physical joint, the controller and the runtime.

    The sections of the drivers (the simulation's `sil:`, a driver's own) are added by
    `config_model()`, from the registry; load configs through it (`load_config`)."""

    name: str | None = Field(None, description="a name for this rig or run, shown in logs")
    description: str | None = None
    driver: str = Field(description="I/O backend: a registered driver (hal.registry), e.g. sil")
    loop: LoopConfig = LoopConfig()
    # a factory, not an instance: building one derives the model (numba's fit of Psi), which
    # importing this module must not do
    plant: PlantConfig = Field(default_factory=PlantConfig)
    controller: ControllerConfig = ControllerConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    watchdog: WatchdogConfig = WatchdogConfig()
    setpoints: SetpointConfig = SetpointConfig()
    limits: LimitsConfig = LimitsConfig()
    operator: OperatorConfig = OperatorConfig()

    @field_validator("driver")
    @classmethod
    def _known_driver(cls, v: str) -> str:
        names = registry.available()
        if v not in names:
            raise ValueError(f"must be one of {', '.join(names)} (got {shorten(repr(v))})")
        return v

    @model_validator(mode="after")
    def _driver_sections(self):
        # the selected driver's sections default to their schemas' defaults when not given
        models = registry.sections()
        for section in registry.sections_of(self.driver):
            if getattr(self, section, None) is None and models.get(section) is not None:
                object.__setattr__(self, section, models[section]())
        return self

    @property
    def driver_section(self):
        """The validated config section of the selected driver (None if it has none)."""
        spec = registry.specs()[self.driver]
        return getattr(self, spec.section, None) if spec.section else None

    @property
    def simulation(self):
        """The plant simulation's section when the driver is simulated (None otherwise)."""
        sim = registry.simulation(self.driver)
        return getattr(self, sim.section, None) if sim is not None else None

    @model_validator(mode="after")
    def _controller_model(self):
        _ = self.controller_plant  # validate the overrides now, not at start-up of a run
        return self

    @model_validator(mode="after")
    def _can_start(self):
        """Cross-field checks, so that every config that validates can start and run."""
        P = self.model
        C = self.controller_model  # the watchdog's limits come from the controller's copy
        wd = self.watchdog
        # the driver's sections against the rest (a simulated plant must start and stay stable)
        problems: list = registry.check_start(self.driver, self)
        if wd.pressure_min >= P.P_atm:
            problems.append(([("watchdog", "pressure_min"), ("plant", "gas", "p_atm")],
                             f"must be below the ambient p_atm = {P.P_atm:g} Pa, or a vented chamber is a fault "
                             f"(got {wd.pressure_min:g})"))
        if wd.pressure_margin > C.P_sup:
            problems.append(([("watchdog", "pressure_margin")],
                             f"must be at most p_supply = {C.P_sup:g} Pa: a limit above twice the supply is no "
                             f"plausibility check (got {wd.pressure_margin:g})"))
        F_P = self.controller.allocation.pretension
        if F_P is not None and not C.F_min < F_P < C.F_max:
            problems.append(([("controller", "allocation", "pretension")],
                             f"must lie inside (F_min, F_max) = ({C.F_min:g}, {C.F_max:g}) N of the controller's "
                             f"model (got {F_P:g})"))
        else:
            problems += self._limit_problems()
            problems += controller_problems(self, C, JointLimits.from_config(self).tau_max)
        problems += watchdog_problems(self, C)
        if problems:
            raise FieldProblems(problems)
        return self

    def _limit_problems(self) -> list:
        """Set points and impedance against the joint's limits (pneuctl.control.limits)."""
        lim = JointLimits.from_config(self)
        out = []
        imp = self.controller.impedance
        checks = [(("setpoints", "position"), lambda f: lim.angle(f, self.setpoints.position)),
                  (("setpoints", "torque"), lambda f: lim.torque(f, self.setpoints.torque)),
                  (("controller", "impedance", "stiffness"), lambda f: lim.stiffness(f, imp.stiffness))]
        if imp.damping is not None:
            checks.append((("controller", "impedance", "damping"), lambda f: lim.damping(f, imp.damping)))
        if imp.damping_ratio is not None:
            checks.append((("controller", "impedance", "damping_ratio"),
                           lambda f: lim.damping_ratio(f, imp.damping_ratio, min(imp.stiffness, lim.k_max))))
        for loc, check in checks:
            try:
                check(loc[-1])
            except LimitError as e:
                out.append(([loc], str(e).split(": ", 1)[1]))
        return out

    @property
    def model(self) -> ModelParams:
        """The plant's physical parameters in the form the model equations take."""
        return ModelParams.from_config(self.plant)

    @property
    def controller_plant(self) -> PlantConfig:
        """The controller's parameter copy: `plant` with `controller.model` merged over it."""
        over = self.controller.model
        if not over:
            return self.plant
        try:
            return PlantConfig.model_validate(deep_merge(self.plant.model_dump(), over))
        except pydantic.ValidationError as e:  # report under controller.model, each error on its field
            problems: list = []
            for err in e.errors(include_url=False):
                loc = ("controller", "model") + tuple(err["loc"])
                inner = (err.get("ctx") or {}).get("error")
                if isinstance(inner, FieldProblems):
                    problems += [([loc + tuple(c) for c in locs], msg) for locs, msg in inner.problems]
                else:
                    problems.append((loc, error_message(err)))
            raise FieldProblems(problems) from None

    @property
    def controller_model(self) -> ModelParams:
        return ModelParams.from_config(self.controller_plant)


@lru_cache(maxsize=1)
def config_model() -> type[Config]:
    """Config with the section of every registered driver (plug-ins included) and the plant
    simulation's."""
    extra = {name: (model | None, None) for name, model in registry.sections().items()
             if name not in Config.model_fields}
    return create_model("Config", __base__=Config, **extra) if extra else Config


def check_driver(cfg: Config, tree: ConfigTree) -> list[str]:
    """The checks of the selected driver's sections (the simulation's, its own); one error line
    each (file blamed as for validation errors). Returns their summary lines."""
    chk = registry.check_config(cfg.driver, cfg)
    lines = []
    for path, msg in chk.errors:
        loc = tuple(path.split(".") if path else ())
        origin = tree.origin(loc)
        lines.append(f"{origin[0] if origin else tree.file}: {'.'.join(loc) or 'driver'}: {msg}")
    if lines:
        raise ConfigError(lines)
    return chk.summary


def validate_config(tree: ConfigTree) -> Config:
    """Validate a merged tree into the root config, including the driver's own checks."""
    cfg = validate(config_model(), tree)
    check_driver(cfg, tree)
    return cfg


# Top-level keys that only a scenario has (pneuctl.experiments.scenario.Scenario; a test keeps
# the two in step). A file with some of them and no key only a config has is a scenario.
SCENARIO_ONLY_KEYS = frozenset({"config", "duration", "overrides", "seed", "trajectory", "torque",
                                "environment", "commands", "faults", "metrics", "expect", "notes"})


def config_only_keys() -> frozenset:
    """Top-level keys only a config has: its sections, the registered drivers' included."""
    return frozenset(config_model().model_fields) - {"name", "description"}


def file_kind(keys) -> str | None:
    """"config" or "scenario" when a file's top-level keys say which it is, else None."""
    keys = set(keys)
    scenario, config = keys & SCENARIO_ONLY_KEYS, keys & config_only_keys()
    if scenario and not config:
        return "scenario"
    if config and not scenario:
        return "config"
    return None


def has_keys(keys, which: frozenset, first: tuple = ()) -> str:
    """Up to three of `keys` that are in `which` (those in `first` first), for a message."""
    found = [k for k in first if k in keys] + [k for k in keys if k in which and k not in first]
    return ", ".join(found[:3]) + (", ..." if len(found) > 3 else "")


def refuse_scenario_files(tree: ConfigTree, sim_hint: bool = True) -> None:
    """ConfigError (one line) when a file of a config's tree is a scenario, not a config."""
    for f, keys in tree.keys.items():
        if file_kind(keys) == "scenario":
            hint = (f"; run a scenario with `pneuctl sim {f}`" if sim_hint and f == tree.file else
                    "; a config names its driver and sets sections such as plant and sil")
            has = has_keys(keys, SCENARIO_ONLY_KEYS, ("config", "duration"))
            raise ConfigError(f"{f}: this is a scenario (it has {has}), but a config file is expected here{hint}")


PLACEHOLDER = re.compile(r"#.*\bPLACEHOLDER\b")


def placeholder_warnings(tree: ConfigTree) -> list[str]:
    """A warning for every value whose line in its file is marked `# PLACEHOLDER` (the shipped
    rig.yaml marks its channel names so): it has to be set to the rig's own before a run, and
    `ok` must not read as if it had been."""
    from hal.boundedread import UnreadableFile, read_text
    from hal.configfile import MAX_FILE_BYTES

    lines: dict[str, list[str]] = {}
    out = []
    for loc, (fname, line) in sorted(tree.origins.items(), key=lambda kv: kv[1]):
        if fname not in lines:
            try:
                lines[fname] = read_text(fname, "config file", MAX_FILE_BYTES).splitlines()
            except (UnreadableFile, OSError):
                lines[fname] = []
        text = lines[fname][line - 1] if 0 < line <= len(lines[fname]) else ""
        value: Any = tree.data
        for part in loc:
            value = value.get(part) if isinstance(value, dict) else None
        if PLACEHOLDER.search(text) and value is not None and not isinstance(value, dict):
            out.append(f"warning: {fname}: line {line}: {'.'.join(map(str, loc))}: {shorten(repr(value))} is "
                       f"marked PLACEHOLDER there; set it to this rig's own before a run")
    return out


def load_tree_and_config(path: str | os.PathLike, sets: Sequence[str] = ()) -> tuple[ConfigTree, Config]:
    tree = load_tree(path)
    refuse_scenario_files(tree)
    tree = with_sets(tree, parse_sets(sets))
    return tree, validate_config(tree)


def load_config(path: str | os.PathLike, sets: Sequence[str] = ()) -> Config:
    """Load and validate a config file, with `--set KEY=VALUE` items over it; ConfigError with
    one line per problem."""
    return load_tree_and_config(path, sets)[1]


def summary(cfg: Config, tree: ConfigTree) -> list[str]:
    """A one-screen account of a config: what runs, and the numbers derived from it."""
    P = cfg.model
    pl = cfg.plant
    Ts = cfg.loop.period
    bases = [f for f in tree.files if f != tree.file]
    lines = [f"file        {tree.file}" + (f" (extends {', '.join(bases)})" if bases else "")]
    if cfg.name:
        lines.append(f"name        {cfg.name}")
    lines += [
        f"driver      {cfg.driver}",
        f"cycle       {Ts * 1e3:.3f} ms ({1.0 / Ts:.0f} Hz)",
        f"tau_max     {P.tau_max:.3f} N m = r (F_max - F_min) = {P.r * 1e3:.1f} mm x "
        f"({P.F_max:g} - {P.F_min:g}) N",
        f"tension     {P.F_min:g} .. {P.F_max:g} N allowed; the cylinder pulls up to {P.F_pull_max:.1f} N "
        f"at supply",
        f"cylinder    A1 {P.A1 * 1e6:.1f} mm2, A2 {P.A2 * 1e6:.1f} mm2, Ar {P.Ar * 1e6:.1f} mm2, stroke "
        f"{P.L * 1e3:.0f} mm -> |q| <= {P.q_limit:.3f} rad ({math.degrees(P.q_limit):.1f} deg)",
        f"chambers    V0 {P.V0 * 1e6:.2f} cm3; bore side up to {(P.V0 + P.A1 * P.L) * 1e6:.2f} cm3",
        f"link        J_c {P.J_c:.3e} kg m2, gravity up to {P.gml:.3f} N m "
        f"({100 * P.gml / P.tau_max:.0f} % of tau_max)",
        f"valve       c_f A_max {P.cfA_max * 1e6:.2f} mm2, centre leak {100 * P.leak:.1f} %, spool "
        f"{P.w_spool / 2 / math.pi:.0f} Hz / zeta {P.z_spool:g}",
        f"gas         supply {P.P_sup / 1e5:.3f} bar abs ({(P.P_sup - P.P_atm) / 1e5:.2f} bar gauge), "
        f"T {P.T:g} K, alpha {pl.gas.alpha:g} / in {pl.gas.alpha_in:g} / out {pl.gas.alpha_out:g}",
    ]
    lines += JointLimits.from_config(cfg).lines()
    lines += check_driver(cfg, tree)
    # the sensor plausibility limits derived from this config (pneuctl/schema/plausibility.py)
    lim = plausibility_limits(cfg.watchdog, cfg.controller_model, Ts, sensor_model_of(cfg))
    lines += [f"watchdog    {line}" for line in lim.describe()]
    return lines
