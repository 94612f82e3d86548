"""Online runtime of setsynth (installed as ``setsynth.runtime``).

A light runtime: it reads a families file (h5py), never computes a set, and imports neither cvxpy
nor pycddlib. Each UAV is an :class:`~setsynth.runtime.agent.Agent` with one verb,
``u, outbox = agent.step(measurement, inbox)``; the simulator owns the plants and the disturbance.

>>> from setsynth.runtime import simulate                       # doctest: +SKIP
>>> run = simulate("data/paper_fig3.yaml", seed=0)              # doctest: +SKIP
>>> run.metrics["min_pairwise_distance"], run.ok                # doctest: +SKIP
"""
from __future__ import annotations


def simulate(scenario, families=None, *, seed=None, steps=None, disturbance="uniform", drop=0.0, delay=0,
             output=None, plot=None, animate=None, progress=None, order=None, safety_log=True,
             batched=True):
    """Fly the mission of a scenario; return a :class:`~setsynth.runtime.simulator.RunResult`.

    Parameters
    ----------
    scenario : str, Path or Scenario
    families : str or Path or Families, optional
        A families file. Without it the families are built or taken from the cache
        (``setsynth.build``; that step needs the offline engine).
    seed : int, optional
        Disturbance realisation (default: the scenario's ``simulation.seed``).
    disturbance : "uniform" | "vertex" | "worst"
    drop, delay : message loss probability per delivery; per-delivery extra delay bound in steps
    order : list of ids, optional
        The order in which the simulator calls the agents (it changes nothing: a test checks it).
    safety_log : bool
        Record the ``/safety`` evidence table (turn off for very large teams).
    batched : bool
        The batched path (default; inbox merges of all agents in one vectorised pass) or the
        agent-by-agent one; both give bit-identical runs.
    output : str or Path, optional
        Write the run file there.
    plot : str or Path, optional
        Write the figure there (needs matplotlib).
    animate : str or Path, optional
        Write the animation there, ``.gif`` or ``.mp4`` (needs matplotlib; MP4 needs ffmpeg). The
        path is checked before the mission is flown (:func:`.animate.check_animation_path`).
    """
    from setsynth.scenario import Scenario, load_scenario
    from .simulator import simulate as _simulate
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if plot is not None:                 # output paths checked before the mission is flown
        from .plot import check_output
        check_output(plot)
    if animate is not None:
        from .animate import check_animation_path
        check_animation_path(animate)
    if families is None:
        from setsynth.pipeline import build
        families = build(sc)
    run = _simulate(sc, families, seed=seed, steps=steps, disturbance=disturbance, drop=drop, delay=delay,
                    progress=progress, order=order, safety_log=safety_log, batched=batched)
    if output is not None:
        run.write(output)
    if plot is not None or animate is not None:
        from .families import load_runtime_families
        corridors, _, _ = load_runtime_families(getattr(families, "path", families), sc)
        if plot is not None:
            from .plot import plot_run
            plot_run(run, corridors, plot)
        if animate is not None:
            from .animate import animate_run
            animate_run(run, corridors, animate)
    return run
