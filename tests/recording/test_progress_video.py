"""Progress output off and on a terminal, and a real MP4 out of ``sfm-replay --video``."""

from __future__ import annotations

import fcntl
import io
import os
import select
import struct
import termios

import imageio.v2 as imageio
import imageio_ffmpeg

from sfm_envs.recording import record, replay_main
from sfm_envs.recording.progress import LineProgress, progress

WANDER = "sfm_envs/Wander-v0"


def test_recording_off_a_terminal_prints_one_line_per_episode(root, capsys):
    record(WANDER, "test/wander/log-v0", episodes=3, max_episode_steps=120, progress=True)
    err = capsys.readouterr().err  # pytest's capture is not a terminal, like a log file
    lines = err.splitlines()
    assert "\r" not in err and "\x1b" not in err  # no bar redraws, no cursor codes
    assert [ln.split(": ", 1)[1].split(",")[0] for ln in lines] == [
        "episode 1/3 done", "episode 2/3 done", "episode 3/3 done"]
    assert lines[-1].startswith(f"{WANDER} -> test/wander/log-v0: ") and "steps 360" in lines[-1]


def test_progress_is_lines_on_a_file_and_a_bar_on_a_real_terminal():
    buf = io.StringIO()
    p = progress(2, True, "job", file=buf)
    assert isinstance(p, LineProgress)
    p.set_postfix(steps=10, refresh=False)
    p.refresh()
    p.update(1)
    p.update(1)
    p.close()
    assert buf.getvalue().count("\n") == 2 and "job: episode 2/2 done, steps 10" in buf.getvalue()
    assert progress(2, False, "job", file=buf) is None

    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 100 columns
    try:
        with os.fdopen(slave, "w") as tty:
            bar = progress(50, True, "job", file=tty)
            assert not isinstance(bar, LineProgress)
            for _ in range(50):
                bar.update(1)
            bar.close()
        out = b""
        while select.select([master], [], [], 0.5)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the slave side is closed
                break
            if not chunk:
                break
            out += chunk
    finally:
        os.close(master)
    text = out.decode(errors="replace")
    assert "\r" in text and "50/50" in text  # tqdm redraws the bar in place


def test_replay_video_mp4_is_written_and_reads_back(root, tmp_path, capsys):
    ds_id = "test/wander/mp4-v0"
    record(WANDER, ds_id, episodes=1, max_episode_steps=24, progress=False)
    mp4 = tmp_path / "out.mp4"
    assert replay_main([ds_id, "--video", str(mp4), "--no-state-restore",
                        "--no-progress"]) == 0
    assert f"video: 25 frames written to {mp4}" in capsys.readouterr().out
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert frames == 25
    with imageio.get_reader(mp4) as reader:
        first = reader.get_data(0)
    assert first.shape == (240, 320, 3) and first.std() > 0  # a rendered picture, not blank
