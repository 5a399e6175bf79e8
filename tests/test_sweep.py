"""``lemurs sweep``: spec validation, run expansion, the local and Ray launchers, resume,
failures, Ctrl-C, the wandb export, and one tiny real sweep end to end.

Orchestration tests run a small stand-in for ``lemurs fit`` (``FAKE_FIT`` below, injected
through ``run_sweep(command=...)``) that follows the run-directory contract in milliseconds;
the end-to-end test runs the real ``lemurs fit``.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from lemurs.studies import sweep as sweep_module
from lemurs import training
from lemurs.studies.sweep import (
    SweepError,
    SweepSpecError,
    expand_runs,
    export_wandb_sweep,
    format_option_value,
    load_index,
    load_spec,
    plan_runs,
    run_sweep,
)

REPO = Path(__file__).resolve().parents[1]
SWEEPS = REPO / "configs" / "sweeps"

# A stand-in for `lemurs fit`: honours --run_root/--run_name/--ckpt_path, writes metrics.csv,
# checkpoints/last.ckpt and summary.json, records every call (argv, pid, OMP_NUM_THREADS) in
# the file given by --fake_calls, sleeps --fake_sleep seconds, and fails for --model.j_form=bogus.
# (Options, not environment variables: a Ray task does not inherit the sweep's environment.)
FAKE_FIT = textwrap.dedent(
    '''
    import json, os, sys, time
    args = sys.argv[1:]
    if args and args[0] == "fit":
        args = args[1:]
    options, configs, i = {}, [], 0
    while i < len(args):
        if args[i] == "--config":
            configs.append(args[i + 1]); i += 2
        elif "=" in args[i]:
            key, value = args[i][2:].split("=", 1); options[key] = value; i += 1
        else:
            options[args[i][2:]] = args[i + 1]; i += 2
    with open(options["fake_calls"], "a") as calls:
        calls.write(json.dumps({"argv": sys.argv[1:], "pid": os.getpid(), "threads": os.environ.get("OMP_NUM_THREADS")}) + "\\n")
    run_dir = os.path.join(options["run_root"], options["run_name"])
    if os.path.exists(run_dir) and options.get("ckpt_path") != "last":
        run_dir += "-2"
    os.makedirs(os.path.join(run_dir, "checkpoints"), exist_ok=True)
    print("fake fit", options, configs, flush=True)
    if options.get("model.j_form") == "bogus":
        print("lemurs fit: error: invalid J form 'bogus'; valid: gyrator, general", file=sys.stderr)
        sys.exit(2)
    time.sleep(float(options.get("fake_sleep", "0")))
    steps = int(options.get("trainer.max_steps", 3))
    seed = int(options["seed_everything"])
    with open(os.path.join(run_dir, "metrics.csv"), "w") as metrics:
        metrics.write("epoch,step,train_loss,val_loss\\n")
        for step in range(steps):
            metrics.write(f"0,{step},{1.0 / (step + 1)},{(seed + 1) / (step + 1)}\\n")
    open(os.path.join(run_dir, "checkpoints", "last.ckpt"), "w").write("checkpoint")
    summary = {"task": options["data.task"], "backbone": options["model.backbone"], "robots": 4, "seed": seed,
               "data_seed": 0, "parameters": 2208, "steps": steps, "best_val_loss": (seed + 1) / steps,
               "final_val_loss": (seed + 1) / steps, "untrained_val_loss": 10.0, "wall_time_s": 0.1,
               "status": "completed", "error": None, "run_dir": run_dir}
    json.dump(summary, open(os.path.join(run_dir, "summary.json"), "w"))
    '''
)


@pytest.fixture
def fake_fit(tmp_path):
    """``(command, calls)``: the stand-in ``lemurs fit`` and a reader of its recorded calls."""
    script = tmp_path / "fake_fit.py"
    script.write_text(FAKE_FIT)
    calls_file = tmp_path / "calls.jsonl"

    def calls() -> list[dict]:
        if not calls_file.exists():
            return []
        return [json.loads(line) for line in calls_file.read_text().splitlines()]

    return [sys.executable, str(script), f"--fake_calls={calls_file}"], calls


def write_spec(path: Path, spec: dict) -> Path:
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def tiny_spec(**extra) -> dict:
    spec = {
        "name": "tiny",
        "grid": {"task": ["fixed_swapping"], "backbone": ["self_attention", "mlp"], "seed": [0, 1]},
        "overrides": {"trainer.max_steps": 4},
    }
    spec.update(extra)
    return spec


# --------------------------------------------------------------------------------------
# Shipped sweep configs and dry runs
# --------------------------------------------------------------------------------------


def test_paper_comparison_dry_run_lists_36_runs(capsys):
    result = run_sweep(SWEEPS / "paper_comparison.yaml", dry_run=True, sweep_dir="/nonexistent/sweep")
    assert result.dry_run and len(result.runs) == 36
    names = [run["name"] for run in result.runs]
    assert len(set(names)) == 36
    assert {(r["task"], r["backbone"]) for r in result.runs} == {
        (t, b) for t in ("fixed_swapping", "time_varying_swapping", "flocking") for b in ("self_attention", "mlp", "gnn", "gnnsa")
    }
    assert sorted({r["seed"] for r in result.runs}) == [0, 1, 2]
    assert "time_varying_swapping-gnnsa-s2" in names
    assert all(run["action"] == "run" for run in result.runs)
    command = result.runs[0]["command"]
    assert command[command.index("fit") + 1 :][:4] == [
        "--config",
        str(REPO / "configs" / "base.yaml"),
        "--config",
        str(REPO / "configs" / "experiments" / "fixed_swapping-self_attention.yaml"),
    ]
    assert "--trainer.max_steps=10000" in command
    assert command[-4:] == ["--run_root", "/nonexistent/sweep/runs", "--run_name", "fixed_swapping-self_attention-s0"]
    printed = capsys.readouterr().out
    assert "36 runs" in printed and "time_varying_swapping-gnnsa-s2" in printed
    assert not Path("/nonexistent/sweep").exists()


def test_cpu_comparison_has_the_same_grid_sized_for_two_cores():
    paper = expand_runs(load_spec(SWEEPS / "paper_comparison.yaml"))
    cpu_spec = load_spec(SWEEPS / "results_comparison.yaml")
    cpu = expand_runs(cpu_spec)
    assert [r.name for r in cpu] == [r.name for r in paper]
    assert cpu_spec.jobs == 2
    assert cpu_spec.overrides["trainer.max_steps"] == 1000  # the budget docs/results.md reports
    assert cpu_spec.overrides["data.eval_windows"] < 200


def test_ablation_dry_run_counts_depths_and_j_forms(tmp_path):
    result = run_sweep(SWEEPS / "ablation_attention_depth.yaml", dry_run=True, sweep_dir=tmp_path / "ablation")
    assert len(result.runs) == 3 * 2 * 3
    assert not (tmp_path / "ablation").exists()  # a dry run writes nothing
    names = {run["name"] for run in result.runs}
    assert "fixed_swapping-self_attention-s0-hiddenfeaturesempty-jformgyrator" in names
    assert "fixed_swapping-self_attention-s2-hiddenfeatures8x8-jformgeneral" in names
    depths = {json.dumps(run["overrides"]["model.backbone_options.hidden_features"]) for run in result.runs}
    assert depths == {"[]", "[8]", "[8, 8]"}
    deep = next(r for r in result.runs if r["name"].endswith("s1-hiddenfeatures8x8-jformgeneral"))
    assert "--model.backbone_options.hidden_features=[8, 8]" in deep["command"]
    assert "--model.j_form=general" in deep["command"]
    assert "--seed_everything=1" in deep["command"]


@pytest.mark.parametrize("path", sorted(SWEEPS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_sweep_spec_is_valid(path):
    spec = load_spec(path)
    assert spec.name == path.stem  # the default sweep directory sweeps/<name> matches the file
    plans = plan_runs(spec)  # every config file exists
    assert plans and len({plan.name for plan in plans}) == len(plans)


def test_option_values_are_written_as_lemurs_fit_reads_them():
    assert format_option_value([8, 8]) == "[8, 8]"
    assert format_option_value([]) == "[]"
    assert format_option_value(None) == "null"
    assert format_option_value(True) == "true"
    assert format_option_value(1e-3) == "0.001"
    for number in (1e-05, 2.5e-07, 3e20, float("inf")):
        assert yaml.safe_load(format_option_value(number)) == number  # read back as a float
    assert format_option_value("general") == "general"
    for value in ({"hidden_features": [8]}, [1e-05, None, "a b"], {"nested": {"x": [[], [2.5]]}}):
        assert yaml.safe_load(format_option_value(value)) == value
        assert "\n" not in format_option_value(value)


def test_run_names_use_short_distinct_axis_labels():
    spec = load_spec(
        {
            "name": "names",
            "grid": {
                "task": ["fixed_swapping"],
                "backbone": ["Self-Attention"],  # canonicalised
                "seed": [3],
                "overrides": {"data.window": [5], "model.window": [7], "model.lr": [0.001], "data.robots": [8]},
            },
        }
    )
    (plan,) = expand_runs(spec)
    assert plan.name == "fixed_swapping-self_attention-s3-datawindow5-modelwindow7-lr0.001-robots8"
    assert plan.backbone == "self_attention"


def test_explicit_runs_join_the_grid_and_duplicates_are_listed_once():
    spec = load_spec(
        tiny_spec(
            runs=[
                {"task": "flocking", "backbone": "self_attention", "seed": 0, "overrides": {"model.j_form": "general"}},
                {"task": "fixed_swapping", "backbone": "mlp", "seed": 1},  # already in the grid
            ]
        )
    )
    plans = expand_runs(spec)
    assert len(plans) == 5
    extra = plans[-1]
    assert extra.name == "flocking-self_attention-s0-jformgeneral"
    assert extra.options == {"trainer.max_steps": 4, "model.j_form": "general"}


# --------------------------------------------------------------------------------------
# Malformed specs: a clear error before anything runs
# --------------------------------------------------------------------------------------

GRID = {"task": ["fixed_swapping"], "backbone": ["self_attention"], "seed": [0]}


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"name": "x", "grid": GRID, "overide": {}}, r"unknown key 'overide' \(did you mean 'overrides'\?\); valid keys: name, description, configs"),
        ({"name": "x", "grid": {}}, r"'grid' is empty"),
        ({"name": "x", "grid": {**GRID, "seed": []}}, r"grid.seed is empty"),
        ({"name": "x", "grid": {**GRID, "backbone": ["transformer_xl"]}}, r"unknown backbone 'transformer_xl'; valid backbones: .*self_attention"),
        ({"name": "x", "grid": {**GRID, "task": ["swapping"]}}, r"unknown task 'swapping'; valid tasks: .*fixed_swapping"),
        ({"name": "x", "grid": {**GRID, "task": "fixed_swapping"}}, r"grid.task must be a list of values, got str 'fixed_swapping' \(write \['fixed_swapping'\]"),
        ({"name": "x", "grid": {**GRID, "overrides": {"data.robots": 8}}}, r"grid.overrides.data.robots must be a list of values, got int 8"),
        ({"name": "x", "grid": {**GRID, "seed": ["zero"]}}, r"a seed must be a non-negative integer, got str 'zero'"),
        ({"name": "x", "grid": {**GRID, "robots": [4]}}, r"grid: unknown key 'robots'; valid keys: task, backbone, seed, overrides"),
        ({"name": "x", "grid": GRID, "overrides": {"run_root": "elsewhere"}}, r"option 'run_root' is set by the sweep itself"),
        ({"name": "x", "grid": GRID, "overrides": {"--trainer.max_steps": 3}}, r"without leading dashes"),
        ({"name": "x", "grid": {**GRID, "backbone": ["self_attention", "lemurs"]}}, r"names the same backbone twice"),
        ({"name": "x"}, r"nothing to run"),
        ({"name": "x", "runs": [{"task": "fixed_swapping"}]}, r"runs\[0\] needs a 'backbone'"),
        ({"name": "a/b", "grid": GRID}, r"'name' must be a filesystem-safe string"),
        ({"name": "x", "grid": GRID, "run_config": "configs/{model}.yaml"}, r"unknown placeholder 'model'; valid: \{task\}, \{backbone\}, \{seed\}"),
    ],
)
def test_malformed_specs_fail_before_anything_runs(tmp_path, fake_fit, spec, message):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", spec)
    with pytest.raises(SweepSpecError, match=message):
        run_sweep(path, sweep_dir=tmp_path / "sweep", command=command, progress=False)
    assert not (tmp_path / "sweep").exists()
    assert calls() == []


def test_cli_reports_a_bad_spec_in_one_line_with_exit_code_2(tmp_path, capsys):
    path = write_spec(tmp_path / "spec.yaml", {"name": "x", "grid": {**GRID, "backbone": ["nope"]}})
    assert sweep_module.main([str(path), "--sweep-dir", str(tmp_path / "sweep")]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("lemurs sweep: error:") and "unknown backbone 'nope'" in error and "\n" not in error
    assert not (tmp_path / "sweep").exists()
    assert sweep_module.main([str(tmp_path / "missing.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_missing_config_file_fails_before_anything_runs(tmp_path, fake_fit):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec(run_config="configs/experiments/{task}-{backbone}-nope.yaml"))
    with pytest.raises(SweepSpecError, match=r"fixed_swapping-self_attention-nope.yaml \(needed by 2 run\(s\)"):
        run_sweep(path, sweep_dir=tmp_path / "sweep", command=command, progress=False)
    assert not (tmp_path / "sweep").exists() and calls() == []


# --------------------------------------------------------------------------------------
# Orchestration with the stand-in `lemurs fit`
# --------------------------------------------------------------------------------------


def test_a_failing_run_is_reported_with_its_log_and_the_others_finish(tmp_path, fake_fit, capsys):
    command, calls = fake_fit
    spec = tiny_spec()
    spec["grid"]["overrides"] = {"model.j_form": ["gyrator", "bogus"]}
    path = write_spec(tmp_path / "spec.yaml", spec)
    sweep_dir = tmp_path / "sweep"
    result = run_sweep(path, sweep_dir=sweep_dir, jobs=2, command=command)
    assert result.counts == {"completed": 4, "failed": 4}
    assert len(calls()) == 8
    stderr = capsys.readouterr().err
    index = load_index(sweep_dir)
    assert index["counts"]["completed"] == 4 and index["counts"]["failed"] == 4
    for entry in index["runs"]:
        assert Path(entry["log"]) == sweep_dir / "runs" / f"{entry['name']}.log"
        assert Path(entry["log"]).is_file()
        if entry["name"].endswith("jformbogus"):
            assert entry["status"] == "failed" and entry["returncode"] == 2
            assert "invalid J form 'bogus'" in entry["error"]
            assert f"log: {entry['log']}" in stderr
            assert "fake fit" in Path(entry["log"]).read_text()  # the child's stdout went to the log
        else:
            assert entry["status"] == "completed" and entry["error"] is None
            assert entry["metrics"]["best_val_loss"] == pytest.approx((entry["seed"] + 1) / 4)
            assert entry["metrics"]["parameters"] == 2208
            assert entry["overrides"] == {"model.j_form": "gyrator"}
    rows = (sweep_dir / "index.csv").read_text().splitlines()
    assert rows[0].startswith("name,task,backbone,seed,overrides,status,best_val_loss")
    assert len(rows) == 9 and sum(",failed," in row for row in rows) == 4
    assert (sweep_dir / "spec.yaml").read_text() == path.read_text()
    assert sweep_module.main([str(path), "--sweep-dir", str(sweep_dir), "--no-progress"]) == 1  # failures -> exit 1
    assert len(calls()) == 8  # ... and nothing reran

    # --rerun-failed reruns exactly the failed runs and keeps the failed attempts aside
    again = run_sweep(path, sweep_dir=sweep_dir, jobs=2, command=command, rerun_failed=True, progress=False)
    assert len(calls()) == 12 and again.counts == {"completed": 4, "failed": 4}
    bogus = next(e for e in again.runs if e["name"] == "fixed_swapping-mlp-s1-jformbogus")
    assert bogus["attempts"] == 2
    kept = sorted(p.name for p in (sweep_dir / "attempts").iterdir())
    assert "fixed_swapping-mlp-s1-jformbogus.failed-1" in kept and "fixed_swapping-mlp-s1-jformbogus.failed-1.log" in kept


def test_resume_skips_completed_runs_and_resumes_interrupted_ones(tmp_path, fake_fit):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    sweep_dir = tmp_path / "sweep"
    first = run_sweep(path, sweep_dir=sweep_dir, jobs=2, command=command, progress=False)
    assert first.counts == {"completed": 4} and len(calls()) == 4
    before = {e["name"]: (e["started"], Path(e["log"]).stat().st_mtime_ns) for e in load_index(sweep_dir)["runs"]}

    second = run_sweep(path, sweep_dir=sweep_dir, jobs=2, command=command, progress=False)
    assert len(calls()) == 4  # nothing ran
    assert second.counts == {"completed": 4}
    after = {e["name"]: (e["started"], Path(e["log"]).stat().st_mtime_ns) for e in load_index(sweep_dir)["runs"]}
    assert after == before

    # a run the sweep had to stop (index: interrupted; summary gone) resumes from last.ckpt
    index = load_index(sweep_dir)
    index["runs"][1]["status"] = "interrupted"
    (sweep_dir / "index.json").write_text(json.dumps(index))
    name = index["runs"][1]["name"]
    (sweep_dir / "runs" / name / "summary.json").unlink()
    plan = run_sweep(path, sweep_dir=sweep_dir, command=command, dry_run=True)
    assert [r["action"] for r in plan.runs] == ["skip", "resume", "skip", "skip"]
    third = run_sweep(path, sweep_dir=sweep_dir, command=command, progress=False)
    assert third.counts == {"completed": 4}
    (resumed,) = calls()[4:]
    assert resumed["argv"][-4:] == ["--run_name", name, "--ckpt_path", "last"]


def test_a_changed_spec_or_an_unreadable_index_is_kept_not_overwritten(tmp_path, fake_fit, capsys):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    sweep_dir = tmp_path / "sweep"
    run_sweep(path, sweep_dir=sweep_dir, command=command, progress=False)
    original = path.read_text()
    write_spec(path, tiny_spec(overrides={"trainer.max_steps": 5}))
    result = run_sweep(path, sweep_dir=sweep_dir, command=command)
    assert len(calls()) == 4 and result.counts == {"completed": 4}  # completed runs are not redone ...
    assert "completed earlier with other options" in capsys.readouterr().err  # ... but the change is reported
    assert (sweep_dir / "spec.previous-1.yaml").read_text() == original
    assert (sweep_dir / "spec.yaml").read_text() == path.read_text()

    (sweep_dir / "index.json").write_text("{not json")
    result = run_sweep(path, sweep_dir=sweep_dir, command=command)
    assert "is not valid JSON" in capsys.readouterr().err
    assert (sweep_dir / "index.unreadable-1.json").read_text() == "{not json"
    assert result.counts == {"completed": 4} and len(calls()) == 4  # statuses recovered from summary.json
    assert load_index(sweep_dir)["counts"]["completed"] == 4


def test_only_selects_runs_by_name_glob(tmp_path, fake_fit):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    result = run_sweep(path, sweep_dir=tmp_path / "sweep", command=command, only="*-mlp-*", progress=False)
    assert sorted(e["name"] for e in result.by_status("completed")) == ["fixed_swapping-mlp-s0", "fixed_swapping-mlp-s1"]
    assert len(result.by_status("skipped")) == 2 and len(calls()) == 2
    with pytest.raises(SweepError, match=r"--only '\*gnn\*' matches none of the 4 runs"):
        run_sweep(path, sweep_dir=tmp_path / "sweep", command=command, only=["*gnn*"], progress=False)


def test_each_child_gets_cores_divided_by_jobs_threads(tmp_path, fake_fit, monkeypatch):
    command, calls = fake_fit
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)))
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    run_sweep(path, sweep_dir=tmp_path / "a", jobs=3, command=command, progress=False)
    assert {call["threads"] for call in calls()} == {"2"}  # 8 // 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    run_sweep(path, sweep_dir=tmp_path / "b", jobs=4, command=command, progress=False)
    assert {call["threads"] for call in calls()[4:]} == {"1"}  # max(1, 2 // 4)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_ctrl_c_stops_the_children_and_the_index_says_which_runs_were_interrupted(tmp_path, fake_fit):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    sweep_dir = tmp_path / "sweep"
    driver = tmp_path / "driver.py"
    driver.write_text(
        "import signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job starts with SIGINT ignored\n"
        "from lemurs.studies.sweep import run_sweep\n"
        f"result = run_sweep({str(path)!r}, sweep_dir={str(sweep_dir)!r}, jobs=2, command={command + ['--fake_sleep=60']!r}, grace=5)\n"
        "sys.exit(130 if result.interrupted else 0)\n"
    )
    process = subprocess.Popen([sys.executable, str(driver)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while len(calls()) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(calls()) == 2, "the two first runs did not start"
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 130, output
    assert "sweep interrupted" in output.decode()
    for call in calls():
        assert not _alive(call["pid"])
    index = load_index(sweep_dir)
    statuses = {e["name"]: e["status"] for e in index["runs"]}
    assert statuses == {
        "fixed_swapping-self_attention-s0": "interrupted",
        "fixed_swapping-self_attention-s1": "interrupted",
        "fixed_swapping-mlp-s0": "pending",
        "fixed_swapping-mlp-s1": "pending",
    }
    assert "# lemurs sweep: run stopped" in (sweep_dir / "runs" / "fixed_swapping-self_attention-s0.log").read_text()
    # the next invocation restarts the interrupted runs (no checkpoint yet) and keeps their partial directories
    result = run_sweep(path, sweep_dir=sweep_dir, jobs=2, command=command, progress=False)
    assert result.counts == {"completed": 4}
    assert (sweep_dir / "attempts" / "fixed_swapping-self_attention-s0.incomplete-1").is_dir()


def test_a_sweep_directory_is_used_by_one_sweep_at_a_time(tmp_path, fake_fit):
    import fcntl

    command, _ = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    sweep_dir = tmp_path / "sweep"
    sweep_dir.mkdir()
    with open(sweep_dir / ".lock", "w") as holder:
        fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(SweepError, match="another 'lemurs sweep' is running"):
            run_sweep(path, sweep_dir=sweep_dir, command=command, progress=False)


# --------------------------------------------------------------------------------------
# Ray
# --------------------------------------------------------------------------------------


def test_the_ray_launcher_without_ray_says_how_to_install_it(tmp_path, fake_fit, monkeypatch):
    command, calls = fake_fit
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    with pytest.raises(SweepError, match=r"pip install 'lemurs\[ray\]'"):
        run_sweep(path, sweep_dir=tmp_path / "sweep", launcher="ray", command=command, progress=False)
    assert calls() == []


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def ray_head(monkeypatch):
    """A one-node Ray cluster (2 CPUs) started on this machine for the test, stopped after it.

    Ray's processes share the process group of the ``ray start`` that launched them (run in
    its own session), so teardown stops exactly them, by that group id.
    """
    import ray  # noqa: F401  (the ray extra is part of the test environment: scripts/test.sh installs dev,ray)

    token = secrets.token_hex(16)  # Ray's token authentication; the driver needs the same token
    monkeypatch.setenv("RAY_AUTH_TOKEN", token)
    temp = tempfile.mkdtemp(prefix="lemurs-ray-", dir="/tmp")  # short: Ray's unix sockets live here
    port = _free_port()
    command = [
        str(Path(sys.executable).with_name("ray")), "start", "--head", "--port", str(port),
        "--node-ip-address", "127.0.0.1", "--num-cpus", "2", "--include-dashboard=false",
        "--disable-usage-stats", "--temp-dir", temp,
        "--ray-client-server-port", str(_free_port()), "--dashboard-agent-listen-port", str(_free_port()),
    ]  # fmt: skip
    started = subprocess.run(command, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=120, start_new_session=True)
    group = None
    try:
        assert started.returncode == 0, started.stdout + started.stderr
        found = re.search(r"--address='([^']+)'", started.stdout + started.stderr)
        address = found.group(1) if found else f"127.0.0.1:{port}"
        group = _ray_group(temp)
        yield address
    finally:
        if group is None:  # started partly, or failed after starting
            try:
                group = _ray_group(temp)
            except AssertionError:
                group = None
        if group is not None:
            _stop_group(group)
        shutil.rmtree(temp, ignore_errors=True)


def _ray_group(temp: str) -> int:
    """The process group of the Ray processes whose command line names ``temp``."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if temp in (entry / "cmdline").read_bytes().decode(errors="replace"):
                    return os.getpgid(int(entry.name))
            except (OSError, ProcessLookupError):
                continue
    raise AssertionError(f"no Ray process found for {temp}")


