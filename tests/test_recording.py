"""MP4 recording: ffmpeg fed raw frames writes a video with the frames asked for, atomically
(a failure leaves nothing under the final name), a missing ffmpeg is a message, and the
studio records playback at 30 frames per second of playback time."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import in_ci
from studio_helpers import dismiss_messages, rest_motion, studio, tiny_prior, tiny_run  # noqa: F401
from test_viewer import assert_shows_character, offscreen_gl  # noqa: F401


def require_ffmpeg() -> None:
    if shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None:
        if in_ci():
            pytest.fail("ffmpeg/ffprobe missing under CI (.ci/run installs them)", pytrace=False)
        pytest.skip("needs ffmpeg and ffprobe on PATH")


def probe(path) -> dict:
    """Frames counted by decoding, and the size, of a video's first stream (ffprobe)."""
    out = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                          "stream=nb_read_frames,width,height,codec_name,pix_fmt", "-of", "json", str(path)],
                         capture_output=True, text=True, check=True).stdout
    s = json.loads(out)["streams"][0]
    return {"frames": int(s["nb_read_frames"]), "size": (int(s["width"]), int(s["height"])),
            "codec": s["codec_name"], "pix_fmt": s["pix_fmt"]}


def frames(n: int, w: int = 65, h: int = 48) -> list[np.ndarray]:
    out = []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[:, : (i * 7) % w] = (200, 40, 40)  # a bar that grows: consecutive frames differ
        out.append(img)
    return out


def test_writer_makes_an_mp4_of_the_frames_it_was_given(tmp_path):
    require_ffmpeg()
    from viewers.video import VideoWriter

    out = tmp_path / "clip.mp4"
    with VideoWriter(out, fps=30) as v:
        for f in frames(17):
            v.write(f)
        assert not out.exists(), "the final name appears only when the video is complete"
        assert v.tmp_path.exists() and v.tmp_path.parent == tmp_path
    info = probe(out)
    assert info["frames"] == 17 and info["size"] == (64, 48)  # odd width cropped to even for yuv420p
    assert info["pix_fmt"] == "yuv420p"
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"], "the temporary file was left behind"


def test_a_failure_leaves_no_file_under_the_final_name(tmp_path):
    require_ffmpeg()
    from core.errors import SMPError
    from viewers.video import VideoWriter

    out = tmp_path / "take.mp4"
    out.write_bytes(b"an older take")  # what was there stays until a new video is complete
    v = VideoWriter(out, fps=30)
    for f in frames(5):
        v.write(f)
    v._proc.kill()  # ffmpeg dies mid-recording (as on a full disk or a crash)
    v._proc.wait()
    with pytest.raises(SMPError, match="take.mp4"):
        for f in frames(40):
            v.write(f)
        v.finish()
    assert out.read_bytes() == b"an older take"
    assert [p.name for p in tmp_path.iterdir()] == ["take.mp4"]

    v = VideoWriter(tmp_path / "empty.mp4")
    with pytest.raises(SMPError, match="no frames were recorded"):
        v.finish()
    v = VideoWriter(tmp_path / "wrong.mp4")
    with pytest.raises(SMPError, match="uint8"):
        v.write(np.zeros((4, 4, 3), np.float32))
    v.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.mp4"]
    with pytest.raises(SMPError, match=r"\.mp4"):
        VideoWriter(tmp_path / "movie.avi")
    with pytest.raises(SMPError, match="is not a folder"):
        VideoWriter(tmp_path / "no" / "such" / "folder.mp4")


def test_no_ffmpeg_is_a_message_naming_what_to_install(tmp_path, monkeypatch):
    from core.errors import SMPError
    from viewers.video import find_ffmpeg

    monkeypatch.setenv("PATH", str(tmp_path))  # a machine without ffmpeg on PATH ...
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # ... and without imageio-ffmpeg
    monkeypatch.delenv("SMP_FFMPEG", raising=False)
    with pytest.raises(SMPError, match="needs ffmpeg, which was not found.*apt install ffmpeg"):
        find_ffmpeg()
    monkeypatch.setenv("SMP_FFMPEG", str(tmp_path / "ffmpeg"))
    with pytest.raises(SMPError, match="SMP_FFMPEG=.* is not an executable file"):
        find_ffmpeg()


def test_a_slow_renderer_never_holds_up_the_caller(tmp_path):
    """Frames are drawn on the recording's thread: advance() only queues a snapshot, and while the
    renderer is behind, newly due frames repeat the last moment queued; the video keeps every frame."""
    import threading
    import time

    from app.recording import MAX_PENDING, Recording

    require_ffmpeg()
    images = frames(40)
    drawn_on = []

    def slow_grab(snapshot):
        drawn_on.append(threading.get_ident())
        time.sleep(0.05)  # a full-size software-GL frame on a busy machine
        return images[snapshot]

    clock = iter(range(len(images)))
    rec = Recording(tmp_path / "slow.mp4", slow_grab, fps=30.0, snapshot=lambda: next(clock))
    caller = threading.get_ident()
    t0 = time.perf_counter()
    for _ in range(30):
        assert rec.advance(1.0 / 30.0) == 1
    queued_in = time.perf_counter() - t0
    assert queued_in < 0.5, f"30 due frames took {queued_in:.2f} s to queue: the caller waited for drawing"
    assert rec.frames == 31
    out = rec.finish()
    assert probe(out)["frames"] == 31
    assert drawn_on[0] == caller and caller not in drawn_on[1:], "only frame 0 is drawn on the caller's thread"
    assert len(drawn_on) - 1 <= MAX_PENDING + 30 // 2, "a renderer behind holds moments instead of queueing all"


