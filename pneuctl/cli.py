"""The `pneuctl` command line."""

from __future__ import annotations

import sys

import click

from hal.configfile import ConfigError

EXIT_USAGE = 2


def _fail(lines: list[str]) -> None:
    for line in lines:
        click.echo(line, err=True)
    sys.exit(EXIT_USAGE)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="pneuctl")
def main() -> None:
    """Controller runtime for a pneumatically actuated antagonistic robot joint."""


@main.command("check-config")
@click.argument("file", type=click.Path())  # missing files, directories: reported by the loader
def check_config(file: str) -> None:
    """Validate FILE (with its `extends` chain) and summarise what it configures.

    Prints `ok` and a summary, or one line per error and exits with status 2.
    """
    from pneuctl.config import load_tree_and_config, summary

    try:
        tree, cfg = load_tree_and_config(file)
    except ConfigError as e:
        _fail(e.lines)
    click.echo("ok")
    for line in summary(cfg, tree):
        click.echo("  " + line)


@main.command("demo")
@click.option("--config", "config_file", default="config/sil.yaml", show_default=True,
              type=click.Path(dir_okay=False), help="SIL config to run")
@click.option("--duration", default=1.2, show_default=True, type=click.FloatRange(min=0.1, max=60.0),
              help="simulated seconds")
def demo(config_file: str, duration: float) -> None:
    """Open-loop SIL demo: valve steps drive the joint into a contact, then the contact is removed."""
    from pneuctl.config import load_config
    from pneuctl.demo import run_demo

    try:
        cfg = load_config(config_file)
    except ConfigError as e:
        _fail(e.lines)
    if cfg.driver != "sil":
        _fail([f"{config_file}: driver: the demo needs driver: sil (got {cfg.driver!r})"])
    run_demo(cfg, duration, click.echo)


@main.command("sim")
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output directory")
@click.option("--plot", is_flag=True, help="also write paper-style figures (PNG)")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="override the scenario's seed")
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="run only this many seconds of the scenario")
def sim(scenario: str, out_dir: str, plot: bool, seed: int | None, duration: float | None) -> None:
    """Run SCENARIO in SIL (lockstep, faster than real time); write telemetry, metrics, figures."""
    import json

    from pneuctl.scenario import load_scenario
    from pneuctl.sim import run_scenario

    try:
        ls = load_scenario(scenario, seed=seed)
    except ConfigError as e:
        _fail(e.lines)
    T = duration or ls.scenario.duration
    click.echo(f"scenario {ls.scenario.name}: {T:g} s, seed {ls.config.sil.seed}, -> {out_dir}")
    with click.progressbar(length=int(round(T / ls.config.loop.period)), label="simulating",
                           file=sys.stderr) as bar:
        last = [0]

        def progress(k: int, n: int) -> None:
            bar.update(k - last[0])
            last[0] = k

        run = run_scenario(ls, out_dir, progress=progress, duration=duration)
        bar.update(bar.length - last[0])
    for e in run.events:
        if e["event"] == "transition":
            click.echo(f"  {e['t']:8.4f} s  {e['from']} -> {e['to']}: {e['cause']}")
        else:
            click.echo(f"  {e['t']:8.4f} s  {e['event']}")
    click.echo(json.dumps(run.metrics, indent=2, default=float))
    if plot:
        from pneuctl.plots import plot_run

        for path in plot_run(out_dir):
            click.echo(f"figure: {path}")
    click.echo(f"real-time factor: {run.realtime_factor:.1f}")


if __name__ == "__main__":
    main()
