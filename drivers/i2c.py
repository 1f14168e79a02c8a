"""I2C transport: BMX160s read directly (Linux boards), re-encoded as CPE
protocol packets so that everything downstream -- decoding, recording,
replay -- is the same as for the probe's serial stream.

URL grammar
-----------
``i2c://BUS[?addr=0x68,0x69&odr=200&khz=400&mode=auto&data=accel,gyro&poll_ms=5&budget=refuse&accel_range=4&gyro_range=250&foc=0&serial=NAME]``

- ``BUS``: the bus number (``1`` -> ``/dev/i2c-1``, opened with smbus2, which
  is imported only then) or ``fake`` (two :mod:`drivers.fake_bmx160` sensors
  at rest on the pipe, with the datasheet's noise, on a simulated bus of
  ``khz`` that takes each transfer's bus time: a demo and test backend).
- ``addr``: sensor addresses in sensor order (S0, S1); default
  ``0x68,0x69``.  Every listed sensor must answer with CHIP_ID 0xD8.
- ``odr``: output data rate of both sensors, Hz: 25, 50, 100, 200, 400, 800
  or 1600; default 200.
- ``khz``: the bus clock, kHz (1 .. 1000; 100 standard mode, 400 fast mode,
  1000 fast-mode plus); default 400.  The transport cannot set it (the board
  does: e.g. ``dtparam=i2c_arm_baudrate=1000000`` on a Raspberry Pi); it plans
  with it, and warns when the device tree says otherwise.
- ``mode``: ``auto`` (default) or ``fifo``: the BMX160 FIFO in header mode,
  polled: every ``poll_ms`` one transfer reads FIFO_LENGTH and SENSORTIME,
  and one ``i2c_rdwr`` transfer reads FIFO_LENGTH + 4 bytes (the frames and,
  when no frame arrived meanwhile, the sensortime frame); ``burst``: the data
  registers sample by sample (a 16-byte burst per sensor at twice the output
  data rate; for comparison and for chips whose FIFO cannot be used).
- ``data``: ``accel,gyro`` (default), ``accel`` or ``gyro``: the sensors
  read; the other one is suspended and FIFO frames are 7 bytes instead of 13.
- ``poll_ms``: FIFO read period, ms; default: the shortest of 5, 10, 20 that
  fits the bus (never shorter than one sample period).
- ``budget``: ``refuse`` (default): a configuration the bus cannot carry is
  refused (see below); ``warn``: it is logged and run anyway -- to measure
  what an overloaded bus loses; the losses are reported as always.
- ``accel_range``: +-g (2, 4, 8, 16); default 4.  ``gyro_range``: +-deg/s
  (125, 250, 500, 1000, 2000); default 250.
- ``foc``: ``1`` runs fast offset compensation at start (the probe must rest
  with each sensor's z axis up and not move); default 0.
- ``serial``: the serial string of the device info packet; default
  ``I2C-BUS``.
- ``reader``: ``process`` (default): the bus is polled by a process of its
  own (:mod:`drivers.i2c_process`, real-time priority where the system allows
  it), which pipes the packets to this one, so the FIFOs are drained on time
  whatever this process's interpreter is doing; ``thread``: by a thread of
  this process (it needs the interpreter's lock for each poll).  Opens with
  an injected ``bus``, ``clock`` or ``sleep`` always poll in this process.

The bus budget (:mod:`drivers.bus_budget`): from ``khz``, the rate, the
number of sensors and the data read, the transport computes the bus clocks
per second of everything it sends and reads (addresses, register-pointer
writes, FIFO_LENGTH polls, frames, temperature) and refuses, before touching
the bus, a configuration that needs more than 75 % of the bus, with a
message naming the highest rate that fits and what would make this one fit
(2 x 1600 Hz of accel + gyro is 97 % of a 400 kHz bus and 42 % of a 1 MHz
one).

Keyword options of :func:`drivers.open_device`: ``bus`` (an SMBus-like
object to use instead of opening BUS), ``clock`` (seconds, default
:func:`time.monotonic`) and ``sleep`` (default :func:`time.sleep`) -- the
fake bus's :class:`~drivers.fake_bmx160.FakeClock` can drive both (the
``fake`` bus then spends its bus time on that clock too).

Stream produced: a device info packet at start, every 5 s and on request
(host command 0x90; 0x91 sets the output data rate, refused -- the rate
stays -- when it does not fit the bus), an IMU packet per sample of each
sensor (``sensortime``: the sample's own SENSORTIME, from the FIFO's
sensortime frame; ``t_us``: the host time of the sample, i.e. the time of
the read less the SENSORTIME elapsed since the sample; flags from the frame's
contents, saturation, and the overrun flag on the first sample after samples
were lost), a status packet at start, on change and every second (a sensor
that stops answering sets its "not responding" bit and is retried every
second; samples lost on the device -- FIFO overflow, or burst reads that
missed samples -- set the "sample queue overflow" bit at once, until a
second passes without loss).  Losses are counted (:attr:`I2cDevice.stats`)
and logged, at most every 5 s.  Temperature is read once a second per
sensor.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

import numpy as np

from cpe_service.errors import DeviceError

from . import protocol as P
from .bmx160 import BMX160, FifoBlock, frame_layout
from .bus_budget import MAX_KHZ, ODR_CHOICES_HZ, BusPlan, choose_plan, plan_burst, plan_fifo
from .device import Device

__all__ = ["I2cDevice", "I2cOptions", "parse_i2c_url", "check_i2c_url"]

log = logging.getLogger(__name__)

ACCEL_G_TO_CODE = {2: 0x03, 4: 0x05, 8: 0x08, 16: 0x0C}
GYRO_DPS_TO_CODE = {2000: 0, 1000: 1, 500: 2, 250: 3, 125: 4}
DEVICE_INFO_INTERVAL_S = 5.0
STATUS_INTERVAL_S = 1.0
TEMPERATURE_INTERVAL_S = 1.0
RETRY_INTERVAL_S = 1.0
LOSS_LOG_INTERVAL_S = 5.0
QUEUE_LIMIT_BYTES = 4 << 20  # packets waiting for a reader (~36 s at 2 x 1600 Hz), then the oldest go
FW_VERSION = 0x0100  # "firmware" 1.0: this host-side encoder
_OPTIONS = ("addr", "odr", "khz", "mode", "data", "poll_ms", "budget", "accel_range", "gyro_range", "foc", "serial",
            "reader")
_READERS = ("process", "thread")
_MODES = ("auto", "fifo", "burst")
_DATA = {"accel,gyro": (True, True), "gyro,accel": (True, True), "accel": (True, False), "gyro": (False, True)}
_MASK24 = 0xFFFFFF
_HALF24 = 0x800000
_ZERO6 = bytes(6)
_SATURATED = frozenset((b"\xff\x7f", b"\x00\x80"))  # int16 32767 and -32768, little-endian


@dataclass(frozen=True)
class I2cOptions:
    """A parsed ``i2c://`` URL (module docstring); ranges as register codes."""

    bus: str
    addr: tuple[int, ...]
    odr: float
    accel_range: int
    gyro_range: int
    foc: bool
    serial: str
    khz: int
    mode: str
    accel: bool
    gyro: bool
    poll_ms: float | None
    budget: str = "refuse"
    reader: str = "process"

    def plan(self, url: str, odr: float | None = None) -> BusPlan:
        """The bus plan at ``odr`` (default: the URL's), or DeviceError naming
        what fits (with ``budget=warn``: logged, and the plan used anyway)."""
        args = (self.mode, self.khz, self.odr if odr is None else odr, len(self.addr), self.accel, self.gyro,
                None if self.poll_ms is None else self.poll_ms / 1000.0)
        try:
            return choose_plan(*args, what=url)
        except DeviceError as exc:
            if self.budget != "warn" or not 1 <= self.khz <= MAX_KHZ:
                raise
            log.warning("%s (budget=warn: running anyway; samples will be lost and reported)", exc)
            return (plan_burst(*args[1:6]) if self.mode == "burst" else plan_fifo(*args[1:]))