def test_a_renderer_error_ends_the_recording_with_a_message(tmp_path):
    from app.recording import Recording
    from core.errors import SMPError

    require_ffmpeg()
    calls = [0]

    def grab(_snapshot):
        calls[0] += 1
        if calls[0] > 2:
            raise TimeoutError("no frame within 30 s")
        return frames(1)[0]

    rec = Recording(tmp_path / "broken.mp4", grab, fps=30.0)
    rec.advance(1.0 / 30.0)
    rec.advance(1.0 / 30.0)
    with pytest.raises(SMPError, match="no frame within"):
        for _ in range(200):
            rec.advance(1.0 / 30.0)
            time.sleep(0.01)
    assert not (tmp_path / "broken.mp4").exists() and not list(tmp_path.glob(".broken.*"))


@pytest.mark.gl
def test_studio_records_playback_to_mp4(qtbot, studio, tmp_path, monkeypatch):
    require_ffmpeg()
    w = studio
    with qtbot.waitExposed(w):
        w.show()
    file_menu = w.menuBar().actions()[0].menu()
    assert "Record MP4…" in [a.text() for a in file_menu.actions()]
    assert w.rec.record_action.shortcut().toString() == "Ctrl+R"

    import threading

    from viewers.mujoco_view import MujocoView

    drawn_on = set()
    render_rgb = MujocoView.render_rgb

    def noted(self, request, size=None):
        drawn_on.add(threading.get_ident())
        return render_rgb(self, request, size)

    monkeypatch.setattr(MujocoView, "render_rgb", noted)
    w.play_motion(rest_motion(frames=61, step=0.02, name="slide"))
    out = tmp_path / "playback.mp4"
    w0, h0 = w.view.grab_rgb().shape[1::-1]
    assert w.rec.start(out)
    drawn_on.clear()  # frame 0 is drawn as recording starts, on the GUI thread
    assert w.rec.record_action.text() == "Stop recording"
    qtbot.waitUntil(lambda: w.rec.recording.frames >= 20, timeout=15000)
    assert drawn_on and threading.get_ident() not in drawn_on, "recorded frames were drawn on the GUI thread"
    w.toggle_play()  # paused playback adds no frames
    n = w.rec.recording.frames
    qtbot.wait(300)
    assert w.rec.recording.frames == n
    w.step(1)  # one clip frame (1/30 s) is one video frame
    assert w.rec.recording.frames == n + 1
    w.resize(900, 650)  # a resized window does not change the video's size
    w.step(1)
    assert w.rec.recording.frames == n + 2
    assert w.rec.stop() == out
    assert w.rec.record_action.text() == "Record MP4…"
    info = probe(out)
    assert info["frames"] == n + 2
    assert info["size"] == (w0 - w0 % 2, h0 - h0 % 2)

    # Without ffmpeg: a message naming it, no traceback, playback goes on.
    monkeypatch.setenv("SMP_FFMPEG", str(tmp_path / "missing-ffmpeg"))
    assert not w.rec.start(tmp_path / "second.mp4")
    assert "SMP_FFMPEG" in w.last_error and w.rec.recording is None
    assert not (tmp_path / "second.mp4").exists()
    dismiss_messages(w)


def test_a_policy_renders_headless_to_mp4(offscreen_gl, tmp_path):
    """The studio's recording without a window: a checkpoint played offscreen, markers and all."""
    require_ffmpeg()
    import imageio_ffmpeg

    from app.policy_video import render_policy

    run = tiny_run(tmp_path, tiny_prior(tmp_path), name="headless", iterations=1)
    out = render_policy(run / "checkpoints" / "iter_000001.safetensors", tmp_path / "policy.mp4",
                        seconds=1.0, width=160, height=120)
    info = probe(out)
    assert info["frames"] == 30 and info["size"] == (160, 120)
    reader = imageio_ffmpeg.read_frames(str(out))
    next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(120, 160, 3) for f in reader]
    assert_shows_character(frames[0])
    green = [((f[..., 1].astype(int) - f[..., 0] > 80) & (f[..., 1].astype(int) - f[..., 2] > 80)).sum() for f in frames]
    assert max(green) > 10, "the target-speed arrow (green) is not drawn"
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.5, "the policy did not move"


def test_a_first_frame_that_cannot_be_drawn_leaves_no_partial_file(tmp_path):
    """Frame 0 is drawn as the recording starts; when that fails (the render thread timed out, the
    viewer cannot draw) the error is an SMPError the window shows, and no hidden .part file stays."""
    from app.recording import Recording
    from core.errors import SMPError

    require_ffmpeg()

    def grab(_snapshot):
        raise TimeoutError("no frame within 30 s")

    with pytest.raises(SMPError, match="no frame within"):
        Recording(tmp_path / "never.mp4", grab, fps=30.0)
    assert list(tmp_path.iterdir()) == []
