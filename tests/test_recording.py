"""Recordings of an episode: the Rerun file holds the entities docs/recording.md lists, one entry
per step where one is expected, read back with Rerun's own reader; recording does not change
the episode; the video has one frame per step."""

import json

import numpy as np
import pytest

from bench.presets import resolve
from bench.runner import Task, episode
from bench.store import EpisodeKey

rr = pytest.importorskip("rerun")
pytest.importorskip("datafusion")  # rerun-sdk[catalog]: its reader

# corridor / armchair under BB at the smoke preset's size: registered from the second frame and in
# Mapping Mode for most of its 20 steps, so the plan's entities are there too
CELL = ("corridor", "armchair", "bb")


def _run(method: str, observers=()):
    cfg = resolve("smoke")
    key = EpisodeKey(method=method, scene=CELL[0], object=CELL[1], motion=CELL[2], run=0,
                     config_hash=cfg.config_hash(method))
    r, policy, _ = episode(cfg, Task(key=key, seed=cfg.seed), observers=observers)
    return r, policy


def _figures(r) -> str:
    m = r.summary()
    m.pop("ms_per_step")
    return json.dumps(m, sort_keys=True, default=float)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from viz.recording import RerunRecorder
    from viz.video import VideoRecorder

    d = tmp_path_factory.mktemp("rec")
    rec, vid, gif = RerunRecorder(d / "ep.rrd", name="test"), VideoRecorder(d / "ep.mp4"), VideoRecorder(d / "ep.gif")
    r, policy = _run("paparazzo", (rec, vid, gif))
    rec.close()
    return d, r, policy, vid, gif


@pytest.fixture(scope="module")
def table(recorded):
    """The recording as Rerun's reader gives it: one row per step, a column per entity's component."""
    with rr.server.Server(host="127.0.0.1", datasets={"ep": [str(recorded[0] / "ep.rrd")]}) as server:
        client = server.client()  # the reader needs its client alive while it runs
        return client.get_dataset("ep").reader(index="step").to_pandas()


def _entries(df, entity: str) -> np.ndarray:
    """The steps at which ``entity`` has an entry (any of its columns)."""
    cols = [c for c in df.columns if c.split(":")[0] == entity]
    assert cols, f"{entity} is not in the recording; it has {sorted({c.split(':')[0] for c in df.columns})}"
    return df["step"].to_numpy()[df[cols].notna().any(axis=1).to_numpy()]


def test_recording_does_not_change_the_episode(recorded):
    _, r_recorded, _, _, _ = recorded
    r, _ = _run("paparazzo")
    assert _figures(r) == _figures(r_recorded)
    np.testing.assert_array_equal(r.curve, r_recorded.curve)
    np.testing.assert_array_equal(r.T_world_obj_est, r_recorded.T_world_obj_est)
    np.testing.assert_array_equal(r.actions, r_recorded.actions)


def test_the_recording_holds_each_entity_once_per_step_where_it_is_expected(recorded, table):
    _, r, policy, _, _ = recorded
    df = table
    steps = np.arange(r.steps)
    every_step = ("/world/camera", "/world/camera/rgb", "/world/camera/depth", "/world/camera/mask", "/world/agent",
                  "/world/trajectory/agent", "/world/object/true", "/world/trajectory/object_true", "/registration",
                  "/plots/gate/mapping", "/plots/mode")
    for entity in every_step:
        np.testing.assert_array_equal(_entries(df, entity), steps, err_msg=entity)
    tracked = steps[steps >= r.first_detection]  # the estimator exists from the first detection on
    for entity in ("/world/object/estimate", "/world/object/estimate/covariance", "/world/object/forecast",
                   "/world/trajectory/object_estimate", "/plots/gate/U"):
        np.testing.assert_array_equal(_entries(df, entity), tracked, err_msg=entity)
    np.testing.assert_array_equal(_entries(df, "/plots/coverage"), steps[r.scored])
    np.testing.assert_array_equal(_entries(df, "/plots/gate/nis"), steps[np.isfinite(r.nis)])
    assert 0 < len(_entries(df, "/world/object/estimate/P")) <= r.steps
    assert len(_entries(df, "/world/object/estimate/gaussians")) > 0  # Paparazzo reads the model
    # Mapping Mode: one set of candidates per plan made, the waypoints on every step with a path
    assert r.modes.count("mapping") > 0 and policy.plans > 0
    assert len(_entries(df, "/world/plan/candidates_eig")) == policy.plans
    assert len(_entries(df, "/world/plan/candidates_b")) == policy.plans
    assert len(_entries(df, "/world/plan/path")) == len(policy.chosen)
    assert len(_entries(df, "/world/plan/waypoints")) > 0
    # the static layers: the scene from above and the ground truth, to toggle
    for entity in ("/world/scene/map", "/world/object/true/gt"):
        assert len(_entries(df, entity)) > 0, entity


def test_the_registration_log_says_why_a_frame_was_refused(recorded, table):
    r = recorded[1]
    text = table["/registration:TextLog:text"].dropna().map(lambda v: str(v[0]) if len(v) else "").tolist()
    assert len(text) == r.steps
    assert sum(t.startswith("accepted") for t in text) == r.measured
    refused = sum(r.registration[f"refused_{k}"] for k in ("overlap", "fit", "degenerate", "turn", "other"))
    assert sum(t.startswith("refused") for t in text) == refused


