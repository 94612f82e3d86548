"""``setsynth build | run | inspect`` (CONTRACT.md, "Command line")."""
from __future__ import annotations

import json
import sys

import click

from setsynth.errors import CertificateError, NumericalError, ScenarioError, SetsynthError, StoreError


def _fail(msg: str, code: int):
    click.echo(f"setsynth: {' '.join(str(msg).split())}", err=True)
    sys.exit(code)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="setsynth")
def main():
    """Set-theoretic distributed MPC for UAV teams: offline sets, online runtime."""


@main.command()
@click.argument("scenario", type=str)
@click.option("-o", "--output", type=str, default=None, help="Families file to write (default: the cache).")
@click.option("--force", is_flag=True, help="Rebuild even when the cached result is up to date.")
@click.option("--exact", is_flag=True, help="Re-check the certificates in rational arithmetic (cdd GMP).")
def build(scenario, output, force, exact):
    """Compute, certify and store every corridor family of SCENARIO.yaml."""
    import time
    from setsynth.pipeline import build as do_build
    t = time.perf_counter()
    try:
        fams = do_build(scenario, output, force=force, exact=exact)
    except (ScenarioError, StoreError) as exc:
        _fail(exc, 2)
    except (CertificateError, NumericalError) as exc:
        _fail(f"{scenario}: {exc}", 1)
    except SetsynthError as exc:
        _fail(f"{scenario}: {exc}", 2)
    dt = time.perf_counter() - t
    state = "cache hit, reused" if fams.cache_hit else "built"
    parts = [f"{n}: {len(c.sets) - 1} sets ({c.family.stop_reason})" for n, c in fams.corridors.items()]
    click.echo(f"{fams.path}: {state} in {dt:.2f} s; " + "; ".join(parts))


@main.command()
@click.argument("scenario", type=str)
@click.option("--families", type=str, default=None)
@click.option("-o", "--output", type=str, default=None)
@click.option("--seed", type=int, default=None)
@click.option("--steps", type=int, default=None)
@click.option("--plot", type=str, default=None)
def run(scenario, families, output, seed, steps, plot):
    """Simulate the mission of SCENARIO.yaml (not implemented yet)."""
    _fail("run is not implemented yet (the online runtime issue fills it in)", 3)


@main.command()
@click.argument("file", type=str)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def inspect(file, as_json):
    """Summarise a families (or run) file."""
    from setsynth.inspect import summarize
    try:
        summary, text = summarize(file)
    except StoreError as exc:
        _fail(exc, 2)
    click.echo(json.dumps(summary, indent=1) if as_json else text)


if __name__ == "__main__":  # pragma: no cover
    main()
