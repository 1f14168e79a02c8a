"""The wire format of the zenoh service: key expressions, schemas, JSON payloads.

Every message the daemon sends is one UTF-8 JSON object with the zenoh encoding
``application/json;<schema>`` where ``<schema>`` is ``cpe.<name>/<major>``, e.g.
``application/json;cpe.pose/1``.  The schema travels in the encoding, not in the
payload, so a pose on the wire is exactly the pose record of CONVENTIONS.md (and
the same line ``cpe process`` writes).  A reader accepts the major version it
knows and ignores fields it does not know; a new field does not change the
version, a changed or removed one does.

Keys, all under ``cpe/<probe.id>/``:

=================  ===========  ==================================================
key                kind         schema / payload
=================  ===========  ==================================================
``pose``           put          ``cpe.pose/1``: one pose record per estimate, with ``run_id``
``coverage``       put (cached) ``cpe.coverage/1``: coverage record, on change, <= 2 Hz
``events``         put (cached) ``cpe.event/1``: ``{"t_s", "event", ...}``; ``run_started`` first
``status``         put, 1 Hz    ``cpe.status/1``: run_id, counters, rates, quality, device, version
``raw``            put          ``application/octet-stream;cpe.raw/1``: protocol bytes (off by default)
``alive``          liveliness   token present while the daemon runs
``state``          queryable    ``cpe.state/1``: ``{"pose", "coverage", "status"}`` (latest, or null)
``coverage/grid``  queryable    ``cpe.grid/1``: the whole coverage grid
``control``        queryable    request ``cpe.control/1``, reply ``cpe.control-result/1``
=================  ===========  ==================================================

"cached": published through zenoh's ``AdvancedPublisher`` (a cache, sequence
numbers, publisher detection; ``status`` too), so that an ``AdvancedSubscriber``
gets the latest on joining and recovers -- or is told of -- what it missed.
Replies come under the queryable's own key, never the query's.  ``run_id`` (pose
and status) is 12 hex digits, new at each start of the daemon; ``seq`` and
``t_s`` start again with it.

A pose's ``quality`` is ``ok``, ``degraded`` or ``lost``; its ``flags`` say why it
is not ``ok``: :data:`cpe_service.records.POSE_FLAGS` is the list (with the
integrity monitor's ``inconsistent``, ``off_model`` and ``accelerating``:
``degraded`` with a widened sigma, ``lost`` when the pipe model plainly does not
hold).  The estimator's events, :data:`cpe_service.records.ESTIMATOR_EVENTS`,
include ``integrity`` (the monitor's verdict changed: state, causes), ``refused``
(readings at rest fit no pose: the reason, the numbers and what to do) and
``reacquired`` (the filter restarted: a segment boundary).  The ``status``
message carries ``refusal`` (the latest such reason, null once placed).
docs/estimation.md describes them.
"""

from __future__ import annotations

import json
import math
from typing import Any

from ..errors import ProtocolError

ROOT = "cpe"

POSE = "pose"
COVERAGE = "coverage"
EVENTS = "events"
STATUS = "status"
RAW = "raw"
ALIVE = "alive"
STATE = "state"
GRID = "coverage/grid"
CONTROL = "control"

#: Schema (name/major version) of each key's payload.
SCHEMAS = {
    POSE: "cpe.pose/1",
    COVERAGE: "cpe.coverage/1",
    EVENTS: "cpe.event/1",
    STATUS: "cpe.status/1",
    RAW: "cpe.raw/1",
    STATE: "cpe.state/1",
    GRID: "cpe.grid/1",
    CONTROL: "cpe.control/1",
    "control-result": "cpe.control-result/1",
}

JSON_MIME = "application/json"
RAW_MIME = "application/octet-stream"


def key(probe_id: str, what: str) -> str:
    """``cpe/<probe_id>/<what>``; ``probe_id`` may be ``*`` in a subscription."""
    return f"{ROOT}/{probe_id}/{what}"


def probe_of(key_expr: str) -> str:
    """The probe id in ``cpe/<id>/...``."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ProtocolError(f"not a CPE key expression: {key_expr!r}")
    return parts[1]


def encoding_text(what: str) -> str:
    """The zenoh encoding string of ``what`` (a key name of :data:`SCHEMAS`)."""
    mime = RAW_MIME if what == RAW else JSON_MIME
    return f"{mime};{SCHEMAS[what]}"


def schema_of(encoding: Any) -> tuple[str, str]:
    """``"application/json;cpe.pose/1"`` -> ``("application/json", "cpe.pose/1")``."""
    mime, _, schema = str(encoding).partition(";")
    return mime, schema


def check_schema(encoding: Any, what: str) -> None:
    """Raise :class:`ProtocolError` when ``encoding`` is not JSON of the schema major we read."""
    mime, schema = schema_of(encoding)
    want = SCHEMAS[what]
    name, _, major = want.rpartition("/")
    if mime != JSON_MIME:
        raise ProtocolError(f"{what}: expected {JSON_MIME}, got encoding {encoding!s}")
    if schema and schema.rpartition("/")[0] == name and schema != want:
        raise ProtocolError(f"{what}: schema {schema} is not the version this client reads ({want})")


def _clean(obj: Any) -> Any:
    """Make ``obj`` strict JSON: NaN/inf -> null, numpy scalars and arrays -> Python."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy array or scalar
        return _clean(obj.tolist())
    return obj


def dumps(obj: Any) -> bytes:
    """Compact strict JSON (UTF-8).  Non-finite numbers become null."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode()
    except (ValueError, TypeError):
        return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode()


def loads(payload: bytes | bytearray | memoryview | str) -> Any:
    """Parse a JSON payload; :class:`ProtocolError` when it is not JSON."""
    try:
        return json.loads(bytes(payload) if not isinstance(payload, str) else payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(f"payload is not JSON: {exc}") from exc
