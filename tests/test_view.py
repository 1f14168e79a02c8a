"""The live view without a browser: flags in words, the pose spool, the control guard,
the hub's trail and page queues, and the HTTP side of ``cpe view`` against the
synthetic service (tests/stream_support.py) over zenoh on 127.0.0.1."""

from __future__ import annotations

import asyncio
import csv
import io
import json
import re
import sys
import tomllib
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from cpe_service.client import Pose
from cpe_service.errors import ConfigurationError
from cpe_service.view.hub import PAGE_QUEUE, Hub, Trail
from cpe_service.view.security import Guard, parse_listen
from cpe_service.view.spool import COLUMNS, PoseSpool
from cpe_service.view.words import describe_event, describe_flag, quality_text

from .browser_support import start_view
from .stream_support import REPO, free_port, running, service_args, stop, wait_until

STATIC = REPO / "cpe_service" / "view" / "static"


# --------------------------------------------------------------------------- words


def test_flags_in_words_known_sensor_and_unknown():
    assert describe_flag("lifted") == "lifted off the pipe"
    assert describe_flag("s1_silent") == "sensor s1 silent"
    assert describe_flag("s0_not_responding") == "sensor s0 not responding"
    assert describe_flag("s1_brand_new_fault") == "sensor s1 brand new fault"
    assert describe_flag("off_model").startswith("off the contact model")
    assert describe_flag("some_future_flag") == "some future flag"  # a newer daemon's flag still reads
    assert quality_text("degraded", ["s1_silent"]) == "degraded: sensor s1 silent"
    assert quality_text("ok", []) == "ok"


def test_events_in_words():
    assert describe_event("overlap_warning", {"message": "overlap 0 mm between tracks 2 and 3"}) == (
        "overlap 0 mm between tracks 2 and 3")
    gap = {"clock_from": "3:10", "clock_to": "3:40", "axial_min_mm": 120.0, "axial_max_mm": 380.0}
    assert describe_event("gap_found", gap) == "gap found 3:10\u20133:40, axial 120\u2013380 mm"
    assert describe_event("sensor_fault", {"sensor": "s1", "reason": "silent"}) == "sensor s1 silent"
    assert describe_event("still_capture", {"pose": {"omega_deg": 12.345, "alpha_deg": -1.0}}) == (
        "still capture: omega 12.35 deg, alpha -1.00 deg")
    assert describe_event("whatever_next", {}) == "whatever next"


# --------------------------------------------------------------------------- spool


def _pose(seq: int, **kw) -> dict:
    d = {"t_s": seq / 100, "stamp_ns": 10**18 + seq, "seq": seq, "omega_deg": 1.5, "alpha_deg": 0.0,
         "omega_std_deg": 0.1, "alpha_std_deg": None, "clock": "12:03", "axial_mm": 2.0, "arc_mm": 6.6,
         "encoder_ticks": 40, "quality": "ok", "flags": [], "track": 1, "on_pipe": True, "scanning": True}
    d.update(kw)
    return d


def test_spool_writes_csv_and_stays_within_its_bound(tmp_path):
    spool = PoseSpool(max_bytes=40_000, segment_bytes=10_000, directory=str(tmp_path))
    try:
        spool.add([_pose(i, flags=["s1_silent", "one_sensor"] if i == 3 else []) for i in range(10)])
        spool.flush()
        rows = list(csv.DictReader(io.StringIO(b"".join(spool.csv_chunks()).decode())))
        assert [int(r["seq"]) for r in rows] == list(range(10))
        assert list(rows[0]) == list(COLUMNS)
        assert rows[3]["flags"] == "s1_silent;one_sensor" and rows[0]["alpha_std_deg"] == ""
        for k in range(200):  # ~3 kB a batch of 10: many segments
            spool.add([_pose(10 + 10 * k + i) for i in range(10)])
        spool.flush()
        assert spool.bytes_on_disk <= 40_000 + 10_000
        assert spool.dropped_lines > 0
        rows = list(csv.DictReader(io.StringIO(b"".join(spool.csv_chunks()).decode())))
        seqs = [int(r["seq"]) for r in rows]
        assert seqs == list(range(seqs[0], 2010)) and len(seqs) + spool.dropped_lines == 2010
    finally:
        spool.close()
    assert not spool.directory.exists()