def _stop_group(group: int) -> None:
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(group, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            members = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _in_group(int(p.name), group)]
            if not members:
                return
            time.sleep(0.2)


def _in_group(pid: int, group: int) -> bool:
    try:
        return os.getpgid(pid) == group and _alive(pid)
    except (ProcessLookupError, OSError):
        return False


def test_ray_launcher_runs_every_run_as_a_task_on_an_existing_cluster(tmp_path, fake_fit, ray_head, monkeypatch):
    command, calls = fake_fit
    spec = tiny_spec()
    spec["grid"]["overrides"] = {"model.j_form": ["gyrator"]}
    spec["runs"] = [{"task": "fixed_swapping", "backbone": "self_attention", "seed": 5, "overrides": {"model.j_form": "bogus"}}]
    path = write_spec(tmp_path / "spec.yaml", spec)
    sweep_dir = tmp_path / "sweep"
    result = run_sweep(path, sweep_dir=sweep_dir, launcher="ray", ray_address=ray_head, ray_cpus_per_run=1, command=command, progress=False)
    assert result.counts == {"completed": 4, "failed": 1}
    recorded = calls()
    assert len(recorded) == 5
    assert {call["threads"] for call in recorded} == {"1"}  # --ray-cpus-per-run
    index = load_index(sweep_dir)
    assert index["launcher"] == "ray"
    failed = next(e for e in index["runs"] if e["status"] == "failed")
    assert failed["name"] == "fixed_swapping-self_attention-s5-jformbogus" and "invalid J form" in failed["error"]
    assert "lemurs fit: error" in Path(failed["log"]).read_text()
    # resumable there too: nothing runs a second time
    again = run_sweep(path, sweep_dir=sweep_dir, launcher="ray", ray_address=ray_head, command=command, progress=False)
    assert len(calls()) == 5 and again.counts == {"completed": 4, "failed": 1}

    # Ctrl-C cancels the tasks, and a cancelled task stops its run's processes
    sleepy_dir = tmp_path / "sleepy"
    driver = tmp_path / "driver.py"
    driver.write_text(
        "import signal, sys\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "from lemurs.studies.sweep import run_sweep\n"
        f"result = run_sweep({str(path)!r}, sweep_dir={str(sleepy_dir)!r}, launcher='ray', ray_address={ray_head!r}, "
        f"command={command + ['--fake_sleep=120']!r}, grace=5)\n"
        "sys.exit(130 if result.interrupted else 0)\n"
    )
    process = subprocess.Popen([sys.executable, str(driver)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 90
    while len(calls()) < 7 and time.monotonic() < deadline:  # the cluster's 2 CPUs run 2 tasks at a time
        time.sleep(0.2)
    assert len(calls()) == 7, "two runs did not start on the cluster"
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=90)
    assert process.returncode == 130, output
    started = calls()[5:]
    deadline = time.monotonic() + 20
    while any(_alive(call["pid"]) for call in started) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(call["pid"]) for call in started)
    index = load_index(sleepy_dir)
    assert {e["status"] for e in index["runs"]} == {"interrupted"}  # submitted (running or queued), then stopped
    for call in started:
        name = call["argv"][call["argv"].index("--run_name") + 1]
        assert "# lemurs sweep: run stopped" in (sleepy_dir / "runs" / f"{name}.log").read_text()


