"""The `pneuctl` command line."""

from __future__ import annotations

import copy
import math
import os
import sys
from pathlib import Path


def _interrupted_line(kind, value, tb) -> None:
    """A Ctrl-C before any command ran (while Python imports this module): one line, not
    Python's traceback; the process still ends by SIGINT, as the shell expects."""
    if issubclass(kind, KeyboardInterrupt):
        print("pneuctl: interrupted while starting; nothing was started", file=sys.stderr)
    else:
        sys.__excepthook__(kind, value, tb)


if __name__ == "__main__" or Path(sys.argv[0]).name == "pneuctl":  # only as the command line, never on import
    sys.excepthook = _interrupted_line

import click  # noqa: E402  (after the hook: these imports are most of the command line's start)

from hal.configfile import ConfigError  # noqa: E402
from pneuctl.system import startup  # noqa: E402

EXIT_USAGE = 2  # a bad config or argument, or a run that could not start (one line: why)
EXIT_FAULT = 3  # a fault latched (run), or a scenario did not go as it declares (sim)
EXIT_INTERRUPTED = 130  # a second Ctrl-C (the shell's 128 + SIGINT)


class Number(click.ParamType):
    """Every numeric option's type: a finite number (click's FloatRange lets nan and inf
    through, and a huge --seconds would hold the machine) inside [lo, hi] (`lo_open`: above
    lo), or one line naming the option, the value and what is allowed."""

    def __init__(self, lo: float | None = None, hi: float | None = None, *, integer: bool = False,
                 lo_open: bool = False, unit: str = ""):
        self.lo, self.hi, self.integer, self.lo_open, self.unit = lo, hi, integer, lo_open, unit
        self.name = "INTEGER" if integer else (unit.upper() or "NUMBER")

    def _what(self) -> str:
        kind = "an integer" if self.integer else "a finite number" + (f" of {self.unit}" if self.unit else "")
        if self.lo is not None and self.hi is not None:
            return f"{kind} in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"
        if self.lo is not None:
            return f"{kind} {'>' if self.lo_open else '>='} {self.lo:g}"
        return kind if self.hi is None else f"{kind} <= {self.hi:g}"

    def convert(self, value, param, ctx):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            v = value
        else:
            try:
                v = int(str(value).strip(), 10) if self.integer else float(value)
            except ValueError:
                noun = "an integer" if self.integer else "a number" + (f" of {self.unit}" if self.unit else "")
                self.fail(f"must be {noun} (got {_cut(value)!r})", param, ctx)
        if self.integer and not isinstance(v, int):
            self.fail(f"must be {self._what()} (got {_cut(value)})", param, ctx)
        bad = (not math.isfinite(v) or (self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo))
               or (self.hi is not None and v > self.hi))
        if bad:
            self.fail(f"must be {self._what()} (got {_cut(value)})", param, ctx)
        return v


# a duration: finite, > 0, and at most a week: a longer run is one without --duration (until
# Ctrl-C or SIGTERM), and 1e300 s is a typing error that would hold the machine
SECONDS = Number(0.0, 7 * 86400.0, lo_open=True, unit="seconds")


def _cut(value, n: int = 40) -> str:
    t = str(value)
    return t if len(t) <= n else t[:n] + "..."


def _check_duration(duration: float | None, period: float, longest: float | None = None) -> None:
    """--duration against the config: at least one cycle, and no longer than a scenario."""
    if duration is None:
        return
    if duration < period:
        _fail([f"--duration: must be at least one cycle, {period * 1e3:g} ms (got {duration:g} s)"])
    if longest is not None and duration > longest + 1e-12:
        _fail([f"--duration: the scenario lasts {longest:g} s; {duration:g} s would run past its end "
               f"(give at most {longest:g})"])


def _fail(lines: list[str]) -> None:
    for line in lines:
        click.echo(line, err=True)
    sys.exit(EXIT_USAGE)


