"""``setsynth build | run | campaign | inspect | schema`` (CONTRACT.md, "Command line").

The CLI only parses, checks paths and delegates. Exit status: 0 success, 1 a mission (or a
certificate) that failed, 2 bad input — always one line on stderr, never a traceback. Every
output path is checked before any long work, so bad paths cost nothing and leave nothing behind.
"""
from __future__ import annotations

import contextlib
import json
import sys
import time

import click

from setsynth.errors import (CertificateError, NumericalError, OutputPathError, ScenarioError, SetsynthError,
                             StoreError)

#: Figure formats ``--plot`` accepts (matplotlib writers that need no extra software).
PLOT_FORMATS = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")


# ------------------------------------------------------------------ errors and checks
def _fail(msg: str, code: int):
    click.echo(f"setsynth: {' '.join(str(msg).split())}", err=True)
    sys.exit(code)


@contextlib.contextmanager
def _errors(scenario: str):
    """Bad input -> exit 2; a set that fails its certificate or numerics that give up -> exit 1."""
    try:
        yield
    except (ScenarioError, StoreError, OutputPathError) as exc:
        _fail(exc, 2)
    except (CertificateError, NumericalError) as exc:
        _fail(f"{scenario}: {exc}", 1)
    except SetsynthError as exc:          # MissingDependencyError, GeometryError, ...
        _fail(exc, 2)


def _check_outputs(paths: dict, plot=None) -> None:
    """Every output path (option name -> path) writable, ``plot`` a known figure format; else exit 2."""
    from pathlib import Path
    from setsynth.store import check_output
    if plot is not None:
        paths = {**paths, "--plot": plot}
    for opt, p in paths.items():
        if p is None:
            continue
        try:
            if opt == "--plot":
                if Path(p).suffix.lower() not in PLOT_FORMATS:
                    raise OutputPathError(f"unknown figure format {Path(p).suffix or '(none)'!r} "
                                          f"(use one of {', '.join(PLOT_FORMATS)})")
                import importlib.util
                if importlib.util.find_spec("matplotlib") is None:
                    raise OutputPathError("needs matplotlib: pip install 'setsynth[plot]'")
            check_output(p)
        except OutputPathError as exc:
            msg = str(exc)
            _fail(f"{opt} {msg if msg.startswith(str(p)) else f'{p}: {msg}'}", 2)


class _Progress:
    """Progress on stderr when it is a terminal: one overwritten line, at most every ``every`` s."""

    def __init__(self, every: float = 0.5):
        self.tty = sys.stderr.isatty()
        self.every, self.last, self.shown = every, -float("inf"), False

    def __call__(self, msg: str, force: bool = False) -> None:
        now = time.monotonic()
        if self.tty and (force or now - self.last >= self.every):
            click.echo(f"\r\033[K{msg}", err=True, nl=False)
            self.shown = True
            if not force:                   # a phase message does not hold back the next update
                self.last = now

    def done(self) -> None:
        if self.shown:
            click.echo("\r\033[K", err=True, nl=False)
            self.shown = False

    @property
    def callback(self):
        return self if self.tty else None


def _mission_scenario(scenario: str):
    from setsynth.scenario import load_scenario
    sc = load_scenario(scenario)
    if sc.team is None:
        raise ScenarioError("a mission needs a team section", file=scenario, key="team")
    return sc


# ------------------------------------------------------------------ the command group
class _Main(click.Group):
    """A click group whose usage errors are one line on stderr, exit 2 (as every bad input)."""

    def main(self, args=None, prog_name=None, **extra):
        extra.pop("standalone_mode", None)
        try:
            rv = super().main(args, prog_name or "setsynth", standalone_mode=False, **extra)
        except click.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "setsynth"
            click.echo(f"{where}: {' '.join(exc.format_message().split())} (see {where} --help)", err=True)
            sys.exit(2)
        except click.ClickException as exc:
            click.echo(f"setsynth: {' '.join(exc.format_message().split())}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("setsynth: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="setsynth")
