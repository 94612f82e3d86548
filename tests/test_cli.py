"""The command line: exit codes, one-line errors, output paths checked first, help and README agree."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from conftest import DATA, ROOT


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "setsynth.cli.main", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env={**os.environ})


def test_cli_build_then_cache_hit_and_inspect(tmp_path):
    out = tmp_path / "c1.h5"
    r = cli("build", DATA / "corridor_c1.yaml", "-o", out)
    assert r.returncode == 0, r.stderr
    assert "built" in r.stdout and "C1: 22 sets (T_0..T_21), stop covered" in r.stdout
    r = cli("build", DATA / "corridor_c1.yaml", "-o", out)
    assert r.returncode == 0 and "cache hit" in r.stdout
    r = cli("inspect", out, "--json")
    s = json.loads(r.stdout)
    assert s["corridors"]["C1"]["chain"]["1"]["n_sets"] == 22
    assert s["corridors"]["C1"]["chain"]["1"]["certificates"]["one_step"] is True
    r = cli("inspect", out)
    assert "certificates pass" in r.stdout and "C1: 22 sets (T_0..T_21), stop covered" in r.stdout


BAD_CLI = [
    ("unknown: 1\n", "unknown key"),
    ((DATA / "corridor_c1.yaml").read_text().replace("Ts: 0.5", "Ts: -1"), "model.Ts"),
    ("model: {kind: double_integrator, dim: 2, Ts: 0.5}\n", "constraints: missing required key"),
    ("a: [1, 2\n", "invalid YAML"),
]


@pytest.mark.parametrize("text, match", BAD_CLI)
def test_cli_bad_input_exit_2_one_line_no_file(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    out = tmp_path / "out.h5"
    r = cli("build", p, "-o", out)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and str(p) in r.stderr and match in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and [q.name for q in tmp_path.iterdir()] == ["bad.yaml"]


def test_cli_inspect_foreign_file_exit_2(tmp_path):
    p = tmp_path / "foreign.h5"
    with h5py.File(p, "w") as f:
        f["x"] = 1
    r = cli("inspect", p)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a setsynth" in r.stderr
    r = cli("inspect", tmp_path / "missing.h5")
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_cli_missing_scenario_exit_2(tmp_path):
    r = cli("build", tmp_path / "nope.yaml")
    assert r.returncode == 2 and "cannot read file" in r.stderr and r.stderr.count("\n") == 1


def one_line_error(r, code=2):
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    return r.stderr


# ------------------------------------------------------------------ output paths, before any work
def _gusty(tmp_path):
    """A corridor file whose build fails (terminal set empty): an error of the build, if it runs."""
    p = tmp_path / "gusty.yaml"
    p.write_text((DATA / "corridor_c1.yaml").read_text().replace("box: [0.05, 0.05]", "box: [0.6, 0.6]"))
    return p


def _bad_outputs(tmp_path):
    (tmp_path / "a_dir").mkdir()
    (tmp_path / "a_file").write_text("x")
    return {"existing directory": (tmp_path / "a_dir", "is a directory"),
            "missing folder": (tmp_path / "nowhere" / "out.h5", "does not exist"),
            "folder is a file": (tmp_path / "a_file" / "out.h5", "not a folder")}


@pytest.mark.parametrize("case", ["existing directory", "missing folder", "folder is a file"])
def test_build_bad_output_fails_before_building(tmp_path, case):
    scen = _gusty(tmp_path)
    out, match = _bad_outputs(tmp_path)[case]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    err = one_line_error(cli("build", scen, "-o", out))
    assert str(out) in err and match in err and "disturbance" not in err     # the build never started
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_build_into_an_unwritable_folder(tmp_path):
    if not os.access("/proc", os.W_OK) and not Path("/proc/self").exists():
        pytest.skip("no /proc")
    err = one_line_error(cli("build", _gusty(tmp_path), "-o", "/proc/families.h5"))
    assert "/proc/families.h5" in err and "cannot write" in err


RUN_BAD = [
    (["-o", "{dir}"], "is a directory"),
    (["-o", "{missing}/run.h5"], "does not exist"),
    (["--plot", "{missing}/fig.png"], "--plot"),
    (["--plot", "fig.txt"], "unknown figure format"),
    (["-o", "{file}/run.h5", "--plot", "fig.png"], "not a folder"),
]


@pytest.mark.parametrize("opts, match", RUN_BAD)
def test_run_bad_output_writes_nothing_at_all(tmp_path, opts, match):
    """No run file, no figure, and not even the families in the cache: the paths are checked first."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "d").mkdir()
    (work / "f").write_text("x")
    args = [o.format(dir=work / "d", missing=work / "missing", file=work / "f") for o in opts]
    err = one_line_error(cli("run", DATA / "paper_fig3.yaml", *args, cwd=work))
    assert match in err
    assert sorted(p.name for p in work.iterdir()) == ["d", "f"]
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_campaign_bad_output_fails_before_building(tmp_path):
    (tmp_path / "d").mkdir()
    err = one_line_error(cli("campaign", DATA / "paper_fig3.yaml", "--runs", "2", "-o", tmp_path / "d"))
    assert "is a directory" in err
    assert not (tmp_path / "cache").exists()