class _CheckedPath(click.Path):
    """click.Path that refuses a path no file can have: empty (`--record ''` ran without a
    recording, `--out ''` wrote into the current directory), only whitespace, or with a NUL
    character (which the OS cannot take). One line naming the option, as every user error."""

    def convert(self, value, param, ctx):
        if isinstance(value, str):
            why = ("is empty" if not value else "holds only whitespace" if not value.strip()
                   else "holds a NUL character" if "\0" in value else None)
            if why:
                name = param.opts[0] if param is not None and param.opts and param.opts[0].startswith("-") \
                    else (param.human_readable_name if param is not None else "path")
                _fail([f"{name}: the path {why} (got {value!r:.40}); give a file or directory name"])
        return super().convert(value, param, ctx)


class _Command(click.Command):
    """A command whose path parameters are checked (_CheckedPath): every command of the CLI."""

    def __init__(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        for p in self.params:
            if type(p.type) is click.Path:
                p.type = copy.copy(p.type)
                p.type.__class__ = _CheckedPath  # the same settings, one check more


class _Cli(click.Group):
    """The command group; as the process's entry point it exits promptly when done.

    Interpreter teardown after a command has finished is slow, nearly all of it numba's and
    LLVM's objects being finalised after every file is written: a large share of a short
    `pneuctl sim` (measured: docs/design.md, "Start-up and exit"). So when the command line
    is the process (`main()` with no arguments, as the `pneuctl` script calls it) and the
    command ended normally (any exit code), the exit handlers run, the standard streams are
    flushed, and the process ends with `os._exit` and the same code. Not when another thread
    (daemons included) or a child process is still alive (something was not closed: the
    normal teardown waits for it), not for an exception that escaped a command (its
    traceback and teardown go the normal way), not under `CliRunner` (tests pass arguments),
    not with PNEUCTL_NORMAL_EXIT=1 (profilers, coverage). Every command closes its recorder,
    files, console and operator server before it returns.
    """

    command_class = _Command

    def main(self, args=None, *a, **kw):  # type: ignore[no-untyped-def, override]
        try:
            if args is not None or a or kw or os.environ.get("PNEUCTL_NORMAL_EXIT"):
                return super().main(args, *a, **kw)
            startup.process_entry = True
            try:
                super().main()
            except SystemExit as e:
                _exit_promptly(e)
                raise
            return None
        finally:
            startup.release()  # a command that held the garbage collector and opened no session


def _exit_promptly(e: SystemExit) -> None:
    import atexit
    import threading

    code = e.code
    if code is None:
        code = 0
    if not isinstance(code, int):
        return  # a message to print: the normal path prints it
    # daemons too: a recorder or console thread still alive means a close that timed out (a
    # write still in flight), and the normal teardown gives it that much longer
    if any(t.is_alive() for t in threading.enumerate() if t is not threading.main_thread()):
        return
    mp = sys.modules.get("multiprocessing")
    if mp is not None and mp.active_children():
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to save
            pass
    os._exit(code)


@click.group(cls=_Cli, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="pneuctl")
def main() -> None:
    """Controller runtime for a pneumatically actuated antagonistic robot joint."""


def _set_option(f):
    return click.option(
        "--set", "sets", multiple=True, metavar="KEY=VALUE",
        help="a config value over the files, checked like one in a file (repeatable), e.g. "
             "--set plant.valve.area_max=1.5e-6 --set controller.torque_pid.kp=20")(f)


@main.command("check-config")
@click.argument("file", type=click.Path())  # missing files, directories: reported by the loader
@_set_option
def check_config(file: str, sets: tuple[str, ...]) -> None:
    """Validate FILE (with its `extends` chain) and summarise what it configures.

    FILE is a config or a scenario (which is checked with its config). Prints `ok` and a
    summary, or one line per error and exits with status 2.
    """
    from hal.configfile import load_tree
    from pneuctl.config import load_tree_and_config, placeholder_warnings, summary
    from pneuctl.experiments.scenario import is_scenario, load_scenario

    try:
        if is_scenario(load_tree(file).data):
            ls = load_scenario(file, sets=sets)
            sc = ls.scenario
            tree, cfg = ls.config_tree, ls.config
            click.echo("ok")
            click.echo(f"  scenario    {sc.name}: {sc.duration:g} s, seed {cfg.simulation.seed}, {len(sc.environment)} "
                       f"environment events, {len(sc.commands)} commands, {len(sc.faults)} faults, "
                       f"metrics {sc.metrics.kind}")
        else:
            tree, cfg = load_tree_and_config(file, sets)
            click.echo("ok")
    except ConfigError as e:
        _fail(e.lines)
    for line in summary(cfg, tree):
        click.echo("  " + line)
    from hal import registry

    if not registry.spec(cfg.driver).simulated:  # a simulated device takes any name
        for line in placeholder_warnings(tree):
            click.echo(line, err=True)


@main.command("demo")
@click.option("--config", "config_file", default="config/sil.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="SIL config to run")
@click.option("--duration", default=1.2, show_default=True, type=Number(0.1, 60.0, unit="seconds"),
              help="simulated seconds")
def demo(config_file: str, duration: float) -> None:
    """Open-loop SIL demo: valve steps drive the joint into a contact, then the contact is removed."""
    from hal import registry
    from pneuctl.config import load_config
    from pneuctl.experiments.demo import run_demo

    try:
        cfg = load_config(config_file)
    except ConfigError as e:
        _fail(e.lines)
    if not registry.spec(cfg.driver).simulated:
        _fail([f"{config_file}: driver: the demo needs a simulated plant, e.g. driver: sil (got {cfg.driver!r})"])
    run_demo(cfg, duration, click.echo)


def _recording_note(record_dir: str | None) -> str:
    """'; the recording in DIR is readable', only when it is (messages must be true)."""
    if not record_dir:
        return ""
    from pneuctl.recording.telemetry import load

    try:
        n = len(load(record_dir)["t"])
    except (OSError, ValueError, KeyError):
        return f"; no readable recording in {record_dir}"
    return f"; the recording in {record_dir} is readable ({n} rows)"


class _Progress:
    """Moves a click progress bar to cycle k of n."""

    def __init__(self, bar) -> None:
        self.bar = bar
        self.done = 0

    def __call__(self, k: int, n: int) -> None:
        self.bar.update(k - self.done)
        self.done = k


@main.command("sim")
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(), help="output directory")
@click.option("--plot", is_flag=True, help="also write paper-style figures (PNG)")
@click.option("--seed", type=Number(0, 2 ** 63 - 1, integer=True), default=None,
              help="override the scenario's seed")
@click.option("--duration", type=SECONDS, default=None,
              help="run only this many seconds of the scenario (at most its duration)")
@click.option("--overwrite", is_flag=True, help="replace a recording already in --out (default: refuse)")
@_set_option
def sim(scenario: str, out_dir: str, plot: bool, seed: int | None, duration: float | None, overwrite: bool,
        sets: tuple[str, ...]) -> None:
    """Run SCENARIO in SIL (lockstep, faster than real time); write telemetry, metrics, figures."""
    startup.hold()  # no garbage collection until the session is open (pneuctl/system/startup.py)
    import json

    from pneuctl.experiments.scenario import load_scenario
    from pneuctl.experiments.sim import run_scenario
    from pneuctl.recording.directory import refuse_if_recorded

    try:
        ls = load_scenario(scenario, seed=seed, sets=sets)
        refuse_if_recorded(out_dir, overwrite)
    except ConfigError as e:
        _fail(e.lines)
    _check_duration(duration, ls.config.loop.period, ls.scenario.duration)
    T = duration or ls.scenario.duration
    click.echo(f"scenario {ls.scenario.name}: {T:g} s, seed {ls.config.simulation.seed}, -> {out_dir}")
    try:
        with click.progressbar(length=int(round(T / ls.config.loop.period)), label="simulating",
                               file=sys.stderr) as bar:
            progress = _Progress(bar)
            run = run_scenario(ls, out_dir, progress=progress, duration=duration, overwrite=overwrite)
            bar.update(bar.length - progress.done)
    except ConfigError as e:
        _fail(e.lines)
    except OSError as e:  # the disk filled or went away after the recording started
        click.echo(f"pneuctl sim: {e.filename or out_dir}: {e.strerror or e}; the recording up to the failure "
                   f"is in {out_dir}", err=True)
        raise SystemExit(1) from None
    if run.result.stopped_by.startswith("recording failed"):
        click.echo(f"pneuctl sim: {run.result.stopped_by}; the run stopped there, metrics cover what was "
                   f"recorded", err=True)
        raise SystemExit(1)
    for e in run.events:
        if e["event"] == "transition":
            click.echo(f"  {e['t']:8.4f} s  {e['from']} -> {e['to']}: {e['cause']}")
        elif e["event"] == "command":
            click.echo(f"  {e['t']:8.4f} s  command {e['command']!r}: {e['message']}")
        elif e["event"] == "diagnostics":
            detail = ", ".join(f"{k}={v}" for k, v in e.items() if k not in ("t", "event"))
            click.echo(f"  {e['t']:8.4f} s  driver diagnostics: {detail}")
        else:
            detail = e.get("message") or e.get("cause") or ""
            click.echo(f"  {e['t']:8.4f} s  {e['event']}" + (f": {detail}" if detail else ""))
    click.echo(json.dumps(run.metrics, indent=2, default=float))
    if plot:
        from pneuctl.experiments.plots import plot_run

        for path in plot_run(out_dir):
            click.echo(f"figure: {path}")
    click.echo(f"real-time factor: {run.realtime_factor:.1f}")
    if run.deviations:  # like `pneuctl run` after a fault: scripts and sweeps must tell
        for line in run.deviations:
            click.echo(f"pneuctl sim: {line}", err=True)
        raise SystemExit(EXIT_FAULT)


@main.command("reproduce")
@click.option("--out", "out_dir", default="runs/reproduce", show_default=True, type=click.Path(),
              help="directory for report.md, its figures and the runs")
@click.option("--quick", is_flag=True, help="short runs, one frequency (5 Hz): a check that it works, not the "
              "results (~15 s)")
@click.option("--jobs", type=Number(1, 64, integer=True), default=None,
              help="runs in parallel processes [default: the CPUs]")
@click.option("--readme", "readme", type=click.Path(dir_okay=False), default=None,
              help="also write the results block into this README, between its markers (not with --quick)")
@click.option("--overwrite", is_flag=True, help="replace a report and runs already in --out (default: refuse)")
def reproduce_cmd(out_dir: str, quick: bool, jobs: int | None, readme: str | None, overwrite: bool) -> None:
    """Run every experiment of the paper in SIL, for the paper's chain and the shipped one.

    Contact loss, the 2/5/7/8 Hz torque sines and the torque steps, each with the paper's
    chain alone (every addition of pneuctl off) and with the shipped config: 12 runs, 90 s
    simulated, 40-60 s on 2 cores (the runs are spread over --jobs processes). Writes
    DIR/report.md (the table paper vs pneuctl, every number computed from the runs'
    telemetry), its figures beside it (PNG) and each run in DIR/runs/CHAIN/SCENARIO/.
    """
    from pneuctl.experiments.reproduce import reproduce
    from pneuctl.experiments.reproduce.jobs import RunFailed
    from pneuctl.experiments.reproduce.outdir import check_out_dir
    from pneuctl.experiments.reproduce.report import REPORT_FILES, check_readme, render_results, update_readme
    from pneuctl.recording.outputs import check_outputs

    if readme and quick:
        _fail(["reproduce: --readme takes the full results; drop --quick"])
    try:
        if readme:
            check_readme(readme)
            # the README is read and written again; it must not be a file the report replaces
            check_outputs([], [(f"the report's {n}", Path(out_dir) / n) for n in REPORT_FILES]
                          + [("--readme", readme)])
        check_out_dir(Path(out_dir), overwrite)
        results = reproduce(out_dir, quick=quick, jobs=jobs, overwrite=overwrite, echo=click.echo)
    except ConfigError as e:
        _fail(e.lines)
    except RunFailed as e:
        click.echo(f"pneuctl reproduce: {e}; no report written", err=True)
        raise SystemExit(1) from e
    if readme:
        try:
            update_readme(readme, render_results(results))
        except ConfigError as e:
            _fail(e.lines)
        except OSError as e:
            _fail([f"{e.filename or readme}: {e.strerror or e}; the report in {out_dir} is complete"])
        click.echo(f"{readme}: results block updated")


@main.command("run")
@click.option("--config", "config_file", required=True, type=click.Path(dir_okay=False),
              help="rig or SIL config (driver: sil runs the simulated plant in real time)")
@click.option("--duration", type=SECONDS, default=None,
              help="stop after this many seconds (default: until Ctrl-C / SIGTERM)")
@click.option("--record", "record_dir", type=click.Path(), default=None,
              help="write a crash-safe recording (telemetry, events, config) into this directory")
@click.option("--overwrite", is_flag=True, help="replace a recording already in --record (default: refuse)")
@_set_option
def run_cmd(config_file: str, duration: float | None, record_dir: str | None, overwrite: bool,
            sets: tuple[str, ...]) -> None:
    """Run the control loop in real time until Ctrl-C, SIGTERM, the duration or a fault."""
    startup.hold()  # no garbage collection until the session is open (pneuctl/system/startup.py)
    try:
        from pneuctl.config import load_config
        from pneuctl.recording.directory import refuse_if_recorded
        from pneuctl.runtime.run import StartupError, run
        from pneuctl.system.realtime import RealtimeError

        cfg = load_config(config_file, sets)
        if record_dir is not None:  # an empty one too: it is refused, not taken for no recording
            refuse_if_recorded(record_dir, overwrite)
    except ConfigError as e:
        _fail(e.lines)
    except KeyboardInterrupt:  # Ctrl-C while it imports and reads the config: nothing exists yet
        click.echo("pneuctl run: interrupted during start-up; nothing was started", err=True)
        raise SystemExit(EXIT_INTERRUPTED) from None
    _check_duration(duration, cfg.loop.period)
    try:
        summary = run(cfg, duration, record_dir, config_file=config_file, overwrite=overwrite)
    except (RealtimeError, StartupError) as e:
        _fail([str(e)])
    except ConfigError as e:
        _fail(e.lines)
    except KeyboardInterrupt:  # a second Ctrl-C before the loop started: everything started is stopped
        click.echo("pneuctl run: interrupted during start-up; nothing was left running", err=True)
        raise SystemExit(EXIT_INTERRUPTED) from None
    for line in summary.lines():
        click.echo(line)
    e = summary.error
    if isinstance(e, KeyboardInterrupt):
        click.echo(f"pneuctl run: interrupted (a second Ctrl-C); {summary.valves}" + _recording_note(record_dir),
                   err=True)
        raise SystemExit(EXIT_INTERRUPTED)
    if e is not None:
        click.echo(f"pneuctl run: stopped by an error: {type(e).__name__}: {_cut(str(e), 300)}; {summary.valves}"
                   + _recording_note(record_dir), err=True)
        raise SystemExit(1)
    if summary.result.stopped_by.startswith("recording failed"):
        click.echo(f"pneuctl run: {summary.result.stopped_by}; {summary.valves}" + _recording_note(record_dir),
                   err=True)
        raise SystemExit(1)
    if summary.result.faults:
        raise SystemExit(EXIT_FAULT)


@main.command("doctor")
@click.option("--config", "config_file", default=None, type=click.Path(dir_okay=False),
              help="the rig config to check for (its loop period, real-time settings, driver and channels)")
@click.option("--seconds", default=2.0, show_default=True, type=Number(0.1, 60.0, unit="seconds"),
              help="length of the latency test of the loop's clock")
def doctor_cmd(config_file: str | None, seconds: float) -> None:
    """Check this machine before a bench day: one line per check, PASS / WARN / FAIL and what to do.

    The kernel's preemption model, this user's rtprio and memlock limits, the CPU governor and
    isolated CPUs, a short latency test of the loop's own clock at the configured period, and
    the checks the config's driver declares (NI-DAQmx: runtime, devices and channels; CAN: the
    interface). Exit status 1 when a check fails, 2 when the config is invalid.
    """
    from pneuctl.config import load_config
    from pneuctl.diagnostics.doctor import FAIL, run_checks

    cfg = None
    if config_file:
        try:
            cfg = load_config(config_file)
        except ConfigError as e:
            _fail(e.lines)
    checks = run_checks(cfg, seconds, click.echo)
    failed = [c for c in checks if c.status == FAIL]
    click.echo(f"{len(checks)} checks: {len(checks) - len(failed)} passed or warned, {len(failed)} failed")
    if failed:
        raise SystemExit(1)


@main.command("emulate-can")
@click.option("--config", "config_file", required=True, type=click.Path(dir_okay=False),
              help="the config the loop runs (its can: section and its sil: plant), e.g. config/can-sil.yaml")
@click.option("--duration", type=SECONDS, default=None, help="stop after this many seconds (default: until "
              "Ctrl-C / SIGTERM)")
@click.option("--interface", default=None, help="override can.interface (e.g. socketcan)")
@click.option("--channel", default=None, help="override can.channel (e.g. vcan0)")
@click.option("--priority", type=Number(0, 99, integer=True), default=85, show_default=True,
              help="SCHED_FIFO priority (0: normal scheduling); above the loop's 80: the nodes are hardware of "
              "their own that never wait for the host's CPU (the emulator blocks between frames)")
def emulate_can(config_file: str, duration: float | None, interface: str | None, channel: str | None,
                priority: int) -> None:
    """Serve the rig's CAN nodes with the simulated plant behind them, in real time.

    The sensor node answers each valve command with a sensor frame, the valve node applies it,
    sends heartbeats and goes to the safe state when commands stop for its command timeout;
    faults from can.emulator.faults are injected. Start it before `pneuctl run --config FILE`
    (over interface pneuctl-unix it serves the socket the loop connects to).
    """
    from hal.can.serve import BusUnavailable, Emulation, serve
    from pneuctl.config import load_tree_and_config

    try:
        tree, cfg = load_tree_and_config(config_file)
        em = Emulation.from_config(cfg, tree, config_file, interface=interface, channel=channel)
    except ConfigError as e:
        _fail(e.lines)

    def say(line: str) -> None:
        click.echo(line)
        sys.stdout.flush()  # a person or a test reads these as they happen

    def ready(scheduling: str) -> None:
        section = em.section
        say(f"emulate-can: sensor and valve nodes on {section.interface}:{section.channel} ({em.layouts.version}), "
            f"command timeout {section.valve_node.command_timeout * 1e3:g} ms, {len(section.emulator.faults)} faults "
            f"to inject, {scheduling}; waiting for the loop")

    try:
        served = serve(em, duration, priority, echo=say, ready=ready)
    except BusUnavailable as e:
        _fail([f"emulate-can: {e}"])
    say(f"emulate-can: stopped ({served.stopped_by}): {served.summary}")


@main.command("export")
@click.argument("recording", type=click.Path(exists=True))
@click.option("--csv", "csv_file", type=click.Path(dir_okay=False), default=None,
              help="write a CSV file (and its events beside it: NAME.events.csv)")
@click.option("--mat", "mat_file", type=click.Path(dir_okay=False), default=None,
              help="write a MATLAB .mat file (load('file.mat') in MATLAB)")
@click.option("--parquet", "parquet_file", type=click.Path(dir_okay=False), default=None,
              help="write a Parquet file (pandas.read_parquet; units in the schema)")
@click.option("--hdf5", "hdf5_file", type=click.Path(dir_okay=False), default=None,
              help="write an HDF5 file (a dataset per channel with its unit; the events as a table)")
@click.option("--mcap", "mcap_file", type=click.Path(dir_okay=False), default=None,
              help="write an MCAP file (Foxglove, PlotJuggler: topics of channels, the events as logs)")
@click.option("--channels", default=None, metavar="A,B,...", help="only these channels (t is always kept)")
@click.option("--from", "t_from", type=Number(unit="seconds"), default=None, help="only rows from this time on")
@click.option("--to", "t_to", type=Number(unit="seconds"), default=None, help="only rows up to this time")
def export_cmd(recording: str, csv_file: str | None, mat_file: str | None, parquet_file: str | None,
               hdf5_file: str | None, mcap_file: str | None, channels: str | None, t_from: float | None,
               t_to: float | None) -> None:
    """Convert a recording (directory or telemetry file) to CSV, MATLAB .mat, Parquet, HDF5 or MCAP."""
    from pneuctl.recording.events import read_events
    from pneuctl.recording.export import (
        check_export,
        events_between,
        events_csv,
        events_path,
        select,
        to_csv,
        to_hdf5,
        to_mat,
        to_parquet,
    )
    from pneuctl.recording.mcap_export import to_mcap
    from pneuctl.recording.telemetry import resolve

    wanted = [(o, f) for o, f in (("--csv", csv_file), ("--mat", mat_file), ("--parquet", parquet_file),
                                  ("--hdf5", hdf5_file), ("--mcap", mcap_file)) if f]
    if not wanted:
        _fail(["export: give one or more of --csv FILE, --mat FILE, --parquet FILE, --hdf5 FILE, --mcap FILE"])
    tel = _require_rows(recording)
    try:
        outputs = wanted + ([("--csv (its events)", str(events_path(csv_file)))] if csv_file else [])
        check_export(recording, outputs)
        names = [c.strip() for c in channels.split(",") if c.strip()] if channels is not None else None
        if names == []:
            raise ConfigError("--channels: give channel names, e.g. --channels q,p11,tau_d")
        tel = select(tel, names, t_from, t_to)
        events = events_between(read_events(resolve(recording).parent), t_from, t_to)
        if csv_file:
            click.echo(f"{csv_file}: {to_csv(tel, csv_file)} rows; {events_path(csv_file)}: "
                       f"{events_csv(events, events_path(csv_file))} events")
        if mat_file:
            click.echo(f"{mat_file}: {to_mat(tel, mat_file)} rows")
        if parquet_file:
            click.echo(f"{parquet_file}: {to_parquet(tel, events, parquet_file)} rows")
        if hdf5_file:
            click.echo(f"{hdf5_file}: {to_hdf5(tel, events, hdf5_file)} rows")
        if mcap_file:
            click.echo(f"{mcap_file}: {to_mcap(tel, events, mcap_file)} rows")
    except ConfigError as e:
        _fail(e.lines)
    except OSError as e:
        _fail([f"{e.filename or wanted[0][1]}: {e.strerror or e}"])
    except ValueError as e:
        _fail([f"{recording}: {e}"])


@main.command("plot")
@click.argument("recording", type=click.Path(exists=True, file_okay=False))
def plot_cmd(recording: str) -> None:
    """Write paper-style figures (PNG) of a recording into its directory."""
    from pneuctl.experiments.plots import plot_run

    tel = _require_rows(recording)
    try:
        for p in plot_run(recording, tel):
            click.echo(f"figure: {p}")
    except ConfigError as e:
        _fail(e.lines)
    except OSError as e:
        _fail([f"{e.filename or recording}: {e.strerror or e}"])
    except ValueError as e:
        _fail([f"{recording}: {e}"])


def _require_rows(recording: str):
    """A readable recording with at least one row, or one line saying what is wrong with it; a
    partial last row left out (a run killed in the middle of a write) is said on stderr."""
    from pneuctl.recording.telemetry import load

    try:
        tel = load(recording)
    except OSError as e:
        _fail([f"{recording}: {e.strerror or e}"])
    except ValueError as e:
        _fail([f"{recording}: {e}"])
    n = len(next(iter(tel.values())))
    if n == 0:
        _fail([f"{recording}: the recording holds no rows yet (nothing to plot or export)"])
    if tel.ignored_bytes:
        click.echo(f"{recording}: {n} complete rows; the {tel.ignored_bytes} bytes of a partial last row are "
                   f"left out (the run stopped in the middle of a write)", err=True)
    return tel


# --- the operator interface: talk to a running loop (pneuctl.operator) -------------------------

EXIT_REFUSED = 1  # the loop refused the command (its reason printed)
EXIT_UNREACHABLE = 3  # no loop running, the socket is someone else's, access refused


def _socket_options(f):
    f = click.option("--config", "config_file", type=click.Path(dir_okay=False), default=None,
                     help="find the loop's socket from its config (operator.socket or the default path)")(f)
    return click.option("--socket", "socket_path", type=click.Path(dir_okay=False), default=None,
                        help="the loop's operator socket")(f)


def _client(socket_path: str | None, config_file: str | None):
    from pneuctl.operator.client import Client, Unreachable, find_socket

    try:
        return Client.connect(find_socket(socket_path, config_file))
    except ConfigError as e:
        _fail(e.lines)
    except Unreachable as e:
        from pneuctl.operator.replies import printable

        click.echo(f"pneuctl: {printable(e)}", err=True)
        sys.exit(EXIT_UNREACHABLE)


def _send(text: str, socket_path: str | None, config_file: str | None) -> None:
    """Send one command; print the loop's answer; exit 0, EXIT_REFUSED or EXIT_UNREACHABLE."""
    from pneuctl.operator.client import Unreachable
    from pneuctl.operator.replies import printable

    c = _client(socket_path, config_file)
    try:
        with c:
            r = c.command(text)
    except Unreachable as e:
        click.echo(f"pneuctl: {printable(e)}", err=True)
        sys.exit(EXIT_UNREACHABLE)
    if r["ok"]:
        click.echo(f"ok (cycle {r['cycle']}): {printable(r['message'])}")
        return
    click.echo(f"refused: {printable(r['error'])}", err=True)
    sys.exit(EXIT_REFUSED)


_PASS = {"ignore_unknown_options": True, "help_option_names": ["-h", "--help"]}


@main.command("set", context_settings=_PASS)
@_socket_options
@click.argument("args", nargs=-1, type=click.UNPROCESSED, required=True)
def set_cmd(args: tuple[str, ...], socket_path: str | None, config_file: str | None) -> None:
    """Change a set point of the running loop (checked against the joint's limits first).

    \b
    pneuctl set torque 0.3                      desired contact torque, N m
    pneuctl set torque 0.2 --sine 0.1,2         offset + amplitude sin(2 pi f t)
    pneuctl set torque 0.3 --step               the offset only (a running sine goes on)
    pneuctl set impedance --stiffness 0.5 --damping-ratio 0.7 --q-d 0.1
    pneuctl set trajectory --to 0.2 --duration 1
    pneuctl set position 0.1
    """
    import shlex

    _send("set " + shlex.join(args), socket_path, config_file)


@main.command("mode")
@_socket_options
@click.argument("mode", type=click.Choice(["impedance", "unified"]))
def mode_cmd(mode: str, socket_path: str | None, config_file: str | None) -> None:
    """Pure impedance, or the paper's unified torque/impedance control with contact recognition."""
    _send(f"mode {mode}", socket_path, config_file)


def _simple(name: str, doc: str) -> None:
    @_socket_options
    def cmd(socket_path: str | None, config_file: str | None) -> None:
        _send(name, socket_path, config_file)

    cmd.__doc__ = doc
    main.command(name)(cmd)


_simple("stop", "End the run: the safe state, the recording closed (the loop's own orderly end).")
_simple("estop", "Emergency stop: the safe valve voltages from the next cycle, latched until a reset.")
_simple("reset", "Clear a latched fault (or an estop); refused while its cause is present.")


@main.command("status")
@_socket_options
@click.option("--json", "as_json", is_flag=True, help="the loop's status as one JSON object")
def status_cmd(socket_path: str | None, config_file: str | None, as_json: bool) -> None:
    """The running loop's state, fault, angle, torques, tank, rho and loop statistics."""
    import json

    from pneuctl.operator.client import Refused, Unreachable
    from pneuctl.operator.replies import printable
    from pneuctl.operator.view import event_line, status_lines

    c = _client(socket_path, config_file)
    try:
        with c:
            st = c.status()
    except Unreachable as e:
        click.echo(f"pneuctl: {printable(e)}", err=True)
        sys.exit(EXIT_UNREACHABLE)
    except Refused as e:
        click.echo(f"refused: {printable(e)}", err=True)
        sys.exit(EXIT_REFUSED)
    if as_json:
        click.echo(json.dumps(st, indent=2))
        return
    for line in status_lines(st):
        click.echo(line)
    events = st.get("events") or []
    if events:
        click.echo("events")
        for e in events[-5:]:
            click.echo("  " + event_line(e)[:160])


@main.command("watch")
@_socket_options
def watch_cmd(socket_path: str | None, config_file: str | None) -> None:
    """A live view of the running loop (~10 Hz); it only observes. Ctrl-C quits."""
    from pneuctl.operator.client import Refused, Unreachable
    from pneuctl.operator.replies import printable
    from pneuctl.operator.view import Watch

    c = _client(socket_path, config_file)
    try:
        with c:
            Watch(str(c.path)).run(c)
    except Unreachable as e:
        click.echo(f"pneuctl watch: {printable(e)}", err=True)
        sys.exit(EXIT_UNREACHABLE)
    except Refused as e:
        click.echo(f"pneuctl watch: refused: {printable(e)}", err=True)
        sys.exit(EXIT_REFUSED)


if __name__ == "__main__":
    main()