def main():
    """Set-theoretic distributed MPC for UAV teams: offline sets, online runtime."""


def _sets_phrase(n_sets: int) -> str:
    """``22 sets (T_0..T_21)``: the same wording in ``build`` and ``inspect``."""
    return f"{n_sets} sets (T_0..T_{n_sets - 1})"


# ------------------------------------------------------------------ build
@main.command()
@click.argument("scenario", type=str)
@click.option("-o", "--output", type=str, default=None, metavar="FAMILIES.h5",
              help="Families file to write (default: the cache).")
@click.option("--force", is_flag=True, help="Rebuild even when the cached result is up to date.")
@click.option("--exact", is_flag=True, help="Re-check the certificates in rational arithmetic (cdd GMP).")
@click.option("--volume-ratios", type=click.Choice(["none", "sample", "all"]), default="sample",
              help="Sets whose volume is compared with the exact one-step set (@volume_ratio): "
                   "sample = T_1, the middle one and the last.")
def build(scenario, output, force, exact, volume_ratios):
    """Compute, certify and store every corridor family of SCENARIO.yaml."""
    from setsynth.pipeline import build as do_build
    _check_outputs({"-o": output})
    t = time.perf_counter()
    prog = _Progress()
    with _errors(scenario):
        try:
            fams = do_build(scenario, output, force=force, exact=exact, progress=prog.callback,
                            volume_ratios=volume_ratios)
        finally:
            prog.done()
    dt = time.perf_counter() - t
    state = "cache hit, reused" if fams.cache_hit else "built"
    parts = [f"{n}: {_sets_phrase(len(c.sets))}, stop {c.family.stop_reason}" for n, c in fams.corridors.items()]
    parts += [f"{n} [{tn}]: {_sets_phrase(len(c.sets))}, stop {c.family.stop_reason}"
              for tn, tf in fams.types.items() for n, c in tf.corridors.items()]      # heterogeneous teams
    click.echo(f"{fams.path}: {state} in {dt:.2f} s; " + "; ".join(parts))


# ------------------------------------------------------------------ run
@main.command()
@click.argument("scenario", type=str)
@click.option("--families", type=str, default=None, metavar="FAMILIES.h5",
              help="Families file to use (default: build, or reuse the cached build of SCENARIO).")
@click.option("-o", "--output", type=str, default=None, metavar="RUN.h5",
              help="Run file to write (default: <scenario>.run.h5).")
@click.option("--seed", type=int, default=None, metavar="N", help="Disturbance realisation (default: simulation.seed).")
@click.option("--steps", type=click.IntRange(1), default=None, metavar="N",
              help="Step limit (default: simulation.steps).")
@click.option("--disturbance", type=click.Choice(["uniform", "vertex", "worst"]), default="uniform",
              help="uniform in the box, a random vertex of it, or the worst case for the team's safety.")
@click.option("--drop", type=click.FloatRange(0.0, 1.0, max_open=True), default=0.0,
              help="Probability that a message delivery is lost (fault injection).")
@click.option("--delay", type=click.IntRange(0), default=None, metavar="K",
              help="Each delivery takes 1 + k steps, k uniform in 0..K (default: communication.max_delay, else 0).")
@click.option("--no-safety-log", is_flag=True, help="Do not record the /safety evidence table (very large teams).")
@click.option("--plot", type=str, default=None, metavar="FIG.png",
              help="Write the mission figure (PNG, PDF, SVG) here.")
@click.option("--animate", type=str, default=None, metavar="FILE.gif|.mp4",
              help="Write the mission animation here (GIF, or MP4 with ffmpeg).")
@click.option("--agent-by-agent", "agent_by_agent", is_flag=True,
              help="Step the agents one by one, each doing all its own work (the reference path: the same "
                   "run, bit for bit, as the default batched path, slower).")
