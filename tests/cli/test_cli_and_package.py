import subprocess
import sys
import textwrap
from dataclasses import fields

import pytest

import ttdrake.hardware
import ttdrake.models
import ttdrake.systems
from ttdrake.cli import main
from ttdrake.learning.aprg import AprgConfig


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in ("demo", "learn", "simulate", "replay", "calibrate", "rsi-emulator"):
        assert name in out


def test_demo_prints_a_stroke_outcome():
    # The real entry point as a user runs it (quick start's main job).
    res = subprocess.run(
        [sys.executable, "-m", "ttdrake.cli", "demo"], capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr
    assert "landing point" in res.stdout and "reward" in res.stdout


def test_mapped_packages_import_from_their_folders():
    assert ttdrake.systems.__file__.replace("\\", "/").endswith("systems/__init__.py")
    assert ttdrake.hardware.__file__.replace("\\", "/").endswith("hardware/__init__.py")
    assert ttdrake.models.MODELS_DIR.is_dir()


def test_the_library_and_the_command_line_import_no_drake_systems_or_drivers():
    """Only the CLI's subcommand functions import ttdrake.systems and ttdrake.hardware, lazily:
    importing every library package and building the parser pulls in neither."""
    code = (
        "import sys, ttdrake.physics, ttdrake.learning, ttdrake.estimation, "
        "ttdrake.kinematics, ttdrake.scenarios, ttdrake.cli, ttdrake.config.scenario, "
        "ttdrake.config.run_args; "
        "ttdrake.cli.build_parser(); "
        "print(sorted(m for m in sys.modules "
        "if m.startswith(('ttdrake.systems', 'ttdrake.hardware'))))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]", res.stdout


def test_the_main_commands_run_without_the_baselines_extra(tmp_path):
    """optuna and stable-baselines3 are the [baselines] extra: with them unimportable, ``ttdrake
    simulate`` (the closed loop with the tuned agent) and ``ttdrake learn`` still run, and the
    tuning module says which extra it needs."""
    sim, learn = tmp_path / "s", tmp_path / "l"
    code = textwrap.dedent(
        f"""
        import sys
        sys.modules["optuna"] = None  # import optuna now raises ImportError
        sys.modules["stable_baselines3"] = None
        from ttdrake.cli import main
        assert main(["simulate", "--episodes", "1", "--no-record", "--out", r"{sim}"]) == 0
        assert main(["learn", "--episodes", "3", "--record", "0", "--out", r"{learn}"]) == 0
        try:
            import ttdrake.learning.tuning
        except ImportError as exc:
            print("REFUSED", exc)
        """
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "REFUSED ttdrake.learning.tuning needs optuna, part of the baselines extra" in res.stdout
    assert (sim / "summary.json").is_file() and (learn / "agent.pt").is_file()


def test_learn_entry_point_writes_agent_plot_and_recording(tmp_path):
    # The quick start's main job, shortened through the same options a user has.
    out = tmp_path / "run"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "ttdrake.cli",
            "learn",
            "--episodes",
            "12",
            "--record",
            "1",
            "--set",
            "warmup=5",
            "--set",
            "critic_steps=5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    assert "mean goal error" in res.stdout
    files = ("agent.pt", "history.json", "learning_curve.png", "strokes.html")
    for name in (*files, "episodes.jsonl", "checkpoint.pt"):
        assert (out / name).is_file(), name
    # the run's resolved configuration, with the --set values, loads back
    from ttdrake.config.scenario import load_scenario

    resolved = load_scenario(out / "config.yaml")
    assert resolved.learning.agent.critic_steps == 5 and resolved.learning.agent.warmup == 5
    assert resolved.learning.episodes == 12 and resolved.learning.agent.critic_prior
    html = (out / "strokes.html").read_text()
    assert "meshcat" in html.lower() and len(html) > 100_000
    from ttdrake.learning.aprg import AprgAgent

    assert AprgAgent.load(out / "agent.pt").episodes_seen == 12


def test_learn_rejects_unknown_config_keys(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "ttdrake.cli",
            "learn",
            "--episodes",
            "1",
            "--set",
            "hiden=3",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2, res.stderr
    # one line naming the source and the field, no traceback
    assert res.stderr.strip().splitlines() == [
        "ttdrake learn: --set: learning.agent.hiden: unknown field of AprgConfig; did you mean "
        "'hidden'? known: " + ", ".join(sorted(f.name for f in fields(AprgConfig)))
    ]


def test_learn_runs_the_full_model_prior_in_the_mismatched_world(tmp_path):
    """The full-model prior and the mismatched world from the command line (``--set``): the
    agent file carries the critic and its fitted constants, the resolved config the world."""
    out = tmp_path / "model"
    sets = ["critic_model=paper", "warmup=0", "critic_steps=5", "model_fit_every=2"]
    sets.append("world.mismatch=mismatched")
    argv = ["learn", "--bounce", "paper", "--episodes", "4", "--record", "0", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0
    from ttdrake.config.scenario import load_scenario
    from ttdrake.learning.aprg import AprgAgent

    assert load_scenario(out / "config.yaml").world.mismatch == "mismatched"
    agent = AprgAgent.load(out / "agent.pt")
    assert agent.config.critic_model == "paper" and agent.episodes_seen == 4
    assert agent.model is not None and not (agent.model.theta == agent.model.theta0).all()


def test_simulate_refuses_a_mismatched_world(tmp_path, capsys):
    argv = ["simulate", "--episodes", "1", "--no-record", "--out", str(tmp_path)]
    assert main([*argv, "--set", "world.mismatch=mismatched"]) == 2
    assert "world.mismatch" in capsys.readouterr().err
