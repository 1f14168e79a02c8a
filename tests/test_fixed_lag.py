"""The live map's fixed-lag smoother (issue 12): ``coverage.smooth_lag_s``.

The daemon publishes each pose as soon as it is estimated and paints the
coverage map in 0.1 s batches; with a lag the map is given each pose at least
``smooth_lag_s`` later, with its smoothed estimate.  The published stream is the
same with or without the lag.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

import sim
from cpe_service.config import ConfigurationError, config_from_dict
from cpe_service.engine import Engine


def _cfg(res, **coverage):
    tree = copy.deepcopy(res.config)
    tree.setdefault("coverage", {}).update(coverage)
    return config_from_dict(tree)


def _daemon_like(capture: bytes, cfg, chunk: int = 600):
    """Feed as the daemon does: small chunks, publish, then paint in 0.1 s batches.
    Returns (engine, published poses, [(t_newest, poses given to the map)])."""
    eng = Engine(cfg)
    published, batches = [], []
    real = eng.coverage.update

    def spy(p, e):
        batches.append((eng._t_newest, list(p)))
        return real(p, e)

    eng.coverage.update = spy
    for i in range(0, len(capture), chunk):
        out = eng.feed(capture[i : i + chunk], defer_coverage=True)
        published += out.poses
        eng.update_coverage(0.1)
    return eng, published, batches


@pytest.fixture(scope="module")
def run():
    res = sim.simulate("axial-tracks", seed=0, duration_s=12.0)
    lag = _daemon_like(res.capture, _cfg(res, smooth_lag_s=0.3))
    now = _daemon_like(res.capture, _cfg(res, smooth_lag_s=0.0))
    return res, lag, now


def _strip(poses):
    return [{k: v for k, v in p.items() if k != "stamp_ns"} for p in poses]


def test_the_published_stream_is_the_same_with_the_lag(run):
    _, (_, pub_lag, _), (_, pub_now, _) = run
    assert pub_lag and _strip(pub_lag) == _strip(pub_now)
    assert not any("smoothed" in p["flags"] or "backfill" in p["flags"] for p in pub_lag)


def test_the_map_paints_each_pose_after_the_lag_smoothed(run):
    res, (eng, pub, batches), _ = run
    painted = [p for _, ps in batches for p in ps]
    assert painted
    for t_newest, ps in batches:
        # each pose painted once at least 0.3 s of data after it was in (held longer while a placement settles)
        assert all(p["t_s"] <= t_newest - 0.3 + 1e-6 for p in ps)
        spans = [ps[-1]["t_s"] - ps[0]["t_s"] for _ in [0] if len(ps) > 1]
        assert all(s <= 0.2 for s in spans)  # batches of about 0.1 s
    on = [p for p in painted if p["on_pipe"] and "backfill" not in p["flags"]]
    assert on and all("smoothed" in p["flags"] for p in on)
    ts = [p["t_s"] for p in painted]
    assert ts == sorted(ts)
    # smoothed poses are smoother than the published ones: less jitter from update to update
    pub_by_t = {p["t_s"]: p for p in pub}
    for key in ("omega_deg", "alpha_deg"):
        sm = np.array([p[key] for p in on])
        raw = np.array([pub_by_t[p["t_s"]][key] for p in on])
        assert np.std(np.diff(sm, 2)) < 0.75 * np.std(np.diff(raw, 2)), key
    # the ring keeps a few tenths of a second of links, not the session
    h = eng.history
    seg = h._segments[-1]
    assert seg.maxlen < 100 and not seg.links and len(seg._ring[0]) == seg.maxlen


def test_without_the_lag_the_map_paints_what_was_published(run):
    _, _, (eng, pub, batches) = run
    painted = [p for _, ps in batches for p in ps]
    assert eng.history is None
    assert not any("smoothed" in p["flags"] for p in painted)
    by_t = {p["t_s"]: p for p in pub}
    assert all(p is by_t[p["t_s"]] for p in painted if "backfill" not in p["flags"])


def test_flush_paints_what_waits(run):
    res, _, _ = run
    eng = Engine(_cfg(res, smooth_lag_s=0.3))
    eng.feed(res.capture[: len(res.capture) // 2], defer_coverage=True)
    eng.update_coverage(0.1)
    assert eng.coverage_pending
    eng.update_coverage(flush=True)
    assert not eng.coverage_pending


def test_fixed_lag_equals_the_offline_smoother_where_they_know_the_same(run):
    res, _, _ = run
    full = Engine(_cfg(res), smooth="full")
    lag = Engine(_cfg(res, smooth_lag_s=0.3))
    for eng in (full, lag):
        for i in range(0, len(res.capture), 1 << 16):
            eng.feed(res.capture[i : i + (1 << 16)])
        eng.flush()
    # at the end of the stream both have seen everything: the last poses are smoothed alike
    sm = {p["t_s"]: p for p in full.session_poses}
    last = lag.coverage.last_pose
    assert last is not None and "smoothed" in last["flags"]
    assert sm[last["t_s"]]["omega_deg"] == pytest.approx(last["omega_deg"], abs=1e-4)


@pytest.mark.parametrize("value, message", [
    (-0.1, "coverage.smooth_lag_s must be >= 0"),
    (6.0, "coverage.smooth_lag_s must be at most 5 s"),
    ("0.3", "coverage.smooth_lag_s must be a number"),
])
def test_bad_lag_is_refused(value, message):
    with pytest.raises(ConfigurationError, match=message):
        config_from_dict({"coverage": {"smooth_lag_s": value}})


def test_backfill_must_be_a_boolean():
    with pytest.raises(ConfigurationError, match="coverage.backfill"):
        config_from_dict({"coverage": {"backfill": "yes"}})
    assert config_from_dict({"coverage": {"backfill": False}})["coverage"]["backfill"] is False
