"""``ttdrake simulate`` through its real entry point: a short closed-loop run writes the episode
log, the agent, the curve, the summary and a Meshcat recording that shows what happened; the
recording plays in headless Chromium (Debian's package) without console errors."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "systems"))
from meshcat_html import animation, object_paths  # noqa: E402  (a test helper, not a package)

from ttdrake.cli import main  # noqa: E402

EPISODES = 3
RECORDED = (1, 3)  # 1-based, as on the command line
ARM_LINKS = [f"/drake/visualizer/kr6r900sixx/link_{k}" for k in range(1, 7)]
RACKET = "/drake/visualizer/racket/racket"
BALL = "/ttdrake/ball"
#: a legend line of the recording: its start (s), outcome and ball number
LEGEND = re.compile(
    r'<li data-start="([0-9.]+)" data-end="[0-9.]+" data-outcome="([a-z ]+)">[^<]*?ball (\d+):'
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("simulate") / "run"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "ttdrake.cli",
            "simulate",
            "--episodes",
            str(EPISODES),
            "--record",
            "strokes.html",
            "--record-episodes",
            *map(str, RECORDED),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert f"ball    {EPISODES}/{EPISODES}" in res.stdout, res.stdout
    assert "mean goal error" in res.stdout
    return out


def _episodes(run_dir: Path) -> list[dict]:
    lines = (run_dir / "episodes.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines]


def test_the_run_writes_log_agent_curve_summary_and_recording(run_dir):
    for name in ("episodes.jsonl", "agent.pt", "learning_curve.png", "summary.json"):
        assert (run_dir / name).is_file(), name
    assert (run_dir / "strokes.html").stat().st_size > 100_000
    from ttdrake.learning.aprg import AprgAgent

    episodes = _episodes(run_dir)
    agent = AprgAgent.load(run_dir / "agent.pt")
    assert agent.episodes_seen == sum(e["learned"] for e in episodes)
    assert agent.config.critic_prior  # the closed-loop benchmark's agent


def test_the_log_has_one_line_per_ball_with_the_summary_numbers(run_dir):
    episodes = _episodes(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert [e["index"] for e in episodes] == list(range(EPISODES))
    assert all(e["sim_s"] > 0.5 and np.isfinite(e["goal_error"]) for e in episodes)
    errors = [1e3 * e["goal_error"] for e in episodes]
    assert summary["episodes"] == EPISODES
    np.testing.assert_allclose(summary["goal_error_mm"], errors, rtol=1e-12)
    assert summary["last50_error_mm"] == pytest.approx(np.mean(errors), rel=1e-12)
    assert summary["return_rate"] == pytest.approx(np.mean([e["returned"] for e in episodes]))
    assert summary["last50_accepted_fraction"] == pytest.approx(
        np.mean([e["accepted"] for e in episodes])
    )
    assert summary["miss_fraction"] == pytest.approx(np.mean([not e["hit"] for e in episodes]))
    assert summary["setup"]["recorded_episodes"] == list(RECORDED)
    assert summary["setup"]["world"] == "paper"


def test_the_recording_is_self_contained_and_shows_the_recorded_balls(run_dir):
    page = (run_dir / "strokes.html").read_text()
    external = re.findall(r"""<[a-z]+[^>]*\s(?:src|href)\s*=\s*["']?(?:https?:)?//""", page, re.I)
    assert external == [] and "@import url(http" not in page
    tracks = animation(page)
    for path in [*ARM_LINKS, RACKET, BALL]:
        assert path in tracks and len(tracks[path]["position"]) > 100, path
    # the arm swung: the racket body moved by about a decimetre and turned during the recording
    p_racket = np.array([v for _, v in tracks[RACKET]["position"]])
    assert np.ptp(p_racket, axis=0).max() > 0.08
    q_racket = np.array([v for _, v in tracks[RACKET]["quaternion"]])
    assert np.abs(q_racket @ q_racket[0]).min() < 0.995  # a turn of more than 11 degrees
    # one label per recorded ball, none for the other
    labels = [p for p in object_paths(page) if p.startswith("/ttdrake/episodes/")]
    assert sorted(int(p.split("ball ")[1].split(":")[0]) for p in labels) == list(RECORDED)


def test_each_recorded_ball_shows_what_happened(run_dir):
    """The recorded ball flies where the simulation's true ball flew (a miss passes the racket,
    a return reaches its landing point), and its label says what the log says."""
    page = (run_dir / "strokes.html").read_text()
    tracks = animation(page)
    ball = np.array([(t, *v) for t, v in tracks[BALL]["position"]])
    legend = {int(k): (float(t0), outcome) for t0, outcome, k in LEGEND.findall(page)}
    assert sorted(legend) == list(RECORDED)
    labels = {
        int(p.split("ball ")[1].split(":")[0]): p
        for p in object_paths(page)
        if p.startswith("/ttdrake/episodes/")
    }
    episodes = _episodes(run_dir)
    for k in RECORDED:
        e, label = episodes[k - 1], labels[k]
        t0, outcome = legend[k]
        assert outcome == (
            "returned" if e["returned"] else "missed" if not e["hit"] else "not returned"
        )
        assert ("returned," in label) == e["returned"]
        assert ("missed" in label) == (not e["hit"])
        if not e["accepted"] and e["reason"]:
            assert "rejected (" in label
        span = (ball[:, 0] >= t0) & (ball[:, 0] <= t0 + e["sim_s"])
        path = ball[span, 1:]
        path = path[path[:, 2] > -1.0]  # not parked under the floor (between balls)
        if e["returned"]:  # the recorded ball passes through the true landing point
            landing = np.array([*e["landing"], 0.02])
            assert np.linalg.norm(path - landing, axis=1).min() < 0.12
        if e["hit"]:  # it came back from the hitting plane
            assert path[:, 0].min() < -0.1 and path[-1, 0] > path[:, 0].min() + 0.5