def test_ray_launcher_names_an_unreachable_cluster(tmp_path, fake_fit):
    command, calls = fake_fit
    path = write_spec(tmp_path / "spec.yaml", tiny_spec())
    port = _free_port()  # nothing listens there
    with pytest.raises(SweepError, match=rf"could not connect to the Ray cluster at '127.0.0.1:{port}': nothing listens there"):
        run_sweep(path, sweep_dir=tmp_path / "sweep", launcher="ray", ray_address=f"127.0.0.1:{port}", command=command, progress=False)
    assert calls() == []


# --------------------------------------------------------------------------------------
# wandb sweep export
# --------------------------------------------------------------------------------------


def _agent_command(document: dict, combination: dict) -> list[str]:
    """The command ``wandb agent`` would run for one grid point (wandb's own macro expansion)."""
    from wandb.sdk.launch.sweeps.utils import create_sweep_command_args

    arguments = create_sweep_command_args({"args": {key: {"value": value} for key, value in combination.items()}})
    expanded: list[str] = []
    for part in document["command"]:
        if part == "${args}":
            expanded += arguments["args"]
        elif part == "${env}":
            expanded.append("/usr/bin/env")
        elif part == "${interpreter}":
            expanded.append("python")
        else:
            expanded.append(part)
    return expanded


