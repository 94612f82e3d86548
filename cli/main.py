"""``setsynth build | run | inspect`` (CONTRACT.md, "Command line")."""
from __future__ import annotations

import contextlib
import json
import sys

import click

from setsynth.errors import CertificateError, NumericalError, ScenarioError, SetsynthError, StoreError


def _fail(msg: str, code: int):
    click.echo(f"setsynth: {' '.join(str(msg).split())}", err=True)
    sys.exit(code)


@contextlib.contextmanager
def _errors(scenario: str):
    """Bad input -> exit 2; a set that fails its certificate or numerics that give up -> exit 1."""
    try:
        yield
    except (ScenarioError, StoreError) as exc:
        _fail(exc, 2)
    except (CertificateError, NumericalError) as exc:
        _fail(f"{scenario}: {exc}", 1)
    except SetsynthError as exc:
        _fail(f"{scenario}: {exc}", 2)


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
    with _errors(scenario):
        fams = do_build(scenario, output, force=force, exact=exact)
    dt = time.perf_counter() - t
    state = "cache hit, reused" if fams.cache_hit else "built"
    parts = [f"{n}: {len(c.sets) - 1} sets ({c.family.stop_reason})" for n, c in fams.corridors.items()]
    click.echo(f"{fams.path}: {state} in {dt:.2f} s; " + "; ".join(parts))


@main.command()
@click.argument("scenario", type=str)
@click.option("--families", type=str, default=None, help="Families file (default: build or reuse the cache).")
@click.option("-o", "--output", type=str, default=None, help="Run file to write (default: <scenario>.run.h5).")
@click.option("--seed", type=int, default=None, help="Disturbance realisation (default: simulation.seed).")
@click.option("--steps", type=int, default=None, help="Step limit (default: simulation.steps).")
@click.option("--disturbance", type=click.Choice(["uniform", "vertex", "worst"]), default="uniform")
@click.option("--drop", type=click.FloatRange(0.0, 1.0, max_open=True), default=0.0,
              help="Probability that a message is lost (fault injection).")
@click.option("--delay", type=click.IntRange(0), default=0, help="Deliver every message K steps late.")
@click.option("--plot", type=str, default=None, help="Write the mission figure (PNG) here.")
def run(scenario, families, output, seed, steps, disturbance, drop, delay, plot):
    """Simulate the mission of SCENARIO.yaml: exit 0 safe and complete, 1 failed, 2 bad input."""
    from pathlib import Path
    from setsynth.pipeline import build as do_build
    from setsynth.scenario import load_scenario
    from setsynth.runtime import simulate
    with _errors(scenario):
        sc = load_scenario(scenario)
        if sc.team is None:
            raise ScenarioError("a mission needs a team section", file=scenario, key="team")
        if steps is not None and steps < 1:
            raise ScenarioError(f"--steps must be >= 1, got {steps}", file=scenario)
        fams = families if families is not None else do_build(sc)
        out = output or str(Path(scenario).with_suffix("").name + ".run.h5")
        try:
            tty = sys.stderr.isatty()
            r = simulate(sc, fams, seed=seed, steps=steps, disturbance=disturbance, drop=drop, delay=delay,
                         output=out, plot=plot,
                         progress=(lambda msg: click.echo(f"\r{msg}", err=True, nl=False)) if tty else None)
            if tty:
                click.echo(err=True)
        except ImportError as exc:
            _fail(f"--plot needs matplotlib (pip install 'setsynth[plot]'): {exc}", 2)
    m = r.metrics
    state = "safe and complete" if r.ok else "FAILED (" + ", ".join(
        k for k, ok in (("unsafe", m["safe"]), ("goal not reached", m["goal_reached"]),
                        ("incomplete", m["complete"])) if not ok) + ")"
    click.echo(f"{out}: {state}; min distance {m['min_pairwise_distance']:.3f} m (alpha_min "
               f"{sc.alpha_min}), mission time {m['mission_time']:.1f} s, fallbacks {m['fallbacks']}, "
               f"infeasible {m['infeasible_solves']}, goal error {m['goal_error']:.3f}, seed {r.seed}")
    sys.exit(0 if r.ok else 1)


@main.command()
@click.argument("scenario", type=str)
@click.option("--runs", type=click.IntRange(1), required=True, help="Number of missions.")
@click.option("--seed", type=int, default=0, help="Root seed; run seeds are spawned from it (SeedSequence).")
@click.option("--workers", type=click.IntRange(1), default=2, help="Local workers (embedded cluster / pool).")
@click.option("--scheduler", type=str, default=None, help="Address of a running Dask scheduler.")
@click.option("--disturbance", type=click.Choice(["uniform", "vertex", "worst"]), default="uniform")
@click.option("--drop", type=click.FloatRange(0.0, 1.0, max_open=True), default=0.0)
@click.option("--delay", type=click.IntRange(0), default=0)
@click.option("--steps", type=click.IntRange(1), default=None)
@click.option("--engine", type=click.Choice(["auto", "dask", "pool"]), default="auto",
              help="auto: Dask when installed, else a process pool.")
