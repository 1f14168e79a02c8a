"""The daemon's edges that need no device: the example configuration, a bad
configuration's exit status, systemd notifications, rate-limited structured logs."""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
import tomllib

import pytest

from cpe_service.config import DEFAULTS, SENSOR_DEFAULTS, load_config
from cpe_service.service.ratelog import RateLimitedLog, logfmt
from cpe_service.service.sdnotify import Notifier

from .stream_support import REPO

EXAMPLE = REPO / "docs" / "cpe.example.toml"


def test_example_configuration_loads_and_documents_every_key():
    conf = load_config(EXAMPLE)
    default = load_config(None)
    for section in ("probe", "pipe", "device", "sensors", "coverage", "zenoh", "display", "nde"):
        assert conf.data[section] == default.data[section], section  # the example shows the defaults
    # (estimator tuning values move with the estimator; its keys are checked below)
    tree = tomllib.loads(EXAMPLE.read_text())
    text = EXAMPLE.read_text()
    for section, keys in DEFAULTS.items():
        if section == "sensors":
            continue
        for key, value in keys.items():
            if value is None:  # not expressible in TOML: shown commented out
                # a table shown commented out, or a value left unset
                assert re.search(rf"^# \[{section}\.{key}\]$|^# {key} = ", text, re.M), f"{section}.{key} missing"
            else:
                assert key in tree[section], f"{section}.{key} missing from the example"
    for name, keys in SENSOR_DEFAULTS.items():
        for key, value in keys.items():
            if value is None:
                assert re.search(rf"^# {key} = ", text, re.M), f"sensors.{name}.{key} missing"
            else:
                assert key in tree["sensors"][name], f"sensors.{name}.{key} missing"
    for line in text.splitlines():  # every active key has a comment saying what it is
        if re.match(r"^[a-z_0-9]+ = ", line) and not line.startswith("options"):
            assert "#" in line or line.startswith(("enabled", "mount", "accel_bias")), line


def _run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cpe_service", "run", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def test_bad_configuration_exits_2_with_its_message(tmp_path):
    bad = _run("--set", "pipe.od_mm=-3")
    assert bad.returncode == 2
    assert "pipe.od_mm must be > 0, got -3" in bad.stderr
    f = tmp_path / "cpe.toml"
    f.write_text('[zenoh]\nmode = "client"\n')
    routed = _run("--config", str(f))
    assert routed.returncode == 2 and "zenoh.connect must name a router" in routed.stderr and str(f) in routed.stderr
    f.write_text("[probe]\nidd = 3\n")
    typo = _run("--config", str(f))
    assert typo.returncode == 2 and "unknown key probe.idd" in typo.stderr
    missing = _run("--config", str(tmp_path / "nope.toml"))
    assert missing.returncode == 2 and "cannot read configuration" in missing.stderr
    refused = _run("--set", 'zenoh.options={"transport/nonsense" = 1}')
    assert refused.returncode == 2 and "transport/nonsense" in refused.stderr


def test_a_listen_endpoint_in_use_is_retried_saying_what_to_do():
    """An address in use is a runtime failure (another daemon still stopping, a router on
    the port): retried with backoff and said in the log, never exit 2 (which systemd does
    not restart); the daemon publishes as soon as the port is free."""
    from cpe_service.client import Client
    from cpe_service.service.zenoh_config import open_session

    from .stream_support import free_port, spawn, stop, wait_until

    port = free_port()
    holder = open_session({"listen": [f"tcp/127.0.0.1:{port}"]})
    daemon = spawn([sys.executable, "-m", "cpe_service", "run", "--listen", f"tcp/127.0.0.1:{port}",
                    "--probe-id", "inuse", "--set", "zenoh.retry_max_s=0.3"])
    try:
        time.sleep(3.0)
        assert daemon.poll() is None
        holder.close()
        holder = None
        with Client(connect=[f"tcp/127.0.0.1:{port}"]) as c:
            poses = []
            c.subscribe("inuse", on_pose=poses.append)
            assert wait_until(lambda: len(poses) > 5, 15.0)
        assert stop(daemon) < 1.0 and daemon.returncode == 0
        err = daemon.stderr.read()
        assert "zenoh_unavailable" in err and "listens there: stop it or change zenoh.listen" in err
    finally:
        if holder is not None:
            holder.close()
        stop(daemon, signal.SIGKILL)
        daemon.stdout.close()
        daemon.stderr.close()