def test_the_video_has_one_frame_per_step(recorded):
    import cv2
    from PIL import Image

    d, r, _, vid, gif = recorded
    assert vid.frames == gif.frames == r.steps
    cap = cv2.VideoCapture(str(d / "ep.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == r.steps
    assert Image.open(d / "ep.gif").n_frames == r.steps


def test_bad_recording_paths_are_refused_before_the_episode(tmp_path):
    from pz.config import ConfigError
    from viz.recording import RerunRecorder
    from viz.video import VideoRecorder

    with pytest.raises(ConfigError, match="must end in"):
        VideoRecorder(tmp_path / "ep.avi")
    with pytest.raises(ConfigError, match="folder"):
        RerunRecorder(tmp_path)
    with pytest.raises(ConfigError, match="file"):
        RerunRecorder(None)


def test_spawning_a_viewer_without_a_display_is_refused(monkeypatch):
    from pz.config import ConfigError
    from viz.recording import RerunRecorder

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="no display"):
        RerunRecorder(None, spawn=True)


def test_panels_shown_tells_the_viewer_from_a_loading_or_blank_page():
    from viz.screenshot import panels_shown

    blank = np.full((400, 640, 3), 250, np.uint8)
    loading = blank.copy()
    loading[180:220, 280:360] = 10  # a logo in the middle
    rng = np.random.default_rng(0)
    viewer = (rng.random((400, 640, 3)) * 255).astype(np.uint8)
    assert not panels_shown(blank) and not panels_shown(loading) and panels_shown(viewer)


def test_the_web_viewer_draws_the_recording_in_headless_chromium(recorded, tmp_path):
    """Seen as a person sees it: Rerun's own web viewer, served offline, in headless Chromium."""
    pytest.importorskip("playwright")
    import cv2

    from viz.screenshot import chromium, panels_shown, screenshot

    if chromium() is None:
        pytest.skip("no Chromium here (apt install chromium)")
    import psutil

    out = screenshot(recorded[0] / "ep.rrd", tmp_path / "viewer.png", size=(1280, 800), settle_s=30)
    img = cv2.imread(str(out))
    assert img.shape[:2] == (800, 1280) and panels_shown(img)
    # the web viewer's server is gone, the binary the rerun wrapper started included
    rrd = str(recorded[0] / "ep.rrd")
    left = []
    for proc in psutil.process_iter(["cmdline"]):
        if rrd in (proc.info["cmdline"] or []):
            left.append(proc.pid)
    assert not left


def test_a_recording_never_overwrites_the_results_store_or_an_existing_file_unless_forced(tmp_path, capsys):
    """``--rerun`` onto results.sqlite (or any name that is not .rrd) is refused before the episode
    and the store stays byte-identical; an existing recording is kept unless ``--force``."""
    from bench import episode, tables

    out = tmp_path / "out"
    one = ["--preset", "smoke", "--only", "method=to,scene=studio,object=jug,motion=bb", "--workers", "1", "--quiet"]
    assert tables.main([*one, "--out", str(out)]) == 0
    store = out / "results.sqlite"
    before = store.read_bytes()
    ep = ["studio", "jug", "bb", "to", "--preset", "smoke", "--quiet"]
    assert episode.main([*ep, "--rerun", str(store)]) == 2
    assert "must end in .rrd" in capsys.readouterr().err and store.read_bytes() == before
    kept = tmp_path / "kept.rrd"
    kept.write_bytes(b"an earlier recording")
    assert episode.main([*ep, "--rerun", str(kept)]) == 2
    assert "exists; give --force" in capsys.readouterr().err and kept.read_bytes() == b"an earlier recording"
    assert episode.main([*ep, "--video", str(tmp_path / "no" / "such" / "x.avi")]) == 2
    assert not (tmp_path / "no").exists()
    assert tables.main([*one, "--out", str(out), "--reconstruction", "studio,jug,bb", "--rerun",
                        str(out / "results.sqlite")]) == 2
    assert store.read_bytes() == before


def test_sigterm_during_a_recording_keeps_a_whole_video_of_the_steps_so_far_and_says_so(tmp_path, capsys):
    """A SIGTERM (``pz.cli.Terminated``) at step 3 unwinds the episode; the GIF, held in memory
    until the end, is written with the 4 frames recorded, and stderr names it."""
    from PIL import Image

    from pz.cli import Terminated
    from viz.video import VideoRecorder

    class StopAt:
        def start(self, world, policy):
            pass

        def step(self, view):
            if view.k == 3:
                raise Terminated()

        def end(self, result):
            pass

    gif = VideoRecorder(tmp_path / "ep.gif")
    with pytest.raises(Terminated):
        _run("to", (gif, StopAt()))
    assert Image.open(tmp_path / "ep.gif").n_frames == 4
    assert f"kept the video of the 4 steps recorded: {tmp_path / 'ep.gif'}" in capsys.readouterr().err


def test_an_episode_whose_mesh_is_bad_makes_no_recording_file(tmp_path, capsys):
    from bench import episode

    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[objects.thing]\npath = "{tmp_path / "missing.obj"}"\n')
    rrd = tmp_path / "ep.rrd"
    assert episode.main(["studio", "thing", "bb", "to", "--preset", "smoke", "--config", str(cfg), "--quiet",
                         "--rerun", str(rrd)]) == 2
    assert "missing.obj" in capsys.readouterr().err and not rrd.exists()