def _options(argv: list[str]) -> dict:
    """``--key=value`` options read back as jsonargparse reads them (YAML values)."""
    options = {}
    for part in argv:
        if part.startswith("--") and "=" in part:
            key, value = part[2:].split("=", 1)
            options[key] = yaml.safe_load(value)
    return options


def test_wandb_export_is_a_grid_sweep_whose_commands_match_the_local_runs(tmp_path):
    spec = load_spec(SWEEPS / "ablation_attention_depth.yaml")
    target = export_wandb_sweep(spec, tmp_path / "wandb-sweep.yaml", sweep_dir=tmp_path / "sweep")
    document = yaml.safe_load(target.read_text())
    assert document["method"] == "grid" and document["name"] == "ablation_attention_depth"
    assert document["program"] == "lemurs/cli.py"
    assert document["metric"] == {"name": "val_loss", "goal": "minimize"}
    assert document["command"][:5] == ["${env}", "${interpreter}", "-m", "lemurs.cli", "fit"]
    parameters = document["parameters"]
    assert all(set(p) == {"values"} for p in parameters.values())
    assert parameters == {
        "data.task": {"values": ["fixed_swapping"]},
        "model.backbone": {"values": ["self_attention"]},
        "seed_everything": {"values": [0, 1, 2]},
        "model.backbone_options.hidden_features": {"values": [[], [8], [8, 8]]},
        "model.j_form": {"values": ["gyrator", "general"]},
    }
    # the experiment config is passed once, before the fixed overrides, then ${args} (which win)
    command = [str(Path(part).resolve()) if part.endswith(".yaml") else part for part in document["command"]]
    run_config = str(REPO / "configs" / "experiments" / "fixed_swapping-self_attention.yaml")
    assert command.index(run_config) < command.index("--trainer.max_steps=3000") < command.index("${args}")
    assert command[-3] == "--run_root" and Path(command[-2]).resolve() == tmp_path / "sweep" / "runs"
    assert command[-1] == "--wandb_mode=online"

    # every grid point, expanded the way wandb agent expands it, gives the local run's command
    plans = plan_runs(spec)
    assert len(plans) == 18
    for plan in plans:
        combination = {"data.task": plan.task, "model.backbone": plan.backbone, "seed_everything": plan.seed, **plan.axes}
        argv = _agent_command(document, combination)
        local = plan.arguments(tmp_path / "sweep" / "runs")
        configs = lambda args: [str(Path(args[i + 1]).resolve()) for i, a in enumerate(args) if a == "--config"]  # noqa: E731
        assert configs(argv) == configs(local) == [str(REPO / "configs" / "base.yaml"), run_config]
        options = _options(argv)
        assert {k: v for k, v in options.items() if k != "wandb_mode"} == _options(local)


