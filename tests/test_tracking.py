"""The tracking state machine: its table, the docs' table, and the transitions the
estimator makes on known streams."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from cpe_service.estimation.tracking import ON_PIPE, TRANSITIONS, StateMachine, TrackState, Trigger

DOC = Path(__file__).resolve().parents[1] / "docs" / "estimation.md"


def _doc_table() -> dict[tuple[str, str], str]:
    text = DOC.read_text()
    block = text.split("<!-- transitions -->", 1)[1].split("<!-- /transitions -->", 1)[0]
    rows = {}
    for line in block.splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0] not in ("from", "") and not set(cells[0]) <= {"-"}:
            key = (cells[0], cells[1])
            assert key not in rows, f"duplicate row {key}"
            rows[key] = cells[2]
    return rows


def test_docs_table_is_the_code_table():
    code = {(s.value, t.value): n.value for (s, t), n in TRANSITIONS.items()}
    assert _doc_table() == code


def test_every_state_is_reachable_and_every_trigger_used():
    reach = {TrackState.SEARCHING}
    changed = True
    while changed:
        changed = False
        for (s, _), n in TRANSITIONS.items():
            if s in reach and n not in reach:
                reach.add(n)
                changed = True
    assert reach == set(TrackState)
    assert {t for _, t in TRANSITIONS} == set(Trigger)


def test_unlisted_triggers_keep_the_state():
    m = StateMachine()
    assert m.fire(Trigger.LIFT) is TrackState.SEARCHING  # not placed yet: nothing to lift
    assert m.fire(Trigger.SUSPECT) is TrackState.SEARCHING
    assert m.fire(Trigger.PLACED) is TrackState.TRACKING
    assert m.fire(Trigger.PLACED) is TrackState.TRACKING
    assert m.fire(Trigger.SUSPECT) is TrackState.DEGRADED
    assert m.fire(Trigger.DATA_GAP) is TrackState.REACQUIRING
    assert m.on_pipe
    assert m.fire(Trigger.SUSPECT) is TrackState.REACQUIRING
    assert m.fire(Trigger.REACQUIRE_FAILED) is TrackState.LIFTED
    assert not m.on_pipe
    assert m.changes == 4


@pytest.mark.parametrize("state", list(TrackState))
def test_on_pipe_states(state):
    assert (state in ON_PIPE) == (state in (TrackState.TRACKING, TrackState.DEGRADED, TrackState.REACQUIRING))


def test_state_names_match_the_docs_state_table():
    text = DOC.read_text()
    section = text.split("## Tracking states", 1)[1].split("##", 1)[0]
    names = set(re.findall(r"^\| `([a-z_]+)` \|", section, re.M))
    assert names == {s.value for s in TrackState}


# --------------------------------------------------------------------------- on known streams

import numpy as np  # noqa: E402

from cpe_service.config import config_from_dict  # noqa: E402
from cpe_service.estimation import Estimator  # noqa: E402
from drivers import protocol as proto  # noqa: E402

from .test_estimation_stream import DEG, StreamSpec, build_stream, config_tree, on_pipe  # noqa: E402


def _states(spec: StreamSpec, chunk_s: float = 0.05) -> tuple[list[tuple[float, str]], list[dict], Estimator]:
    """Feed the stream in chunks of device time; the tracking state after each chunk."""
    est = Estimator(config_from_dict(config_tree()))
    recs = proto.Decoder().feed(build_stream(spec))
    out, events = [], []
    t_next, batch = chunk_s, []
    for r in recs:
        if r.t_us * 1e-6 >= t_next:
            _, ev = est.feed(batch)
            events += ev
            out.append((t_next, est.state.value))
            batch, t_next = [], t_next + chunk_s
        batch.append(r)
    _, ev = est.feed(batch)
    events += ev
    out.append((t_next, est.state.value))
    return out, events, est


def _state_at(states, t):
    return next(s for tt, s in states if tt >= t)


def test_contact_lift_and_placement_go_through_lifted():
    still = on_pipe(lambda t: np.full_like(t, 10 * DEG), lambda t: np.full_like(t, 80 * DEG))
    spec = StreamSpec(4.0, still, events=[(0.0, proto.EVENT_CONTACT, 1), (1.5, proto.EVENT_CONTACT, 0), (2.5, proto.EVENT_CONTACT, 1)])
    states, events, est = _states(spec)
    assert _state_at(states, 0.05) == "searching"
    assert _state_at(states, 1.2) == "tracking"
    assert _state_at(states, 2.0) == "lifted"
    assert _state_at(states, 3.8) == "tracking"
    names = [e["event"] for e in events]
    assert names.count("placed") == 2 and names.count("lifted") == 1


def test_a_silent_sensor_degrades_and_its_return_clears():
    still = on_pipe(lambda t: np.full_like(t, 10 * DEG), lambda t: np.full_like(t, 80 * DEG))
    states, _, _ = _states(StreamSpec(5.0, still, silent={1: (2.0, 3.0)}))
    assert _state_at(states, 1.8) == "tracking"
    assert _state_at(states, 2.6) == "degraded"
    assert _state_at(states, 4.5) == "tracking"


def test_a_long_data_gap_reacquires_on_the_pipe():
    still = on_pipe(lambda t: np.full_like(t, 10 * DEG), lambda t: np.full_like(t, 80 * DEG))
    states, _, est = _states(StreamSpec(5.0, still, silent={0: (2.0, 3.0), 1: (2.0, 3.0)}))
    assert est.stats["reacquisitions"] == 1
    assert est.stats["lifts"] == 0
    assert _state_at(states, 4.5) == "tracking"


def test_docs_flag_table_is_the_records_flag_list():
    from cpe_service.records import ESTIMATOR_EVENTS, EVENT_NAMES, POSE_FLAGS

    text = DOC.read_text()
    block = text.split("<!-- flags -->", 1)[1].split("<!-- /flags -->", 1)[0]
    documented = set()
    for line in block.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0].startswith("`"):
            documented |= set(re.findall(r"`([a-z0-9_]+)`", cells[0]))
    assert documented == set(POSE_FLAGS)
    assert set(ESTIMATOR_EVENTS) <= EVENT_NAMES
    events = text.split("## Events", 1)[1]
    for name in ESTIMATOR_EVENTS:
        assert f"`{name}`" in events, name