def parse_i2c_url(url: str) -> I2cOptions:
    """``i2c://BUS?...`` -> :class:`I2cOptions`; DeviceError saying what is wrong."""
    if not url.startswith("i2c://"):
        raise DeviceError(f"{url!r}: expected i2c://BUS[?addr=0x68,0x69&odr=200&khz=400&...]")
    rest = url[len("i2c://") :]
    bus, _, query = rest.partition("?")
    if not bus or not (bus.isdigit() or bus == "fake"):
        raise DeviceError(f"{url!r}: BUS must be a bus number (1 for /dev/i2c-1) or 'fake', got {bus!r}")
    params = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    unknown = set(params) - set(_OPTIONS)
    if unknown:
        raise DeviceError(f"{url!r}: unknown option(s) {', '.join(sorted(unknown))}; accepted: {', '.join(_OPTIONS)}")
    try:
        addrs = tuple(int(a, 0) for a in params.get("addr", "0x68,0x69").split(",") if a.strip())
        odr = float(params.get("odr", "200"))
        khz = int(params.get("khz", "400"))
        accel_g = int(params.get("accel_range", "4"))
        gyro_dps = int(params.get("gyro_range", "250"))
        poll_ms = float(params["poll_ms"]) if "poll_ms" in params else None
    except ValueError as exc:
        raise DeviceError(f"{url!r}: {exc}") from exc
    if not 1 <= len(addrs) <= 2 or len(set(addrs)) != len(addrs) or any(not 0x03 <= a <= 0x77 for a in addrs):
        raise DeviceError(f"{url!r}: addr must list one or two distinct 7-bit addresses (e.g. 0x68,0x69)")
    if odr not in ODR_CHOICES_HZ:
        raise DeviceError(f"{url!r}: odr {odr:g} Hz is not one of {', '.join(f'{r:g}' for r in ODR_CHOICES_HZ)}")
    if accel_g not in ACCEL_G_TO_CODE:
        raise DeviceError(f"{url!r}: accel_range must be one of 2, 4, 8, 16 (g), got {accel_g}")
    if gyro_dps not in GYRO_DPS_TO_CODE:
        raise DeviceError(f"{url!r}: gyro_range must be one of 125, 250, 500, 1000, 2000 (deg/s), got {gyro_dps}")
    mode = params.get("mode", "auto").lower()
    if mode not in _MODES:
        raise DeviceError(f"{url!r}: mode must be one of {', '.join(_MODES)}, got {mode!r}")
    data = params.get("data", "accel,gyro").lower().replace(" ", "")
    if data not in _DATA:
        raise DeviceError(f"{url!r}: data must be accel,gyro (default), accel or gyro, got {data!r}")
    if poll_ms is not None and (mode == "burst" or not 0.5 <= poll_ms <= 100.0):
        raise DeviceError(f"{url!r}: poll_ms is the FIFO read period, 0.5 .. 100 ms (burst mode reads at "
                          f"twice the output data rate), got {poll_ms:g} with mode={mode}")
    budget = params.get("budget", "refuse").lower()
    if budget not in ("refuse", "warn"):
        raise DeviceError(f"{url!r}: budget must be refuse (default) or warn, got {budget!r}")
    foc = params.get("foc", "0").lower()
    if foc not in ("0", "1", "true", "false"):
        raise DeviceError(f"{url!r}: foc must be 0 or 1, got {foc!r}")
    serial = params.get("serial", f"I2C-{bus}")
    if len(serial.encode("ascii", "replace")) > 16:
        raise DeviceError(f"{url!r}: serial must be at most 16 ASCII characters")
    reader = params.get("reader", "process").lower()
    if reader not in _READERS:
        raise DeviceError(f"{url!r}: reader must be process (default) or thread, got {reader!r}")
    accel, gyro = _DATA[data]
    return I2cOptions(bus, addrs, odr, ACCEL_G_TO_CODE[accel_g], GYRO_DPS_TO_CODE[gyro_dps], foc in ("1", "true"),
                      serial, khz, mode, accel, gyro, poll_ms, budget, reader)