# ------------------------------------------------------------------ option errors, messages
def test_usage_errors_are_one_line_exit_2(tmp_path):
    err = one_line_error(cli("run", DATA / "paper_fig3.yaml", "--steps", "0"))
    assert "--steps" in err and "paper_fig3" not in err            # the option is wrong, not the file
    one_line_error(cli("run"))
    one_line_error(cli("build", DATA / "corridor_c1.yaml", "--colour"))
    one_line_error(cli("frobnicate"))


def test_run_with_families_of_another_seed_and_its_summary(reference, tmp_path):
    """Families depend on the offline part only: a scenario that differs in seed, steps and
    perception uses them. The summary line has units; inspect --json has integer counts."""
    text = (DATA / "paper_fig3.yaml").read_text()
    p = tmp_path / "other.yaml"
    p.write_text(text.replace("seed: 0}", "seed: 7}").replace("radius: 6.5", "radius: 6.0"))
    out = tmp_path / "r.h5"
    r = cli("run", p, "--families", reference.path, "--steps", "4", "-o", out)
    assert r.returncode == 1, r.stderr                             # ran, but 4 steps do not finish the mission
    assert re.search(r"goal error [0-9.]+ m, formation error [0-9.]+ m, seed 7", r.stdout), r.stdout
    assert "min distance" in r.stdout, r.stdout
    s = json.loads(cli("inspect", out, "--json").stdout)
    assert s["schema"] == "setsynth.run" and s["schema_version"] == 1 and s["seed"] == 7
    assert isinstance(s["metrics"]["fallbacks"], int) and isinstance(s["metrics"]["infeasible_solves"], int)
    assert isinstance(s["steps"], int) and isinstance(s["metrics"]["complete"], bool)


def test_run_with_families_of_another_disturbance_says_rebuild(reference, tmp_path):
    p = tmp_path / "gustier.yaml"
    p.write_text((DATA / "paper_fig3.yaml").read_text().replace("box: [0.05, 0.05]", "box: [0.06, 0.06]"))
    err = one_line_error(cli("run", p, "--families", reference.path, "--steps", "2", "-o", tmp_path / "r.h5"))
    assert "built for another scenario" in err and f"rebuild with `setsynth build {p}" in err
    assert not (tmp_path / "r.h5").exists()


# ------------------------------------------------------------------ without the engine libraries
NO_ENGINE = ("import sys\n"
             "for m in ('cdd', 'cvxpy', 'clarabel', 'highspy'):\n"
             "    sys.modules[m] = None\n"
             "from setsynth.cli.main import main\n"
             "main()\n")