def test_paper_comparison_exports_as_a_36_point_grid(tmp_path, capsys):
    target = tmp_path / "paper.yaml"
    assert sweep_module.main([str(SWEEPS / "paper_comparison.yaml"), "--export-wandb", str(target), "--sweep-dir", str(tmp_path / "s")]) == 0
    assert f"wandb sweep {target}" in capsys.readouterr().out
    document = yaml.safe_load(target.read_text())
    parameters = document["parameters"]
    # the self-attention experiment files carry the closed-loop recipe beyond their task and
    # backbone, so each grid point names its file: one `config` value per (task, backbone)
    files = parameters["config"]["values"]
    expected = [f"{task}-{backbone}.yaml" for task in ("fixed_swapping", "time_varying_swapping", "flocking") for backbone in ("self_attention", "mlp", "gnn", "gnnsa")]
    assert sorted(Path(str(f)).name for f in files) == sorted(expected)
    assert parameters["seed_everything"]["values"] == [0, 1, 2]
    assert len(parameters) == 2 and len(files) * 3 == 36
    assert "--trainer.max_steps=10000" in document["command"]
    assert not (tmp_path / "s").exists()  # exporting runs nothing


def test_wandb_export_without_run_config_leaves_explicit_runs_out(tmp_path):
    spec = load_spec(tiny_spec(runs=[{"task": "flocking", "backbone": "mlp", "seed": 0}]))
    text = export_wandb_sweep(spec, tmp_path / "wandb.yaml").read_text()
    assert "# left out (1 explicit run(s)" in text and '"task": "flocking"' in text
    document = yaml.safe_load(text)
    assert document["parameters"] == {
        "data.task": {"values": ["fixed_swapping"]},
        "model.backbone": {"values": ["self_attention", "mlp"]},
        "seed_everything": {"values": [0, 1]},
    }
    assert document["command"][5:7] == ["--trainer.max_steps=4", "${args}"]