def open_i2c(url: str, **options: Any) -> Device:
    """The ``i2c://`` transport of :func:`drivers.open_device`: a reader process
    (:class:`drivers.i2c_process.I2cProcessDevice`) on the real clock unless the URL
    says ``reader=thread``; :class:`I2cDevice` in this process otherwise, and
    whenever a ``bus``, ``clock``, ``sleep`` or ``thread`` option is given."""
    opts = parse_i2c_url(url)
    if opts.reader == "process" and not set(options) - {"baudrate"}:
        from .i2c_process import I2cProcessDevice

        return I2cProcessDevice(url)
    return I2cDevice(url, **options)


def check_i2c_url(url: str) -> BusPlan:
    """Parse ``url`` and plan its bus use without opening anything: the plan,
    or DeviceError (bad URL, or a configuration that does not fit the bus)."""
    return parse_i2c_url(url).plan(url)


def _signed24(d: int | np.ndarray) -> Any:
    """A SENSORTIME difference as the signed shortest step across the wrap."""
    return ((d + _HALF24) & _MASK24) - _HALF24


class _Timeline:
    """One sensor's samples on its SENSORTIME grid (one sample every
    ``ticks`` = 25600 / ODR): which SENSORTIME each frame of a read has,
    their host times, and how many samples were lost.

    Through the FIFO (``fifo=True``) frames follow on from the last one read:
    the FIFO drops frames only on overflow, and then says how many in a skip
    frame, so continuity plus the skip counts is exact.  SENSORTIME places
    the first read; it also settles the count when a skip frame saturates at
    255, and re-anchors when continuity and the chip disagree by more than a
    period (a chip reset): ``exact`` is a SENSORTIME whose grid point at or
    before is the newest frame (the FIFO's sensortime frame; a burst's
    SENSORTIME), ``bound`` one whose grid point the newest frame is at or
    after (SENSORTIME read with FIFO_LENGTH before the frames were read).
    When the skip count saturates and the read ended without a sensortime
    frame, the transport reads FIFO_LENGTH and SENSORTIME once more: the
    frames left and the time place the newest frame read (if the FIFO
    overflowed yet again meanwhile, the count is a lower bound).  Burst reads (``fifo=False``) place every sample by its
    SENSORTIME; a gap is samples missed.

    Host time: ``anchor`` = (SENSORTIME, host us) read together; a sample
    ``d`` ticks before it was taken 39.0625 us * d before (re-anchored at
    every read, so the chip's clock error does not accumulate); per sensor
    the host times never go back."""

    def __init__(self, odr_hz: float, fifo: bool) -> None:
        self.ticks = max(1, int(round(25600.0 / odr_hz)))
        self.fifo = fifo
        self.next_st: int | None = None
        self._anchor: tuple[int, float] | None = None  # (SENSORTIME, host us)
        self._last_us = -math.inf

    def _gap(self, first: int) -> int:
        assert self.next_st is not None
        return int(round(_signed24(first - self.next_st) / self.ticks))

    def place(self, k: int, skipped: int, exact: int | None, bound: int | None,
              anchor: tuple[int, float]) -> tuple[np.ndarray, np.ndarray, int]:
        """(SENSORTIME (k,), host time us (k,), samples lost before them)."""
        ticks = self.ticks
        self._anchor = anchor
        if k == 0:  # control frames only: the skip frame's count is all there is to place
            if skipped and self.next_st is not None:
                self.next_st = (self.next_st + skipped * ticks) & _MASK24
            return np.zeros(0, np.int64), np.zeros(0), skipped
        from_exact = None if exact is None else (exact - exact % ticks - (k - 1) * ticks) & _MASK24
        from_bound = None if bound is None else (bound - bound % ticks - (k - 1) * ticks) & _MASK24
        lost = skipped
        if self.next_st is None or not self.fifo:
            first = from_exact if from_exact is not None else from_bound
            if first is None:
                raise DeviceError("BMX160: samples before any SENSORTIME to place them by")
            if self.next_st is not None:
                lost = max(0, self._gap(first))
        elif skipped < 255:
            first = (self.next_st + skipped * ticks) & _MASK24
            if from_exact is not None and abs(_signed24(from_exact - first)) > ticks:
                log.debug("FIFO continuity and SENSORTIME disagree by %d ticks: re-anchored",
                          _signed24(from_exact - first))
                lost = max(0, self._gap(from_exact))
                first = from_exact
        else:  # the skip frame saturated: SENSORTIME says how many
            first = from_exact
            if first is None:
                cont = (self.next_st + skipped * ticks) & _MASK24
                first = cont if from_bound is None or _signed24(from_bound - cont) < 0 else from_bound
            lost = max(skipped, self._gap(first))
        steps = np.arange(k, dtype=np.int64)
        st = (first + ticks * steps) & _MASK24
        self.next_st = (first + ticks * k) & _MASK24
        a_st, a_us = anchor
        # samples are one period apart: their host times too (never before the last one given)
        t0 = a_us + _signed24(first - a_st) * P.SENSORTIME_US_PER_LSB
        t = np.maximum(t0 + (ticks * P.SENSORTIME_US_PER_LSB) * steps, self._last_us)
        self._last_us = float(t[-1])
        return st, t, lost