@click.option("-o", "--output", type=str, default=None, help="Campaign file (default <scenario>.campaign.h5).")
@click.option("--plot", type=str, default=None, help="Histogram figure (default beside the campaign file).")
@click.option("--resume", is_flag=True, help="Finish only the runs missing from the campaign's journal.")
def campaign(scenario, runs, seed, workers, scheduler, disturbance, drop, delay, steps, engine, output, plot, resume):
    """Run many missions of SCENARIO.yaml; exit 1 if any run was unsafe."""
    from pathlib import Path
    from setsynth.campaign import plot_campaign, read_journal, run_campaign
    from setsynth.pipeline import build as do_build
    from setsynth.scenario import load_scenario
    with _errors(scenario):
        sc = load_scenario(scenario)
        if sc.team is None:
            raise ScenarioError("a mission needs a team section", file=scenario, key="team")
        fams = do_build(sc)
    out = Path(output or Path(scenario).with_suffix("").name + ".campaign.h5")
    tty = sys.stderr.isatty()

    def progress(n, total, s):
        if tty:
            bar = "#" * int(30 * n / total)
            click.echo(f"\r[{bar:<30}] {n}/{total} runs, success {100 * s['success_rate']:.1f}%", err=True, nl=False)

    with _errors(scenario):
        try:
            s = run_campaign(scenario, fams.path, out, runs=runs, seed=seed, workers=workers, scheduler=scheduler,
                             disturbance=disturbance, drop=drop, delay=delay, resume=resume, steps=steps,
                             engine=engine, progress=progress)
        except (OSError, RuntimeError, TimeoutError) as exc:
            _fail(f"campaign: {exc}", 2)
    if tty:
        click.echo(err=True)
    rows = list(read_journal(out.with_name(out.name + ".journal.jsonl")).values())
    try:
        plot_campaign(rows, sc.alpha_min, plot or str(out.with_suffix(".png")))
    except ImportError:
        pass
    click.echo(f"{out}: {s['runs_done']}/{runs} runs, success {100 * s['success_rate']:.1f}%, unsafe "
               f"{s['unsafe_runs']}, worst min distance {s['worst_min_pairwise_distance']:.3f} m (seed "
               f"{s['worst_seed']}), mission time p50 {s['mission_time_p50']:.1f} s p95 {s['mission_time_p95']:.1f} s")
    sys.exit(1 if s["unsafe_runs"] else 0)


@main.command()
@click.argument("file", type=str)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def inspect(file, as_json):
    """Summarise a families (or run) file."""
    from setsynth.inspect import summarize
    with _errors(file):
        summary, text = summarize(file)
    click.echo(json.dumps(summary, indent=1) if as_json else text)


# ------------------------------------------------------------------ scenario generators (issue 9)
@main.group()
def scenario():
    """Write generated scenarios (setsynth/generate.py)."""


@scenario.command("grid")
@click.option("--uavs", type=int, required=True, help="Number of UAVs L (a leader, then levels).")
@click.option("--width", type=int, required=True, help="UAVs per level after the leader.")
@click.option("--corridor/--no-corridor", default=True,
              help="A corridor on the route (default), or the schema's corridor placed --far m ahead.")
@click.option("--spacing", type=float, default=None, help="Grid slot spacing (m, default 2.5).")
@click.option("--far", type=float, default=1000.0, help="Distance of the corridor with --no-corridor (m).")
@click.option("--comm-radius", type=float, default=None, help="communication.radius (m).")
@click.option("--relay-radius", type=float, default=None, help="communication.relay_radius (m).")
@click.option("--steps", type=int, default=None, help="simulation.steps.")
@click.option("--name", type=str, default=None, help="Scenario name (default grid-<L>x<W>).")
@click.option("-o", "--output", type=str, default=None, help="File to write (default: stdout).")
def scenario_grid(uavs, width, corridor, spacing, far, comm_radius, relay_radius, steps, name, output):
    """A big-team mission: L UAVs in a grid of levels WIDTH wide, one corridor (valid scenario YAML)."""
    import os
    import tempfile
    from pathlib import Path
    from setsynth.generate import grid_scenario
    try:
        text = grid_scenario(uavs, width, corridor, spacing, name=name, far=far, steps=steps,
                             comm_radius=comm_radius, relay_radius=relay_radius)
    except ValueError as exc:
        msg = str(exc)
        for k, opt in (("n_uav", "--uavs"), ("level_width", "--width"), ("comm_radius", "--comm-radius"),
                       ("relay_radius", "--relay-radius"), ("spacing", "--spacing"), ("far", "--far"),
                       ("steps", "--steps")):
            msg = msg.replace(f"{k} must", f"{opt} must")
        _fail(f"scenario grid: {msg}", 2)
    if output is None:
        click.echo(text, nl=False)
        return
    out = Path(output)
    if not out.parent.is_dir():
        _fail(f"{output}: cannot write: no directory {out.parent}", 2)
    try:
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, out)
    except OSError as exc:
        _fail(f"{output}: cannot write ({exc.__class__.__name__}: {exc})", 2)
    click.echo(f"{out}: {uavs} UAVs, levels of {width}, {'corridor on the route' if corridor else 'no corridor'}")


if __name__ == "__main__":  # pragma: no cover
    main()