def _per_task_configs(tmp_path: Path, set_task: bool) -> dict:
    for task, steps in (("fixed_swapping", 5), ("flocking", 6)):
        content = {"trainer": {"max_steps": steps}, "model": {"lr": 0.01}}
        if set_task:
            content["data"] = {"task": task}
        (tmp_path / f"{task}.yaml").write_text(yaml.safe_dump(content))
    spec = tiny_spec(run_config=str(tmp_path / "{task}.yaml"))
    spec["grid"]["task"] = ["fixed_swapping", "flocking"]
    spec["overrides"] = {"data.batch_size": 8}
    return spec


def test_wandb_export_of_run_configs_that_differ_sweeps_the_files(tmp_path):
    spec = load_spec(_per_task_configs(tmp_path, set_task=True))
    document = yaml.safe_load(export_wandb_sweep(spec, tmp_path / "wandb.yaml").read_text())
    files = [Path(value).resolve() for value in document["parameters"]["config"]["values"]]
    assert files == [tmp_path / "fixed_swapping.yaml", tmp_path / "flocking.yaml"]
    assert "data.task" not in document["parameters"]  # the files set it
    command = document["command"]
    assert command.index("${args}") < command.index("--data.batch_size=8")  # fixed options beat any --config


def test_wandb_export_refuses_what_a_grid_cannot_express(tmp_path):
    with pytest.raises(SweepSpecError, match=r"must set data.task: fixed_swapping itself"):
        export_wandb_sweep(load_spec(_per_task_configs(tmp_path, set_task=False)), tmp_path / "wandb.yaml")
    spec = _per_task_configs(tmp_path, set_task=True)
    spec["grid"]["overrides"] = {"model.lr": [0.1, 0.2]}
    with pytest.raises(SweepSpecError, match=r"grid override\(s\) \['model.lr'\] touch options"):
        export_wandb_sweep(load_spec(spec), tmp_path / "wandb.yaml")
    with pytest.raises(SweepSpecError, match="has no grid"):
        export_wandb_sweep(load_spec({"name": "x", "runs": [{"task": "flocking", "backbone": "mlp"}]}), tmp_path / "w.yaml")
    assert not (tmp_path / "wandb.yaml").exists()