def test_a_scenario_file_and_overrides_configure_the_run_or_fail_naming_the_field(tmp_path, capsys):
    """The scenario goes through the typed loader: a typo in the file names the file and the
    dotted field; a bad --set value names the field; a good file's values reach the resolved
    scenario (shorthand options after the file, --set last)."""
    from ttdrake.cli import build_parser
    from ttdrake.cli.simulate import load_run_scenario

    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  planner:\n    wind_upp: false\n")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "controller.planner.wind_upp" in err, err
    assert main(["simulate", "--set", "learning.episodes=0", "--out", str(tmp_path / "o")]) == 2
    assert "learning.episodes" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text("world:\n  bounce: realistic\nlearning:\n  episodes: 7\n")
    args = build_parser().parse_args(
        ["simulate", str(good), "--seed", "4", "--set", "controller.planner.wind_up=false"]
    )
    scenario = load_run_scenario(args)
    assert scenario.world.bounce == "realistic" and scenario.learning.episodes == 7
    assert scenario.learning.seed == 4 and scenario.learning.agent.seed == 4
    assert scenario.plant.sim.seed == 4 and scenario.controller.seed == 4
    assert scenario.controller.model == "realistic"  # the controller models the world it is in
    assert scenario.controller.planner.wind_up is False
    assert scenario.learning.agent.critic_prior  # the embedded defaults' agent


def test_record_episodes_outside_the_run_are_refused(capsys):
    assert main(["simulate", "--episodes", "3", "--record-episodes", "4"]) == 2
    assert "balls 1..3" in capsys.readouterr().err


# ------------------------------------------------------------------------ headless Chromium
def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is missing under CI=true (.ci/run installs it)")
        pytest.skip("chromium not installed (apt-get install chromium)")
    return exe


#: Injected at the top of a copy of the page: console errors and uncaught errors go into an
#: attribute of <html>, with what the browser's scene shows, for --dump-dom to read.
PROBE = """<script>
window.__errors = [];
window.addEventListener("error", function (e) { __errors.push("error: " + e.message); });
window.addEventListener("unhandledrejection", function (e) {
  __errors.push("rejection: " + e.reason);
});
(function () {
  var original = console.error;
  console.error = function () {
    __errors.push("console.error: " + Array.prototype.join.call(arguments, " "));
    original.apply(console, arguments);
  };
})();
setTimeout(function () {
  var a = window.viewer && viewer.animator;
  var ball = viewer.scene_tree.find(["ttdrake", "ball"]).object.position;
  document.documentElement.setAttribute("data-probe", JSON.stringify({
    errors: __errors,
    actions: a ? a.actions.length : 0,
    time: a && a.actions.length ? a.actions[0].time : null,
    ball: [ball.x, ball.y, ball.z]
  }));
}, 4000);
</script>"""


def _chromium_args(exe: str, profile: Path) -> list[str]:
    return [
        exe,
        "--headless",
        "--no-sandbox",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        f"--user-data-dir={profile}",
        "--window-size=900,650",
        "--virtual-time-budget=8000",
    ]


def test_the_recording_plays_in_headless_chromium(run_dir, tmp_path):
    exe = _chromium()
    page = (run_dir / "strokes.html").read_text()
    tracks = animation(page)
    episodes = _episodes(run_dir)
    # two moments of the first recorded ball: the serve in flight, and just after the hit
    t_hit = episodes[0]["t_hit_planned"] - episodes[0]["t_launch"]
    times = (0.25, t_hit + 0.15)
    probe_page = tmp_path / "probe.html"
    probe_page.write_text(page.replace("<head>", "<head>" + PROBE, 1))
    shots = []
    for k, t in enumerate(times):
        res = subprocess.run(
            [
                *_chromium_args(exe, tmp_path / f"profile{k}"),
                "--dump-dom",
                f"{probe_page.as_uri()}#t={t}",
            ],
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert res.returncode == 0, res.stderr[-2000:]
        marker = 'data-probe="'
        assert marker in res.stdout, "the page never reported (did its scripts run?)"
        raw = res.stdout.split(marker, 1)[1].split('"', 1)[0]
        probe = json.loads(raw.replace("&quot;", '"').replace("&amp;", "&"))
        assert probe["errors"] == [], probe["errors"]
        assert probe["actions"] > 0  # the animation loaded
        assert probe["time"] == pytest.approx(t, abs=1e-6)  # paused at t by the URL
        # the browser's ball is where the recording puts it at t
        keys = tracks[BALL]["position"]
        _, expected = min(keys, key=lambda kv: abs(kv[0] - t))
        assert np.linalg.norm(np.array(probe["ball"]) - expected) < 0.15
        png = tmp_path / f"shot{k}.png"
        res = subprocess.run(
            [
                *_chromium_args(exe, tmp_path / f"shot_profile{k}"),
                f"--screenshot={png}",
                f"{(run_dir / 'strokes.html').as_uri()}#t={t}",
            ],
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert res.returncode == 0 and png.is_file(), res.stderr[-2000:]
        import matplotlib.image

        shots.append(matplotlib.image.imread(png)[..., :3])
    for img in shots:  # WebGL drew a scene above the legend, not a blank page
        scene = (img[30:350] * 255).astype(np.uint8).reshape(-1, 3)
        assert len(np.unique(scene, axis=0)) > 200
    changed = np.abs(shots[0] - shots[1]).max(axis=2) > 0.05
    assert changed.mean() > 0.002, changed.mean()  # the arm and the ball moved
