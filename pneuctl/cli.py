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
@click.argument("file", type=click.Path(dir_okay=False))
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


if __name__ == "__main__":
    main()