def test_exported_command_is_valid_for_lemurs_fit(tmp_path, capsys):
    """One exported grid point, parsed by the real `lemurs fit` (``--print_config``, nothing trained)."""
    spec = load_spec(SWEEPS / "ablation_attention_depth.yaml")
    document = yaml.safe_load(export_wandb_sweep(spec, tmp_path / "w.yaml", sweep_dir=tmp_path / "sweep").read_text())
    combination = {
        "data.task": "fixed_swapping",
        "model.backbone": "self_attention",
        "seed_everything": 2,
        "model.backbone_options.hidden_features": [8],
        "model.j_form": "general",
    }
    argv = _agent_command(document, combination)
    fit_arguments = argv[argv.index("fit") :]
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        code = training.cli_main([*fit_arguments, "--print_config"])
        raise SystemExit(code)
    assert exit_.value.code in (0, None)
    config = yaml.safe_load(capsys.readouterr().out)
    assert config["seed_everything"] == 2
    assert config["model"]["backbone"] == "self_attention" and config["data"]["task"] == "fixed_swapping"
    assert config["model"]["backbone_options"] == {"hidden_features": [8]}
    assert config["model"]["j_form"] == "general"
    assert config["trainer"]["max_steps"] == 3000
    assert not (tmp_path / "sweep").exists()


# --------------------------------------------------------------------------------------
# End to end: a tiny real sweep, then compare
# --------------------------------------------------------------------------------------

TINY_REAL = {
    "name": "tiny_real",
    "configs": [str(REPO / "configs" / "base.yaml")],
    "grid": {"task": ["fixed_swapping"], "backbone": ["self_attention", "mlp"], "seed": [0, 1]},
    "runs": [{"task": "fixed_swapping", "backbone": "self_attention", "seed": 0, "overrides": {"model.j_form": "bogus"}}],
    "overrides": {
        "trainer.max_steps": 3,
        "trainer.val_check_interval": 1,
        "trainer.enable_progress_bar": False,
        "checkpoint_every": 1,
        "data.trajectories": 4,
        "data.samples": 20,
        "data.batch_size": 8,
        "data.eval_windows": 8,
        "wandb_mode": "offline",
    },
}