# --------------------------------------------------------------------------- the guard


def test_listen_addresses():
    assert parse_listen("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_listen("8081") == ("127.0.0.1", 8081)
    assert parse_listen("[::1]:0") == ("::1", 0)
    assert parse_listen("0.0.0.0:80") == ("0.0.0.0", 80)
    for bad in ("127.0.0.1", "host.example:80", "127.0.0.1:99999", "[::1]8080"):
        with pytest.raises(ConfigurationError):
            parse_listen(bad)


def test_guard_loopback_other_addresses_token_nonce_origin_host():
    ok_headers = lambda g, **kw: {"X-CPE-Nonce": g.nonce, "Origin": "http://127.0.0.1:8080", **kw}  # noqa: E731
    g = Guard("127.0.0.1")
    assert g.controls_enabled and not g.needs_token
    assert g.check_control(ok_headers(g), "http", "127.0.0.1:8080") is None
    assert "page this view served" in g.check_control({"Origin": "http://127.0.0.1:8080"}, "http", "127.0.0.1:8080")
    assert "Origin" in g.check_control(ok_headers(g, Origin="http://evil.example"), "http", "127.0.0.1:8080")
    # DNS rebinding: a page of another name resolving to 127.0.0.1
    assert "Host" in g.check_control(ok_headers(g, Origin="http://evil.example:8080"), "http", "evil.example:8080")
    assert g.check_control({"X-CPE-Nonce": g.nonce}, "http", "localhost:8080") is None  # no Origin: not a browser
    for host in ("127.0.0.2", "0.0.0.0", "192.0.2.7", "::"):
        ro = Guard(host)
        assert not ro.controls_enabled and "read-only" in ro.check_control(ok_headers(ro), "http", f"{host}:80")
        tok = Guard(host, "t0ken")
        h = {"X-CPE-Nonce": tok.nonce, "Origin": f"http://{host}:80"}
        assert "token" in tok.check_control(h, "http", f"{host}:80")
        assert "token" in tok.check_control({**h, "X-CPE-Token": "wrong"}, "http", f"{host}:80")
        assert tok.check_control({**h, "X-CPE-Token": "t0ken"}, "http", f"{host}:80") is None
        assert "token" in tok.check_control({**h, "X-CPE-Token": "t0ken\u00e9"}, "http", f"{host}:80")


# --------------------------------------------------------------------------- the hub


def _p(seq, axial, omega, track=1, **kw) -> Pose:
    return Pose.from_dict("p", {**_pose(seq), "axial_mm": axial, "omega_deg": omega, "track": track, **kw})


def test_trail_is_decimated_split_by_track_lift_and_wrap_and_bounded():
    tr = Trail(max_points=50)
    kept = [tr.add(_p(i, 0.5 * i, 60.0)) for i in range(100)]  # 0.5 mm a pose: a point every 5 mm
    assert sum(k is not None for k in kept) == 10 and kept[0][3] == 1 and kept[10][3] == 0
    assert tr.add(_p(200, 100.0, 60.0, on_pipe=False)) is None
    assert tr.add(_p(201, 120.0, 60.0))[3] == 1  # after a lift: a new piece
    assert tr.add(_p(202, 130.0, 60.0, track=2))[3] == 1  # a new track: a new piece
    tr.add(_p(203, 131.0, 359.0, track=2))
    assert tr.add(_p(204, 140.0, 300.0, track=2))[3] == 1  # a 59 deg jump is not drawn across
    for i in range(200):
        tr.add(_p(300 + i, 200.0 + 10 * i, 10.0, track=3))
    assert sum(len(x) for _, x, _ in tr.pieces) <= 200 and tr.pieces[-1][0] == 3
    assert tr.to_json()[-1]["track"] == 3


def test_hub_batches_poses_in_words_and_resyncs_a_page_that_falls_behind(tmp_path):
    async def main():
        loop = asyncio.get_running_loop()
        hub = Hub(loop, lambda pid: {"format": "cpe-coverage-grid"}, lambda: PoseSpool(2**20, 2**16, str(tmp_path)))
        try:
            page = hub.attach("p")
            first = json.loads(page.queue.get_nowait())
            assert first["type"] == "snapshot" and first["pose"] is None
            for i in range(5):
                hub.on_pose(_p(i, float(i), 10.0, flags=["s1_silent"] if i == 4 else []))
            hub.work()
            msg = json.loads(page.queue.get_nowait())
            assert msg["type"] == "poses" and [p["seq"] for p in msg["poses"]] == list(range(5))
            assert msg["poses"][-1]["flag_words"] == ["sensor s1 silent"]
            # a page that reads nothing: its queue is emptied and a snapshot sent
            for i in range(PAGE_QUEUE + 5):
                hub.on_pose(_p(10 + i, float(i), 10.0))
                hub.work()
            assert hub.counters["resyncs"] >= 1
            kinds = []
            while not page.queue.empty():
                kinds.append(json.loads(page.queue.get_nowait())["type"])
            assert "snapshot" in kinds and len(kinds) <= PAGE_QUEUE
            assert hub.state("p").poses_received == PAGE_QUEUE + 10
        finally:
            hub.close()

    asyncio.run(main())


# --------------------------------------------------------------------------- assets


def test_assets_are_all_served_by_the_view_no_cdn_and_shipped_as_package_data():
    files = sorted(p.name for p in STATIC.iterdir())
    for name in files:
        text = (STATIC / name).read_text(encoding="utf-8")
        # no other host: every URL is relative to the view (the SVG namespace is a name, not a load)
        urls = re.findall(r"(?:https?:)?//[A-Za-z0-9.-]+\.[A-Za-z]{2,}[^\s\"')]*", text)
        assert [u for u in urls if "www.w3.org/2000/svg" not in u] == [], (name, urls)
        assert "style=" not in text or name.endswith(".js"), f"{name}: an inline style (the CSP refuses it)"
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    globs = pyproject["tool"]["setuptools"]["package-data"]["cpe_service.view"]
    for name in files:
        assert any(Path(name).match(Path(g).name) for g in globs), f"{name} is not in the package data"
    assert {"probe.html", "site.html", "probe.js", "map.js", "clock.js", "common.js", "site.js"} <= set(files)


# --------------------------------------------------------------------------- HTTP, against the synthetic service


def _get(url: str, headers: dict | None = None):
    req = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(req, timeout=10) as r:
        return r.status, dict(r.headers), r.read()


def _post(url: str, body: dict, headers: dict):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json", **headers})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_http_pages_downloads_and_controls_through_the_client(tmp_path):
    zport, hport = free_port(), free_port()
    with running(service_args(zport, "fake-1", pose_hz=50.0)) as svc:
        assert svc.stdout.readline().strip() == "ready"
        view, url = start_view(["--connect", f"tcp/127.0.0.1:{zport}", "--listen", f"127.0.0.1:{hport}"])
        try:
            assert url == f"http://127.0.0.1:{hport}/"

            def probes():
                return json.loads(_get(url + "api/probes")[2])["probes"]

            assert wait_until(lambda: [p["probe"] for p in probes()] == ["fake-1"], 15)
            status, headers, body = _get(url + "p/fake-1")
            assert status == 200 and "default-src 'self'" in headers["Content-Security-Policy"]
            assert headers["X-Frame-Options"] == "DENY"
            meta = re.search(r'<meta name="cpe-config" content="([^"]+)"', body.decode()).group(1)
            import html

            cfg = json.loads(html.unescape(meta))
            assert cfg["probe"] == "fake-1" and cfg["controls"]["enabled"] and not cfg["controls"]["needs_token"]
            assert _get(url + "static/map.js")[0] == 200
            with pytest.raises(urllib.error.HTTPError):
                _get(url + "p/not-there!")
            # downloads: the coverage record from the daemon, the poses since the view started
            assert wait_until(lambda: probes()[0]["covered_fraction"] is not None, 10)
            status, headers, body = _get(url + "api/p/fake-1/coverage.json")
            rec = json.loads(body)
            assert "attachment" in headers["Content-Disposition"] and headers["X-CPE-Source"] == "daemon"
            assert {"covered_fraction", "gaps", "tracks", "roi"} <= set(rec)
            assert wait_until(lambda: len(_get(url + "api/p/fake-1/poses.csv")[2].splitlines()) > 60, 10)
            rows = list(csv.DictReader(io.StringIO(_get(url + "api/p/fake-1/poses.csv")[2].decode())))
            seqs = [int(r["seq"]) for r in rows]
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
            # controls: through Client.control, refused without the page's nonce or from another origin
            ctl = url + "api/p/fake-1/control"
            st, body = _post(ctl, {"command": "new_track"}, {})
            assert st == 403 and "page this view served" in body["error"]
            st, body = _post(ctl, {"command": "new_track"}, {"X-CPE-Nonce": cfg["nonce"], "Origin": "http://evil.example"})
            assert st == 403 and "Origin" in body["error"]
            good = {"X-CPE-Nonce": cfg["nonce"], "Origin": url.rstrip("/")}
            st, body = _post(ctl, {"command": "new_track"}, good)
            assert st == 200 and body["ok"] and body["result"] == {"track": 1}
            st, body = _post(ctl, {"command": "set_heading_hint", "heading_deg": 12.5}, good)
            assert body == {"ok": True, "command": "set_heading_hint", "result": {"heading_deg": 12.5}}
            st, body = _post(ctl, {"command": "set_heading_hint"}, good)  # the daemon's refusal comes back
            assert st == 200 and not body["ok"] and "heading_deg" in body["error"]
            st, body = _post(ctl, {"command": "set_pipe_od", "od_mm": 1}, good)
            assert st == 400  # not a command of the page
            st, body = _post(ctl, {"command": "still_capture"}, good)
            assert body["ok"] and "pose" in body["result"]
        finally:
            stop(view)
            for f in (view.stdout, view.stderr):
                f.close()


def test_cpe_view_refuses_a_bad_listen_address_and_a_busy_port():
    from .stream_support import spawn

    p = spawn([sys.executable, "-m", "cpe_service", "view", "--listen", "nowhere:80"])
    assert p.wait(20) == 2 and "not an IP address" in p.stderr.read()
    p.stdout.close()
    p.stderr.close()
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = spawn([sys.executable, "-m", "cpe_service", "view", "--listen", f"127.0.0.1:{port}",
                   "--connect", f"tcp/127.0.0.1:{free_port()}"])
        assert p.wait(20) == 2 and "in use" in p.stderr.read()
        p.stdout.close()
        p.stderr.close()


def test_cpe_run_view_serves_the_page_from_the_daemon_and_stops_within_a_second():
    import signal

    from .stream_support import spawn

    zport, hport = free_port(), free_port()
    p = spawn([sys.executable, "-m", "cpe_service", "run", "--listen", f"tcp/127.0.0.1:{zport}",
               "--view", f"127.0.0.1:{hport}"])
    try:
        said = []
        while not any("the live view: open" in line for line in said):
            line = p.stderr.readline()
            assert line, "".join(said)
            said.append(line)
        assert f"open http://127.0.0.1:{hport}/ : the live view of cpe-sim" in "".join(said)
        status, _, body = _get(f"http://127.0.0.1:{hport}/")  # redirected to /p/cpe-sim
        assert status == 200 and b"CPE cpe-sim" in body

        def alive():
            return [q["probe"] for q in json.loads(_get(f"http://127.0.0.1:{hport}/api/probes")[2])["probes"]]

        assert wait_until(lambda: alive() == ["cpe-sim"], 15)
        assert stop(p, signal.SIGTERM) < 1.0 and p.returncode == 0
    finally:
        stop(p, signal.SIGKILL)
        p.stdout.close()
        p.stderr.close()


def test_hub_drops_a_pose_delivered_twice_by_late_join_and_live(tmp_path):
    async def main():
        hub = Hub(asyncio.get_running_loop(), dict, lambda: PoseSpool(2**20, 2**16, str(tmp_path)))
        try:
            for seq in (5, 5, 4, 6):  # the state answer's pose, then the same one live, an older one
                hub.on_pose(_p(seq, 1.0, 2.0))
            hub.work()
            st = hub.state("p")
            assert st.poses_received == 2 and st.pose["seq"] == 6 and hub.counters["duplicates"] == 2
            # a restarted daemon counts seq from 0 again, with newer stamps: kept
            hub.on_pose(Pose.from_dict("p", {**_pose(0), "stamp_ns": 2 * 10**18}))
            hub.work()
            assert st.pose["seq"] == 0
        finally:
            hub.close()

    asyncio.run(main())