def test_systemd_notifications_over_a_datagram_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())})
        assert n.enabled and n.watchdog_interval_s == 1.0
        assert n.ready("publishing cpe/x/")
        assert sock.recv(4096) == b"READY=1\nSTATUS=publishing cpe/x/"
        assert n.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        assert n.stopping()
        assert sock.recv(4096) == b"STOPPING=1"
        n.close()
    finally:
        sock.close()
    # Another process's watchdog, no socket, a vanished manager: all quiet no-ops.
    assert Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}).watchdog_interval_s is None
    off = Notifier({})
    assert not off.enabled and not off.ready() and off.watchdog_interval_s is None
    assert not Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")}).ready()


def test_a_manager_that_does_not_read_never_stalls_the_daemon(tmp_path):
    path = str(tmp_path / "full.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)  # never read: its queue fills up
    try:
        n = Notifier({"NOTIFY_SOCKET": path})
        sent = [n.watchdog() for _ in range(5000)]  # would block forever on a blocking socket
        assert sent[0] and not all(sent)
        n.close()
    finally:
        sock.close()


def test_abstract_notify_socket():
    name = f"cpe-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert sock.recv(64) == b"READY=1"
    finally:
        sock.close()


def test_rate_limited_structured_log(caplog):
    t = [0.0]
    log = RateLimitedLog(logging.getLogger("cpe.test"), interval_s=5.0, clock=lambda: t[0])
    with caplog.at_level(logging.WARNING, logger="cpe.test"):
        for i in range(100):
            t[0] = i * 0.1  # 10 s of a message every 0.1 s
            log.warning("bad_chunk", error="crc mismatch", n=i)
        log.warning("other", x=1.5)
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ['bad_chunk error="crc mismatch" n=0', 'bad_chunk error="crc mismatch" n=50 suppressed=49', "other x=1.5"]
    assert logfmt("e", a="", b='say "hi"', c=2) == 'e a="" b="say \\"hi\\"" c=2'


@pytest.mark.parametrize("args", [["--help"]])
def test_run_help_is_fast_and_says_what_it_does(args):
    out = _run(*args, timeout=30)
    assert out.returncode == 0 and "simulated probe" in out.stdout


def test_config_writer_round_trips_numpy_values_and_refuses_non_finite(tmp_path):
    """dumps_toml (tomli-w): numpy scalars and arrays are written as plain TOML
    numbers (the hand-written writer it replaced wrote ``np.float64(0.1)``),
    None is left out, a non-finite number is refused naming its key, and what
    is written loads back as a valid configuration."""
    import numpy as np

    from cpe_service.config import ConfigurationError, dumps_toml, write_config

    text = dumps_toml({"pipe": {"od_mm": np.float64(323.9), "incline_deg": None},
                       "probe": {"imu_lever_mm": np.array([0.0, 1.5, 2.0]), "id": np.str_("p-1")}},
                      header="written by a test\nsecond line")
    assert text.startswith("# written by a test\n# second line\n")
    assert tomllib.loads(text) == {"pipe": {"od_mm": 323.9}, "probe": {"imu_lever_mm": [0.0, 1.5, 2.0], "id": "p-1"}}
    with pytest.raises(ConfigurationError, match=r"non-finite.*pipe\.od_mm"):
        dumps_toml({"pipe": {"od_mm": float("nan")}})
    path = tmp_path / "c.toml"
    write_config({"pipe": {"od_mm": np.float64(219.1)}, "probe": {"id": "w"}}, path)
    assert load_config(path)["pipe"]["od_mm"] == 219.1


def test_the_status_says_why_a_unit_is_refused():
    """An uncalibrated unit: the status record carries the refusal with the numbers and the fix."""
    import sim
    from cpe_service.config import config_from_dict
    from cpe_service.engine import Engine
    from cpe_service.service.daemon import Daemon

    unit = sim.simulate("uncalibrated", seed=0, duration_s=4.0)
    daemon = Daemon(config_from_dict(unit.config))
    daemon._engine = Engine(daemon.config, coverage=True)

    class _Quiet:  # the publisher's seam, without zenoh
        counters: dict = {}

        def publish_poses(self, poses):
            pass

        def publish_events(self, events):
            pass

    daemon._publisher = _Quiet()
    daemon._process(unit.capture, time.monotonic())
    st = daemon.status()
    assert st["quality"] is None
    assert st["refusal"]["reason"] == "magnitude"
    assert "cpe calibrate" in st["refusal"]["message"] and "m/s^2" in st["refusal"]["message"]