def test_tiny_real_sweep_end_to_end(tmp_path):
    from lemurs.studies.compare import compare

    path = write_spec(tmp_path / "tiny_real.yaml", TINY_REAL)
    sweep_dir = tmp_path / "sweep"
    result = run_sweep(path, sweep_dir=sweep_dir, jobs=2, progress=False)
    index = load_index(sweep_dir)
    statuses = {e["name"]: e["status"] for e in index["runs"]}
    assert statuses == {
        "fixed_swapping-self_attention-s0": "completed",
        "fixed_swapping-self_attention-s1": "completed",
        "fixed_swapping-mlp-s0": "completed",
        "fixed_swapping-mlp-s1": "completed",
        "fixed_swapping-self_attention-s0-jformbogus": "failed",
    }, [(e["name"], e["error"]) for e in index["runs"]]
    failed = result.by_status("failed")[0]
    assert "j_form" in failed["error"] and Path(failed["log"]).is_file()
    for entry in result.by_status("completed"):
        run_dir = Path(entry["run_dir"])
        assert run_dir == sweep_dir / "runs" / entry["name"]
        for name in ("config.yaml", "metrics.csv", "summary.json", "checkpoints/last.ckpt", "checkpoints/best.ckpt"):
            assert (run_dir / name).is_file(), name
        assert list((run_dir / "wandb").glob("offline-run-*"))  # one wandb run per process
        assert entry["metrics"]["steps"] == 3
        assert entry["metrics"]["parameters"] == (2208 if entry["backbone"] == "self_attention" else 4448)
        assert 0 < entry["metrics"]["best_val_loss"] <= entry["metrics"]["untrained_val_loss"] * 1.5

    # a second invocation runs nothing
    before = [(e["name"], e["started"], e["attempts"]) for e in index["runs"]]
    again = run_sweep(path, sweep_dir=sweep_dir, jobs=2, progress=False)
    assert [(e["name"], e["started"], e["attempts"]) for e in load_index(sweep_dir)["runs"]] == before
    assert again.counts == {"completed": 4, "failed": 1}

    outputs = compare(sweep_dir)
    assert outputs["figure"].stat().st_size > 10_000
    groups = (sweep_dir / "compare" / "groups.csv").read_text().splitlines()
    assert groups[0].startswith("task,backbone,variant,runs,seeds,best_val_loss_mean,best_val_loss_std")
    assert [row.split(",")[:4] for row in groups[1:]] == [["fixed_swapping", "self_attention", "", "2"], ["fixed_swapping", "mlp", "", "2"]]
    runs_csv = (sweep_dir / "compare" / "runs.csv").read_text().splitlines()
    assert len(runs_csv) == 6 and sum(",failed," in row for row in runs_csv) == 1
    markdown = (sweep_dir / "compare" / "comparison.md").read_text()
    assert "| fixed_swapping | self_attention | 2 |" in markdown and " ± " in markdown
    assert "| fixed_swapping-self_attention-s0-jformbogus | fixed_swapping | self_attention | j_form=bogus | 0 | failed |" in markdown


# --------------------------------------------------------------------------------------
# The typed spec: errors name the key and the valid keys
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, message",
    [
        (
            {"name": "x", "runs": [{"task": "flocking", "backbone": "mlp", "sed": 1}]},
            "x.yaml: runs[0]: unknown key 'sed' (did you mean 'seed'?); valid keys: name, task, backbone, seed, overrides",
        ),
        ({"name": "x", "grid": GRID, "jobs": "2"}, "x.yaml: 'jobs' must be a positive integer, got '2'"),
        ({"name": "x", "grid": GRID, "jobs": True}, "x.yaml: 'jobs' must be a positive integer, got True"),
        ({"name": "x", "grid": GRID, "configs": [3]}, "x.yaml: 'configs' must be a list of config file paths, got [3]"),
        ({"name": "x", "grid": {**GRID, "seed": [0, 0]}}, "x.yaml: grid.seed lists 0 twice"),
        ({"name": "x", "grid": {**GRID, "seed": [-1]}}, "x.yaml: grid.seed[0]: a seed must be a non-negative integer, got int -1"),
        (
            {"name": "x", "grid": GRID, "runs": [{"task": "flocking", "backbone": "mlp", "seed": 1.5}]},
            "x.yaml: runs[0].seed: a seed must be a non-negative integer, got float 1.5",
        ),
        (
            {"name": "x", "grid": {**GRID, "robots": [4]}, "overide": {}},
            "(and 1 more problem)",
        ),
    ],
)
def test_spec_errors_name_the_key_and_what_is_valid(tmp_path, spec, message):
    path = write_spec(tmp_path / "x.yaml", spec)
    with pytest.raises(SweepSpecError) as caught:
        load_spec(path)
    assert message in str(caught.value)
    assert "\n" not in str(caught.value)


def test_the_spec_classes_list_the_documented_keys():
    from lemurs.studies.sweep import SpecFile
    from lemurs.studies.sweep.spec import ExplicitRun, GridSpec

    assert list(SpecFile.model_fields) == ["name", "description", "configs", "run_config", "grid", "runs", "overrides", "jobs"]
    assert list(GridSpec.model_fields) == ["task", "backbone", "seed", "overrides"]
    assert list(ExplicitRun.model_fields) == ["name", "task", "backbone", "seed", "overrides"]
    spec = load_spec({"name": "x", "grid": {"task": ["fixed_swapping"], "backbone": ["lemurs"]}, "runs": [{"task": "flocking", "backbone": "mlp"}]})
    assert spec.grid == {"task": ["fixed_swapping"], "backbone": ["self_attention"], "seed": [0]}  # alias resolved, seed 0
    assert spec.runs == ({"task": "flocking", "backbone": "mlp", "seed": 0, "overrides": {}},)
    unchecked = load_spec({"name": "x", "grid": {"task": ["not_registered"], "backbone": ["lemurs"]}}, check_names=False)
    assert unchecked.grid["task"] == ["not_registered"] and unchecked.grid["backbone"] == ["lemurs"]