def run(scenario, families, output, seed, steps, disturbance, drop, delay, no_safety_log, plot, animate,
        agent_by_agent):
    """Simulate the mission of SCENARIO.yaml: exit 0 safe and complete, 1 failed, 2 bad input."""
    from pathlib import Path
    from setsynth.runtime import simulate
    out = output or str(Path(scenario).with_suffix("").name + ".run.h5")
    _check_outputs({"-o": out}, plot=plot)
    if animate is not None:             # before the mission: a bad output path wastes no run
        try:
            from setsynth.runtime.animate import check_animation_path
            check_animation_path(animate)
        except ImportError as exc:
            _fail(f"--animate needs matplotlib (pip install 'setsynth[plot]'): {exc}", 2)
        except (ValueError, OSError) as exc:
            _fail(f"--animate {exc}", 2)
    prog = _Progress()
    with _errors(scenario):
        prog("loading the scenario", force=True)
        sc = _mission_scenario(scenario)
        if families is None:
            from setsynth.pipeline import build as do_build
            fams = do_build(sc, progress=prog.callback)
        else:
            fams = families
        prog("loading the families", force=True)
        try:
            r = simulate(sc, fams, seed=seed, steps=steps, disturbance=disturbance, drop=drop,
                         delay=sc.max_delay if delay is None else delay, output=out, plot=plot,
                         animate=animate, progress=prog.callback, safety_log=not no_safety_log,
                         batched=not agent_by_agent)
        finally:
            prog.done()
    m = r.metrics
    if not r.protocol.get("within_guarantee", True):
        click.echo(f"setsynth: note: --delay {r.delay} exceeds communication.max_delay {sc.max_delay}: safety still "
                   f"holds (docs/method.md section 7), the formation spacing was not sized for it", err=True)
    state = "safe and complete" if r.ok else "FAILED (" + ", ".join(
        k for k, ok in (("unsafe", m["safe"]), ("goal not reached", m["goal_reached"]),
                        ("incomplete", m["complete"])) if not ok) + ")"
    click.echo(f"{out}: {state}; min distance {m['min_pairwise_distance']:.3f} m (alpha_min "
               f"{sc.alpha_min} m), mission time {m['mission_time']:.1f} s, fallbacks {int(m['fallbacks'])} "
               f"(hold {int(m['fallbacks_hold'])}, governor {int(m['fallbacks_governor'])}, dmpc "
               f"{int(m['fallbacks_dmpc'])}), certified bound min {m['safety_bound_min']:.3f} m, goal error "
               f"{m['goal_error']:.3f} m, formation error {m['formation_error_max']:.3f} m, seed {r.seed}")
    sys.exit(0 if r.ok else 1)


# ------------------------------------------------------------------ campaign
@main.command()
@click.argument("scenario", type=str)
@click.option("--runs", type=click.IntRange(1), required=True, help="Number of missions.")
@click.option("--seed", type=int, default=0, help="Root seed; run seeds are spawned from it (SeedSequence).")
@click.option("--workers", type=click.IntRange(1), default=2, help="Local workers (embedded cluster / pool).")
@click.option("--scheduler", type=str, default=None, metavar="ADDRESS", help="Address of a running Dask scheduler.")
@click.option("--disturbance", type=click.Choice(["uniform", "vertex", "worst"]), default="uniform",
              help="Disturbance of every run (as for run).")
@click.option("--drop", type=click.FloatRange(0.0, 1.0, max_open=True), default=0.0,
              help="Probability that a message delivery is lost, in every run.")
@click.option("--delay", type=click.IntRange(0), default=None,
              help="Message delivery delay, steps, in every run (default: communication.max_delay, else 0).")
@click.option("--steps", type=click.IntRange(1), default=None, help="Step limit (default: simulation.steps).")
@click.option("--engine", type=click.Choice(["auto", "dask", "pool"]), default="auto",
              help="auto: Dask when installed, else a process pool.")