def cli_no_engine(*args, cwd=None):
    return subprocess.run([sys.executable, "-c", NO_ENGINE, *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def test_build_without_engine_says_what_to_install(tmp_path):
    out = tmp_path / "c1.h5"
    err = one_line_error(cli_no_engine("build", DATA / "corridor_c1.yaml", "-o", out))
    assert "pip install 'setsynth[engine]'" in err and "pycddlib" in err and "cvxpy" in err
    assert not out.exists()
    err = one_line_error(cli_no_engine("run", DATA / "paper_fig3.yaml", "-o", tmp_path / "r.h5"))
    assert "pip install 'setsynth[engine]'" in err and not (tmp_path / "r.h5").exists()


def test_run_with_families_needs_no_engine(reference, tmp_path):
    r = cli_no_engine("run", DATA / "paper_fig3.yaml", "--families", reference.path, "--steps", "3",
                      "-o", tmp_path / "r.h5")
    assert r.returncode == 1 and "goal error" in r.stdout, r.stderr      # ran (3 steps: not complete)
    assert (tmp_path / "r.h5").exists()


# ------------------------------------------------------------------ progress on a terminal
def test_progress_on_a_terminal_goes_to_stderr(reference, tmp_path):
    import pty
    master, slave = pty.openpty()
    try:
        r = subprocess.run([sys.executable, "-m", "setsynth.cli.main", "run", str(DATA / "paper_fig3.yaml"),
                            "--families", str(reference.path), "--steps", "3", "-o", str(tmp_path / "r.h5")],
                           stdout=subprocess.PIPE, stderr=slave, text=True)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
    err = b"".join(chunks).decode()
    assert "loading the scenario" in err and "setting up UAV 1/5" in err     # later updates: twice a second
    assert "step" not in r.stdout and "goal error" in r.stdout


def test_no_progress_when_stderr_is_not_a_terminal(reference, tmp_path):
    r = cli("run", DATA / "paper_fig3.yaml", "--families", reference.path, "--steps", "3", "-o", tmp_path / "r.h5")
    assert r.stderr == ""


# ------------------------------------------------------------------ README and --help agree
def _readme_synopsis():
    text = (ROOT / "README.md").read_text()
    block = text.split("## Command line", 1)[1].split("```", 2)[1]
    cmds = {}
    for line in block.splitlines():
        m = re.match(r"\s*setsynth (\w+)", line)
        if m:
            cur = m.group(1)
            cmds[cur] = set()
        if cmds:
            cmds[cur] |= set(re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", line.split("#")[0]))
    return cmds


def _help_table(cmd):
    """{option spec: help text} from ``setsynth CMD --help``."""
    out = cli(*cmd.split(), "--help").stdout
    rows, spec = {}, None
    for line in out.split("Options:", 1)[1].splitlines():
        if line.startswith("  -"):
            spec, _, text = line.strip().partition("  ")
            rows[spec] = text.strip()
        elif spec is not None and line.strip():
            rows[spec] = (rows[spec] + " " + line.strip()).strip()     # a wrapped help text
    return rows


def _help_options(cmd):
    """One set of aliases per option (``{"-o", "--output"}``), without --help."""
    specs = [set(re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", spec)) for spec in _help_table(cmd)]
    return [s for s in specs if "--help" not in s]


def test_readme_synopsis_lists_exactly_the_options_of_help():
    readme = _readme_synopsis()
    assert set(readme) == {"build", "run", "campaign", "inspect", "schema", "scenario"}
    for cmd, opts in readme.items():
        helped = _help_options("scenario grid" if cmd == "scenario" else cmd)
        assert [a for a in helped if not a & opts] == [], (cmd, "in --help, not in README")
        assert {o for o in opts if not any(o in a for a in helped)} == set(), (cmd, "in README, not in --help")


@pytest.mark.parametrize("cmd", ["build", "run", "campaign", "inspect", "schema"])
def test_every_option_has_help_text(cmd):
    table = _help_table(cmd)
    assert table and all(text for text in table.values()), table


def test_run_agent_by_agent_writes_the_same_run_file(reference, tmp_path):
    """``run --agent-by-agent`` selects the agent-by-agent path: the run file's states, references
    and /safety table are those of the default batched path, bit for bit (40 steps of the reference,
    long enough for the grid to meet C1's walls)."""
    import numpy as np
    files = {}
    for flag in ((), ("--agent-by-agent",)):
        out = tmp_path / f"r{len(flag)}.h5"
        r = cli("run", DATA / "paper_fig3.yaml", "--families", reference.path, "--steps", "40", "-o", out, *flag)
        assert r.returncode == 1, r.stderr                         # ran; 40 steps do not finish the mission
        files[len(flag)] = out
    with h5py.File(files[0]) as a, h5py.File(files[1]) as b:
        for key in ("uav/state", "uav/reference", "safety"):
            assert np.array_equal(a[key][()], b[key][()]), key
        # the flag reaches the simulator: the two files record different paths, the same QP paths
        assert (a["protocol"].attrs["path"], b["protocol"].attrs["path"]) == ("batched", "agent")
        assert a["protocol"].attrs["qp_paths"] == b["protocol"].attrs["qp_paths"]