class _Sensor:
    """Per-sensor reading state."""

    def __init__(self, index: int, chip: BMX160, odr_hz: float) -> None:
        self.index = index
        self.chip = chip
        self.ok = True
        self.timeline = _Timeline(odr_hz, fifo=True)
        self.temp_raw = 0
        self.next_temp = 0.0
        self.next_retry = 0.0


def _bus_clock_khz(bus: str) -> int | None:
    """The bus clock the device tree gives /dev/i2c-BUS (kHz), if it says."""
    path = Path(f"/sys/bus/i2c/devices/i2c-{bus}/of_node/clock-frequency")
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    return int.from_bytes(raw[:4], "big") // 1000 if len(raw) >= 4 else None


class I2cDevice(Device):
    """BMX160s on an I2C bus as a CPE protocol byte stream (module docstring).

    ``plan``: the :class:`~drivers.bus_budget.BusPlan` in use; ``stats``:
    ``samples``, ``lost`` and ``loss_events`` per sensor, ``reads`` (FIFO or
    burst reads that returned data), ``bytes_read``, ``cut_bytes`` (bytes of
    frames cut by a read's end, repeated by the next), ``queue_dropped_bytes``
    (packets dropped because nobody read them for ~36 s).

    On the real clock a reader thread polls the bus on the plan's schedule
    and queues the packets, so the FIFOs are drained however long the caller
    takes between reads (as a serial port's kernel buffer does)."""

    def __init__(
        self,
        url: str,
        bus: Any = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        baudrate: int | None = None,
        thread: bool | None = None,
    ) -> None:
        """``thread``: poll on a reader thread of its own (default: on the
        real clock, yes -- the FIFOs hold 49 ms at 2 x 1600 Hz and the caller
        may be busy longer; with a ``clock`` of the caller's, no: simulated
        time moves only when the caller reads, so reads poll).
        ``baudrate`` is ignored (accepted so callers can pass serial options
        to any URL)."""
        super().__init__(url)
        self.options = opts = parse_i2c_url(url)
        self.plan = opts.plan(url)  # refused here, before the bus is touched
        self._clock = clock
        self._sleep = sleep
        self._owns_bus = bus is None
        if bus is None:
            bus = self._open_bus(opts, clock, sleep)
        self.bus = bus
        self.odr_hz = opts.odr
        self.serial = opts.serial
        self.stats: dict[str, Any] = {"samples": [0] * len(opts.addr), "lost": [0] * len(opts.addr),
                                      "loss_events": [0] * len(opts.addr), "reads": 0, "bytes_read": 0,
                                      "cut_bytes": 0, "queue_dropped_bytes": 0}
        self._seq = 0
        self._decoder = P.Decoder()  # host commands written to us
        self.sensors = [_Sensor(i, BMX160(bus, a, opts.bus, sleep=sleep), opts.odr) for i, a in enumerate(opts.addr)]
        try:
            for s in self.sensors:
                self._start_chip(s)
                if opts.foc:
                    s.chip.fast_offset_compensation((0, 0, 1), gyro=opts.gyro)
            for s in self.sensors:  # flushed together: none filled up while the others started
                self._start_fifo(s)
        except DeviceError:
            self._close_internal()
            raise
        self._t0 = clock()
        self._error_bits = 0
        self._lost_since_status = 0
        self._lost_unlogged = 0
        self._next_loss_log = 0.0
        self._out = bytearray()
        self._emit_device_info()
        self._emit_status()
        now = clock()
        self._next_info = now + DEVICE_INFO_INTERVAL_S
        self._next_status = now + STATUS_INTERVAL_S
        self._next_poll = now
        self._io = threading.Lock()  # the bus, the chips and the packet buffer
        self._cond = threading.Condition()
        self._chunks: collections.deque[bytes] = collections.deque()
        self._queued = 0
        self._failure: BaseException | None = None
        self._halt = threading.Event()
        self._next_queue_log = 0.0
        self._thread: threading.Thread | None = None
        if (clock is time.monotonic) if thread is None else thread:
            self._thread = threading.Thread(target=self._reader, name=f"cpe-i2c-{opts.bus}", daemon=True)
            self._thread.start()

    @staticmethod
    def _open_bus(opts: I2cOptions, clock: Callable[[], float], sleep: Callable[[float], None]) -> Any:
        if opts.bus == "fake":
            from .fake_bmx160 import demo_bus

            return demo_bus(clock, khz=opts.khz, wait=sleep)
        said = _bus_clock_khz(opts.bus)
        if said is not None and said != opts.khz:
            log.warning("/dev/i2c-%s runs at %d kHz per the device tree, but the URL plans with khz=%d: "
                        "samples will be lost if the bus is slower than planned; set khz=%d", opts.bus, said,
                        opts.khz, said)
        try:
            import smbus2
        except ImportError as exc:
            raise DeviceError("i2c:// needs smbus2: pip install 'cpe[i2c]'") from exc
        try:
            return smbus2.SMBus(int(opts.bus))
        except OSError as exc:
            raise DeviceError(f"cannot open I2C bus {opts.bus} (/dev/i2c-{opts.bus}): {exc}") from exc

    def _start_chip(self, s: _Sensor) -> None:
        o = self.options
        s.chip.start(self.odr_hz, o.accel_range, o.gyro_range, accel=o.accel, gyro=o.gyro)

    def _start_sensor(self, s: _Sensor) -> None:
        """A sensor (back) on line: the chip started, its FIFO flushed."""
        self._start_chip(s)
        self._start_fifo(s)

    def _start_fifo(self, s: _Sensor) -> None:
        """FIFO on and flushed (FIFO plans), the sample timeline restarted."""
        if self.plan.mode == "fifo":
            wm = int(self.plan.poll_s * self.odr_hz) * self.plan.frame_bytes
            s.chip.enable_fifo(self.options.accel, self.options.gyro, sensortime=True, watermark_bytes=min(wm, 1024))
        s.timeline = _Timeline(self.odr_hz, fifo=self.plan.mode == "fifo")

    # -- packet production -----------------------------------------------------
    def _host_us(self, now: float) -> float:
        return (now - self._t0) * 1e6

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq += 1
        return seq

    def _emit_device_info(self) -> None:
        o = self.options
        chips = [s.chip.chip_id or 0 for s in self.sensors] + [0]
        self._out += P.encode_device_info(
            self._next_seq(), int(self._host_us(self._clock())), fw_version=FW_VERSION, serial=self.serial,
            accel_range=o.accel_range, gyro_range=o.gyro_range, odr_mhz=int(round(self.odr_hz * 1000)),
            chip_id_s0=chips[0], chip_id_s1=chips[1], encoder_ticks_per_m=0,
        )

    def _emit_status(self) -> None:
        self._out += P.encode_status(self._next_seq(), int(self._host_us(self._clock())), self._error_bits)

    def _set_bits(self, bit: int, on: bool) -> None:
        bits = (self._error_bits & ~bit) | (bit if on else 0)
        if bits != self._error_bits:
            self._error_bits = bits
            self._emit_status()

    def _set_sensor_ok(self, s: _Sensor, ok: bool, why: str = "") -> None:
        if ok == s.ok:
            return
        s.ok = ok
        if ok:
            log.warning("sensor %d (%s) answers again", s.index, s.chip.name)
        else:
            log.warning("sensor %d not responding: %s", s.index, why)
        self._set_bits(P.STATUS_S0_NOT_RESPONDING if s.index == 0 else P.STATUS_S1_NOT_RESPONDING, not ok)

    def _emit_frames(self, s: _Sensor, block: FifoBlock, st: np.ndarray, t_us: np.ndarray, lost: int) -> None:
        """IMU packets straight from the FIFO frames' bytes (no unpacking:
        the frames hold the data as the packets do, int16 little-endian)."""
        if lost:
            self._report_loss(s, lost)
        k = len(block)
        if not k:
            return
        st_list, t_list = st.tolist(), np.rint(t_us).astype(np.int64).tolist()
        encode, out, sensor, temp, seq = P.encode_imu_le, self._out, s.index, s.temp_raw, self._seq
        i = 0
        for header, raw in block.runs:
            size, g, a = frame_layout(header)
            flags0 = (P.FLAG_ACCEL_VALID if a is not None else 0) | (P.FLAG_GYRO_VALID if g is not None else 0)
            for j in range(0, len(raw), size):
                acc = raw[j + a : j + a + 6] if a is not None else _ZERO6
                flags = flags0
                if a is not None and (acc[0:2] in _SATURATED or acc[2:4] in _SATURATED or acc[4:6] in _SATURATED):
                    flags |= P.FLAG_ACCEL_SATURATED
                if i == 0 and lost:
                    flags |= P.FLAG_OVERRUN
                gyr = raw[j + g : j + g + 6] if g is not None else _ZERO6
                out += encode(seq + i, t_list[i], sensor, flags, acc, gyr, temp, st_list[i])
                i += 1
        self._seq += k
        self.stats["samples"][s.index] += k

    def _emit(self, s: _Sensor, accel: np.ndarray, gyro: np.ndarray, has_a: np.ndarray, has_g: np.ndarray,
              st: np.ndarray, t_us: np.ndarray, lost: int) -> None:
        """IMU packets for k samples of sensor ``s`` (arrays over k)."""
        k = int(has_a.shape[0])
        if lost:
            self._report_loss(s, lost)
        if not k:
            return
        flags = has_a * P.FLAG_ACCEL_VALID + has_g * P.FLAG_GYRO_VALID
        flags = flags + (has_a & ((accel == 32767) | (accel == -32768)).any(axis=1)) * P.FLAG_ACCEL_SATURATED
        if lost:
            flags[0] |= P.FLAG_OVERRUN
        seq = np.arange(self._seq, self._seq + k)
        self._seq += k
        self._out += P.encode_imu_batch(seq, np.round(t_us).astype(np.int64), s.index, flags, accel, gyro,
                                        s.temp_raw, st)
        self.stats["samples"][s.index] += k

    def _report_loss(self, s: _Sensor, lost: int) -> None:
        self.stats["lost"][s.index] += lost
        self.stats["loss_events"][s.index] += 1
        self._lost_since_status += lost
        self._lost_unlogged += lost
        self._set_bits(P.STATUS_QUEUE_OVERFLOW, True)
        now = self._clock()
        if now >= self._next_loss_log:
            self._next_loss_log = now + LOSS_LOG_INTERVAL_S
            log.warning("%d samples lost on the device since the last report (sensor %d, %s mode: the reader "
                        "fell behind; totals per sensor %s)", self._lost_unlogged, s.index, self.plan.mode,
                        self.stats["lost"])
            self._lost_unlogged = 0

    # -- reading -----------------------------------------------------------------
    def _read_fifo(self, s: _Sensor) -> None:
        length, st = s.chip.fifo_status()
        anchor = (st, self._host_us(self._clock()))
        if length == 0:
            return
        block = s.chip.read_fifo(length)
        self.stats["reads"] += 1
        self.stats["bytes_read"] += block.bytes_read
        self.stats["cut_bytes"] += block.cut_bytes
        exact = block.sensortime
        if exact is not None:  # the FIFO's own sensortime frame: the time of its last frame's read
            anchor = (exact, self._host_us(self._clock()))
        elif block.skipped >= 255 and len(block):
            # the skip count saturated and frames arrived meanwhile: what is left in the FIFO now,
            # and SENSORTIME, place the newest frame read (unless the FIFO overflowed again)
            left, now_st = s.chip.fifo_status()
            anchor = (now_st, self._host_us(self._clock()))
            f = self.plan.frame_bytes
            if left % f == 0:
                t = s.timeline.ticks
                exact = (now_st - now_st % t - (left // f) * t) & _MASK24
        sts, t_us, lost = s.timeline.place(len(block), block.skipped, exact, st, anchor)
        self._emit_frames(s, block, sts, t_us, lost)

    def _read_burst(self, s: _Sensor) -> None:
        o = self.options
        r = s.chip.read(gyro=o.gyro)
        anchor = (r.sensortime, self._host_us(self._clock()))
        a, g = r.accel_ready and o.accel, r.gyro_ready and o.gyro
        if not (a or g):
            return
        self.stats["reads"] += 1
        self.stats["bytes_read"] += 16 if o.gyro else 10
        sts, t_us, lost = s.timeline.place(1, 0, r.sensortime, None, anchor)
        self._emit(s, np.array([r.accel_raw]), np.array([r.gyro_raw]), np.array([a]), np.array([g]), sts, t_us, lost)

    def _poll(self) -> None:
        now = self._clock()
        for s in self.sensors:
            if not s.ok and now < s.next_retry:
                continue
            try:
                if not s.ok:
                    self._start_sensor(s)
                if now >= s.next_temp:
                    s.temp_raw = s.chip.read_temperature_raw()
                    s.next_temp = now + TEMPERATURE_INTERVAL_S
                if self.plan.mode == "fifo":
                    self._read_fifo(s)
                else:
                    self._read_burst(s)
            except DeviceError as exc:
                s.next_retry = now + RETRY_INTERVAL_S
                self._set_sensor_ok(s, False, str(exc))
                continue
            self._set_sensor_ok(s, True)
        now = self._clock()
        if now >= self._next_status:
            self._next_status = now + STATUS_INTERVAL_S
            if self._lost_since_status == 0:
                self._error_bits &= ~P.STATUS_QUEUE_OVERFLOW
            self._lost_since_status = 0
            self._emit_status()
        if now >= self._next_info:
            self._next_info = now + DEVICE_INFO_INTERVAL_S
            self._emit_device_info()

    # -- Device seam -------------------------------------------------------------
    def _due(self) -> bytes:
        """Poll if due (the next poll one period after the last, or at once
        when late); the packets produced so far."""
        if self._clock() >= self._next_poll:
            self._poll()
            self._next_poll = max(self._next_poll + self.plan.poll_s, self._clock())
        data = bytes(self._out)
        self._out.clear()
        return data

    def _read_internal(self, timeout: float | None) -> bytes:
        if self._thread is not None:
            return self._take(timeout)
        start = self._clock()
        while True:  # polling in the caller's thread, on the caller's clock
            data = self._due()
            if data:
                return data
            now = self._clock()
            if timeout is not None and now - start >= timeout:
                return b""
            until = self._next_poll if timeout is None else min(self._next_poll, start + timeout)
            self._sleep(max(0.0, until - now))

    # the reader thread (real time): it keeps the FIFOs drained whatever the caller does
    # between reads, as a serial port's kernel buffer does
    def _reader(self) -> None:
        try:
            while not self._halt.is_set():
                with self._io:
                    data = self._due()
                    wait = self._next_poll - self._clock()
                if data:
                    self._queue(data)
                if wait > 0:
                    self._halt.wait(wait)
        except Exception as exc:  # the thread's end: the caller's next read raises it
            with self._cond:
                self._failure = exc
                self._cond.notify_all()

    def _queue(self, data: bytes) -> None:
        with self._cond:
            self._chunks.append(data)
            self._queued += len(data)
            while self._queued > QUEUE_LIMIT_BYTES and len(self._chunks) > 1:  # nobody reads: drop the oldest
                old = self._chunks.popleft()
                self._queued -= len(old)
                self.stats["queue_dropped_bytes"] += len(old)
                if self._clock() >= self._next_queue_log:
                    self._next_queue_log = self._clock() + LOSS_LOG_INTERVAL_S
                    log.warning("nobody reads %s: %d bytes of packets dropped so far (the decoder counts the "
                                "lost packets by seq)", self.url, self.stats["queue_dropped_bytes"])
            self._cond.notify_all()

    def _take(self, timeout: float | None) -> bytes:
        with self._cond:
            if not self._chunks and self._failure is None and timeout != 0:
                self._cond.wait_for(lambda: self._chunks or self._failure is not None, timeout)
            if self._failure is not None:
                raise DeviceError(f"{self.url}: the I2C reader stopped: {self._failure}") from self._failure
            data = b"".join(self._chunks)
            self._chunks.clear()
            self._queued = 0
            return data

    def _write_internal(self, data: bytes) -> None:
        with self._io:
            for rec in self._decoder.feed(data):
                if isinstance(rec, P.RequestInfo):
                    self._emit_device_info()
                elif isinstance(rec, P.SetOdr):
                    self._set_odr(rec.odr_mhz / 1000.0)

    def _set_odr(self, odr: float) -> None:
        """Host command 0x91: a new rate if it is a BMX160 rate that fits the bus."""
        if odr not in ODR_CHOICES_HZ:
            log.warning("set ODR %.3f Hz refused: not one of %s Hz", odr, ", ".join(f"{r:g}" for r in ODR_CHOICES_HZ))
            return
        try:
            plan = self.options.plan(self.url, odr)
        except DeviceError as exc:
            log.warning("set ODR %.3f Hz refused: %s", odr, exc)
            return
        o = self.options
        try:
            for s in self.sensors:
                s.chip.configure(odr, o.accel_range, o.gyro_range)
        except DeviceError as exc:
            log.warning("set ODR %.3f Hz failed, back to %g Hz: %s", odr, self.odr_hz, exc)
            odr, plan = self.odr_hz, self.plan
            for s in self.sensors:
                s.chip.configure(odr, o.accel_range, o.gyro_range)
        self.odr_hz, self.plan = odr, plan
        for s in self.sensors:
            self._start_fifo(s)
        self._emit_device_info()

    def _close_internal(self) -> None:
        thread = getattr(self, "_thread", None)
        if thread is not None:
            self._halt.set()
            thread.join(timeout=5.0)
        if self._owns_bus:
            try:
                self.bus.close()
            except OSError as exc:
                log.debug("closing I2C bus: %s", exc)
