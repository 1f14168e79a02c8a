"""``cpe watch``: the frame it draws (golden facts), and the command against a live service."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from cpe_service.client import Coverage, Event, Gap, Liveliness, Pose, Status, Track
from cpe_service.client.watch import WatchView, clock_face, frame_for_terminal

from .stream_support import REPO, free_port, running, service_args


def _pose(omega: float, **kw) -> Pose:
    base = dict(
        probe_id="p1", t_s=1.0, stamp_ns=0, seq=1, omega_deg=omega, alpha_deg=-2.5, omega_std_deg=0.21,
        alpha_std_deg=1.4, clock="4:00", axial_mm=253.0, arc_mm=530.9, encoder_ticks=5060, quality="ok", flags=(),
        on_pipe=True, scanning=True, track=2,
    )
    base.update(kw)
    return Pose(**base)


def _marker(face: list[str]) -> tuple[int, int]:
    for y, row in enumerate(face):
        if "@" in row:
            return y, row.index("@")
    raise AssertionError("no probe marker on the clock face")


def test_clock_face_puts_the_probe_where_the_clock_says():
    cy, cx = 5, 11  # centre of a radius-5 face
    assert _marker(clock_face(0.0)) == (0, cx)  # 12:00 at the top
    assert _marker(clock_face(90.0)) == (cy, 21)  # 3:00 to the right looking downstream
    assert _marker(clock_face(180.0)) == (10, cx)
    assert _marker(clock_face(270.0)) == (cy, 1)
    assert _marker(clock_face(90.0, upstream=True)) == (cy, 1)  # mirrored looking upstream
    y, x = _marker(clock_face(120.0))  # 4:00: right and below the centre
    assert x > cx and y > cy
    assert "@" not in "".join(clock_face(None)) and "@" not in "".join(clock_face(math.nan))
    assert all(len(r) == 23 for r in clock_face(45.0))


def test_frame_shows_pose_coverage_gaps_warnings_rate_and_device():
    t = [100.0]
    view = WatchView(None, clock=lambda: t[0])
    for i in range(21):  # 20 poses over 0.2 s: 100 Hz
        t[0] = 100.0 + 0.01 * i
        view.on_pose(_pose(120.0, seq=i))
    view.on_alive(Liveliness("p1", True))
    view.on_coverage(
        Coverage(
            "p1", 0.432, None, 5.0,
            (Track(0, 0, 500, 100, 140), Track(1, 0, 500, 130, 170)),
            (Gap(0, 500, 170, 200, "5:40", "6:40", 1.5e4),),
            ("drift 9.5 deg/m on track 1",),
        )
    )
    view.on_status(Status("p1", "0.1.0", 0, 3.0, "ok", {"state": "connected", "url": "sim:axial-tracks"}, {}, {}))
    view.on_event(Event("p1", 1.0, "sensor_fault", {"sensor": "s1", "reason": "stuck"}))
    view.on_pose(_pose(10.0, probe_id="other"))  # another probe: noted, not shown
    text = view.render(now_utc=0.0)
    assert "probe p1   alive   00:00:00 UTC" in text
    assert "omega  120.00 deg +- 0.21   clock 4:00" in text
    assert "alpha   -2.50 deg +- 1.40" in text
    assert "axial    253.0 mm   arc 530.9 mm   ticks 5060" in text
    assert "quality ok   track 2   on pipe" in text
    assert "coverage  43.2 %   tracks 2   gaps 1" in text
    assert "gap 5:40-6:40  axial 0-500 mm" in text
    assert "! drift 9.5 deg/m on track 1" in text and "! sensor_fault stuck" in text
    assert "rate  100.0 Hz   device connected sim:axial-tracks" in text
    assert "other probes: other" in text
    assert "\x1b" not in text
    coloured = view.render(colour=True)
    assert "\x1b[32mok\x1b[0m" in coloured


def test_stale_and_gone_are_visible():
    t = [0.0]
    view = WatchView("p1", clock=lambda: t[0])
    assert "waiting for the daemon" in view.render() and "no pose yet" in view.render()
    view.on_pose(_pose(0.0, quality="lost", flags=("lifted",), on_pipe=False, omega_std_deg=math.nan))
    view.on_alive(Liveliness("p1", False))
    t[0] = 5.0
    text = view.render()
    assert "GONE" in text and "(last pose 5 s ago)" in text and "rate    0.0 Hz" in text
    assert "quality lost (lifted)" in text and "LIFTED" in text and "+- --" in text


def test_terminal_frames_redraw_in_place():
    out = frame_for_terminal("a\nbb\n", first=True)
    assert out == "\x1b[H\x1b[2Ja\x1b[K\nbb\x1b[K\n\x1b[J"
    assert frame_for_terminal("a\n").startswith("\x1b[Ha\x1b[K")


def test_cpe_watch_once_and_count_against_a_live_service():
    port = free_port()
    with running(service_args(port, "watch-1", 50.0)) as proc:
        assert proc.stdout.readline().strip() == "ready"
        cmd = [sys.executable, "-m", "cpe_service", "watch", "--connect", f"tcp/127.0.0.1:{port}"]
        once = subprocess.run(cmd + ["--once"], cwd=REPO, capture_output=True, text=True, timeout=30)
        assert once.returncode == 0, once.stderr
        assert "probe watch-1   alive" in once.stdout and "omega" in once.stdout and "@" in once.stdout
        assert "coverage" in once.stdout and "\x1b" not in once.stdout
        two = subprocess.run(
            cmd + ["watch-1", "--count", "2", "--interval", "0.3"], cwd=REPO, capture_output=True, text=True, timeout=30
        )
        assert two.returncode == 0, two.stderr
        assert two.stdout.count("CPE watch  probe watch-1") == 2
        assert "rate " in two.stdout and "device connected synthetic" in two.stdout
        check = subprocess.run(cmd + ["--check"], cwd=REPO, capture_output=True, text=True, timeout=30)
        assert check.returncode == 0 and check.stdout.startswith("watch-1: alive, device connected, omega")
        other = subprocess.run(cmd + ["other", "--check", "--timeout", "0.5"], cwd=REPO, capture_output=True, text=True, timeout=30)
        assert other.returncode == 1 and "other is not alive" in other.stderr
    nobody = subprocess.run(
        cmd + ["--once", "--timeout", "0.5"], cwd=REPO, capture_output=True, text=True, timeout=30
    )
    assert nobody.returncode == 1 and "no pose from any probe" in nobody.stderr


def test_live_view_redraws_in_place_on_a_terminal():
    """On a terminal (a pty here, as in tmux) `cpe watch` clears once, then redraws from
    the top with ANSI codes and colours; Ctrl-C ends it with status 0."""
    import os
    import select
    import signal

    port = free_port()
    with running(service_args(port, "tty-1", 50.0)) as proc:
        assert proc.stdout.readline().strip() == "ready"
        master, slave = os.openpty()
        watch = subprocess.Popen(
            [sys.executable, "-m", "cpe_service", "watch", "tty-1", "--connect", f"tcp/127.0.0.1:{port}", "--interval", "0.1"],
            cwd=REPO, stdin=slave, stdout=slave, stderr=subprocess.PIPE,
            env=dict(os.environ, PYTHONFAULTHANDLER="1"),
        )
        os.close(slave)
        out = b""
        try:
            end = time.monotonic() + 20.0
            while time.monotonic() < end and (out.count(b"\x1b[H") < 5 or b"omega" not in out[-2000:]):
                r, _, _ = select.select([master], [], [], 0.2)
                if r:
                    out += os.read(master, 65536)
            watch.send_signal(signal.SIGINT)
            # read on while it stops, as a terminal does (a pty nobody reads blocks the writer)
            end = time.monotonic() + 20.0
            while watch.poll() is None and time.monotonic() < end:
                r, _, _ = select.select([master], [], [], 0.1)
                if r:
                    try:
                        os.read(master, 65536)
                    except OSError:  # the terminal's other end closed: it is exiting
                        try:
                            watch.wait(max(0.0, end - time.monotonic()))
                        except subprocess.TimeoutExpired:
                            pass
                        break
            if watch.poll() is None:
                watch.send_signal(signal.SIGABRT)  # PYTHONFAULTHANDLER: every thread's stack on stderr
                watch.wait(5)
                pytest.fail("cpe watch did not exit within 20 s of SIGINT; its threads:\n"
                            + watch.stderr.read().decode("utf-8", "replace")[-6000:])
            assert watch.returncode == 0
        finally:
            if watch.poll() is None:
                watch.kill()
                watch.wait(5)
            watch.stderr.close()
            os.close(master)
    text = out.decode("utf-8", "replace")
    assert text.startswith("\x1b[H\x1b[2J")  # cleared once
    assert text.count("\x1b[H") >= 5 and text.count("\x1b[2J") == 1  # then redrawn in place
    assert "\x1b[K" in text and "\x1b[32malive\x1b[0m" in text and "omega" in text


def test_the_view_says_why_a_unit_is_refused():
    from cpe_service.client.watch import WatchView

    view = WatchView("p1")
    msg = ("readings at rest do not fit the pipe model: |f| = s0 10.544 m/s^2 (+0.737, +7.5 %) against g; "
           "run `cpe calibrate`")
    view.on_status(Status("p1", "0.1.0", 0, 3.0, None, {"state": "connected", "url": "sim:uncalibrated"}, {}, {},
                          extra={"refusal": {"reason": "magnitude", "message": msg}}))
    text = view.render(now_utc=0.0)
    assert "no pose yet" in text
    assert "refused: readings at rest do not fit the pipe model" in text and "cpe calibrate" in text
