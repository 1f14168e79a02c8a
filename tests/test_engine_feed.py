"""The Engine holds decoded records until one can finish a filter update (issue 14):
what it produces, and at which chunk, is what feeding the estimator every chunk gives."""

from __future__ import annotations

import pytest

import sim
from cpe_service.config import config_from_dict
from cpe_service.engine import Engine
from cpe_service.estimation import Estimator
from drivers.protocol import Decoder


def _strip(poses):
    return [{k: v for k, v in p.items() if k != "stamp_ns"} for p in poses]


@pytest.mark.parametrize("odr_hz,chunk", [(1600.0, 23), (1600.0, 700), (200.0, 41)])
def test_held_records_give_the_same_poses_at_the_same_chunk(odr_hz, chunk):
    res = sim.simulate("axial-tracks", seed=2, duration_s=4.0, odr_hz=odr_hz)
    cfg = config_from_dict({k: v for k, v in res.config.items() if k != "device"})
    engine = Engine(cfg, coverage=False)
    decoder, estimator = Decoder(), Estimator(cfg)
    got, want = [], []
    feeds_with_poses = 0
    data = res.capture
    for i in range(0, len(data), chunk):
        out = engine.feed(data[i:i + chunk])
        poses, events = estimator.feed(decoder.feed(data[i:i + chunk]))
        assert _strip(out.poses) == _strip(poses), f"chunk at byte {i}"
        assert out.events == events
        got += out.poses
        want += poses
        feeds_with_poses += bool(poses)
    end = engine.flush()
    poses, events = estimator.flush()
    assert _strip(end.poses) == _strip(poses) and end.events == events
    assert len(got) > 300 and feeds_with_poses > 300  # the stream did produce updates
    assert engine.decoder.counters == decoder.counters