@click.option("-o", "--output", type=str, default=None, metavar="CAMPAIGN.h5",
              help="Campaign file (default <scenario>.campaign.h5).")
@click.option("--plot", type=str, default=None, metavar="FIG.png",
              help="Histogram figure (default beside the campaign file).")
@click.option("--resume", is_flag=True, help="Finish only the runs missing from the campaign's journal.")
def campaign(scenario, runs, seed, workers, scheduler, disturbance, drop, delay, steps, engine, output, plot, resume):
    """Run many missions of SCENARIO.yaml; exit 1 if any run was unsafe."""
    from pathlib import Path
    from setsynth.campaign import plot_campaign, read_journal, run_campaign
    from setsynth.pipeline import build as do_build
    out = Path(output or Path(scenario).with_suffix("").name + ".campaign.h5")
    _check_outputs({"-o": out, "-o (journal)": out.with_name(out.name + ".journal.jsonl")}, plot=plot)
    prog = _Progress()
    with _errors(scenario):
        sc = _mission_scenario(scenario)
        try:
            fams = do_build(sc, progress=prog.callback)
        finally:
            prog.done()
    tty = sys.stderr.isatty()

    def progress(n, total, s):
        if tty:
            bar = "#" * int(30 * n / total)
            click.echo(f"\r[{bar:<30}] {n}/{total} runs, success {100 * s['success_rate']:.1f}%", err=True, nl=False)

    with _errors(scenario):
        try:
            s = run_campaign(scenario, fams.path, out, runs=runs, seed=seed, workers=workers, scheduler=scheduler,
                             disturbance=disturbance, drop=drop, delay=sc.max_delay if delay is None else delay,
                             resume=resume, steps=steps, engine=engine, progress=progress)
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


# ------------------------------------------------------------------ inspect, schema
@main.command()
@click.argument("file", type=str)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def inspect(file, as_json):
    """Summarise a families, run or campaign file."""
    from setsynth.inspect import summarize
    with _errors(file):
        summary, text = summarize(file)
    click.echo(json.dumps(summary, indent=1) if as_json else text)


@main.command()
def schema():
    """Print the JSON Schema of the scenario YAML (draft 2020-12) on stdout."""
    from setsynth.schema import scenario_schema
    click.echo(json.dumps(scenario_schema(), indent=1))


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
@click.option("--relay-radius", type=float, default=None,
              help="communication.relay_radius (m); default: the team's span at its start "
                   "when wider than twice the radius.")
@click.option("--relay-max", type=int, default=None,
              help="communication.relay_max (relayed entries per message); default: 16, or 8·ceil(sqrt(L)/8) "
                   "with the default spanning relay radius (32 for 1000 UAVs).")
@click.option("--steps", type=int, default=None, help="simulation.steps.")
@click.option("--name", type=str, default=None, help="Scenario name (default grid-<L>x<W>).")
@click.option("-o", "--output", type=str, default=None, help="File to write (default: stdout).")
def scenario_grid(uavs, width, corridor, spacing, far, comm_radius, relay_radius, relay_max, steps, name, output):
    """A big-team mission: L UAVs in a grid of levels WIDTH wide, one corridor (valid scenario YAML)."""
    import os
    import tempfile
    from pathlib import Path
    from setsynth.generate import grid_scenario
    try:
        text = grid_scenario(uavs, width, corridor, spacing, name=name, far=far, steps=steps,
                             comm_radius=comm_radius, relay_radius=relay_radius, relay_max=relay_max)
    except ValueError as exc:
        msg = str(exc)
        for k, opt in (("n_uav", "--uavs"), ("level_width", "--width"), ("comm_radius", "--comm-radius"),
                       ("relay_radius", "--relay-radius"), ("relay_max", "--relay-max"), ("spacing", "--spacing"),
                       ("far", "--far"), ("steps", "--steps")):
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
