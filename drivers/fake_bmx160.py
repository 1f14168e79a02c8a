"""A register-level fake BMX160 and an SMBus holding one or more of them
(like python-can's virtual bus): what :mod:`drivers.bmx160` is tested
against, and the ``i2c://fake`` demo backend.

:class:`FakeBMX160` models what the driver relies on: CHIP_ID 0xD8, register
defaults after power-on / soft reset (accel and gyro suspended, ACC_CONF
0x28, ACC_RANGE 0x03, GYR_CONF 0x28, GYR_RANGE 0x00), power modes through
CMD with start-up times (accel 3.8 ms, gyro 80 ms) shown in PMU_STATUS, data
sampled at the configured output data rate from a physical state you set
(``accel_mps2``, ``gyro_rads`` in the sensor frame, ``temp_c``, plus
``accel_bias_mps2``/``gyro_bias_rads``), scaled by the range registers and
saturated at int16, data-ready bits in STATUS set at each new sample and
cleared when the data registers are read, SENSORTIME counting at 25.6 kHz
(39.0625 us) and wrapping at 2^24, TEMPERATURE (0x8000 while both are
suspended), fast offset compensation (CMD 0x03 with FOC_CONF, 250 ms, then
STATUS foc_rdy and the OFFSET registers; applied when enabled in 0x77), and
the FIFO (FIFO_CONFIG_1 0x47; header mode frames 0x84/0x88/0x8C, headerless
data otherwise; one frame per output data period; 1024 bytes, the oldest
frames dropped on overflow and reported by a skip frame 0x40; a sensortime
frame 0x44 when read to empty with fifo_time_en; 0x80 when over-read;
FIFO_LENGTH 0x22-0x23; CMD 0xB0 flushes).

Time comes from ``clock`` (seconds): :func:`time.monotonic` or a
:class:`FakeClock` you advance (pass ``clock.sleep`` to the driver).

A burst read returns the registers as they were when it started (the chip
shadows data during a burst): STATUS at the end of a 0x0C..0x1B burst still
shows whether the data in it was new.

:class:`FakeSMBus` answers ``read_byte_data``, ``write_byte_data``,
``read_i2c_block_data``, ``write_i2c_block_data`` (max 32 bytes, as smbus2)
and raises ``OSError(EREMOTEIO)`` for an address where nothing answers, as a
real bus does.
"""

from __future__ import annotations

import collections
import errno
import math
import time
from collections.abc import Callable

from .bmx160 import (
    FIFO_CAPACITY, REG_FIFO_CONFIG_1, REG_FIFO_DATA, REG_FIFO_LENGTH,
    ACCEL_OFFSET_G_PER_LSB, CHIP_ID_BMX160, GYRO_OFFSET_DPS_PER_LSB, REG_ACC_CONF, REG_ACC_RANGE, REG_CHIP_ID,
    REG_CMD, REG_DATA_ACCEL, REG_DATA_GYRO, REG_FOC_CONF, REG_GYR_CONF, REG_GYR_RANGE, REG_OFFSET,
    REG_OFFSET_EN, REG_PMU_STATUS, REG_SENSORTIME, REG_STATUS, REG_TEMPERATURE, STATUS_DRDY_ACC,
    STATUS_DRDY_GYR, STATUS_FOC_RDY, odr_from_code,
)
from .protocol import ACCEL_RANGE_LSB_PER_G, GYRO_RANGE_LSB_PER_DPS, G

__all__ = ["FakeBMX160", "FakeSMBus", "FakeClock", "demo_bus"]

SENSORTIME_HZ = 25600.0
FOC_DURATION_S = 0.25
_STARTUP_S = {0x11: 0.0038, 0x12: 0.0038, 0x15: 0.080, 0x17: 0.010, 0x19: 0.0005, 0x1A: 0.0005}


class FakeClock:
    """A clock you control: ``clock()`` is the time in seconds;
    ``clock.sleep(dt)`` / ``advance(dt)`` moves it on."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += max(0.0, dt)

    sleep = advance


def _le16(v: int) -> tuple[int, int]:
    v &= 0xFFFF
    return v & 0xFF, v >> 8


def _sat16(x: float) -> int:
    return int(max(-32768, min(32767, round(x))))


class FakeBMX160:
    """One simulated BMX160 (see the module docstring)."""

    def __init__(
        self,
        clock: Callable[[], float] = time.monotonic,
        accel_mps2: tuple[float, float, float] = (0.0, 0.0, G),
        gyro_rads: tuple[float, float, float] = (0.0, 0.0, 0.0),
        temp_c: float = 25.0,
        chip_id: int = CHIP_ID_BMX160,
    ) -> None:
        self.clock = clock
        self.accel_mps2 = tuple(accel_mps2)
        self.gyro_rads = tuple(gyro_rads)
        self.accel_bias_mps2 = (0.0, 0.0, 0.0)
        self.gyro_bias_rads = (0.0, 0.0, 0.0)
        self.temp_c = temp_c
        self.chip_id = chip_id
        self._epoch = clock()
        self.power_on_reset()

    # -- state -------------------------------------------------------------
    def power_on_reset(self) -> None:
        """Registers to their power-on defaults; accel, gyro, mag suspended."""
        self.regs = bytearray(128)
        self.regs[REG_CHIP_ID] = self.chip_id
        self.regs[REG_ACC_CONF] = 0x28
        self.regs[REG_ACC_RANGE] = 0x03
        self.regs[REG_GYR_CONF] = 0x28
        self.regs[REG_GYR_RANGE] = 0x00
        self._pmu = [0, 0, 0]  # accel, gyro, mag_if
        self._pending: list[tuple[float, int, int]] = []  # (due, field, mode)
        self._last_sample = {"acc": None, "gyr": None}
        self._status = 0
        self._foc_due: float | None = None
        self.samples_latched = 0
        self._fifo: collections.deque[bytes] = collections.deque()
        self._fifo_bytes = 0
        self._fifo_head = 0  # bytes of the first frame already read
        self._fifo_dropped = 0
        self._fifo_out = bytearray()  # control frames queued for the reader

    def _update(self) -> None:
        now = self.clock()
        still = []
        for due, field, mode in self._pending:
            if now >= due:
                self._pmu[field] = mode
            else:
                still.append((due, field, mode))
        self._pending = still
        pmu = self._pmu
        self.regs[REG_PMU_STATUS] = (pmu[0] << 4) | (pmu[1] << 2) | pmu[2]
        st = int((now - self._epoch) * SENSORTIME_HZ) & 0xFFFFFF
        self.regs[REG_SENSORTIME : REG_SENSORTIME + 3] = bytes((st & 0xFF, (st >> 8) & 0xFF, st >> 16))
        if self._foc_due is not None and now >= self._foc_due:
            self._finish_foc()
        new = {"acc": 0, "gyr": 0}
        for kind, field, conf_reg, drdy in (("acc", 0, REG_ACC_CONF, STATUS_DRDY_ACC),
                                            ("gyr", 1, REG_GYR_CONF, STATUS_DRDY_GYR)):
            if pmu[field] != 1:  # data only in normal mode
                self._last_sample[kind] = None
                continue
            odr = odr_from_code(self.regs[conf_reg] & 0x0F)
            index = math.floor((now - self._epoch) * odr)
            last = self._last_sample[kind]
            if last != index:
                new[kind] = 1 if last is None else max(0, min(index - last, 1000))
                self._last_sample[kind] = index
                self._latch(kind)
                self._status |= drdy
        self._fifo_push(new["acc"], new["gyr"])
        temp = -0x8000 if pmu[0] != 1 and pmu[1] != 1 else _sat16((self.temp_c - 23.0) * 512.0)
        self.regs[REG_TEMPERATURE], self.regs[REG_TEMPERATURE + 1] = _le16(temp)
        self.regs[REG_STATUS] = self._status

    def _accel_lsb_per_g(self) -> float:
        return ACCEL_RANGE_LSB_PER_G.get(self.regs[REG_ACC_RANGE], 16384.0)

    def _gyro_lsb_per_dps(self) -> float:
        return GYRO_RANGE_LSB_PER_DPS.get(self.regs[REG_GYR_RANGE] & 0x07, 16.4)

    def _offsets(self) -> tuple[list[float], list[float]]:
        """Offsets applied to the output (accel g, gyro deg/s), if enabled."""
        en = self.regs[REG_OFFSET_EN]
        acc = [0.0, 0.0, 0.0]
        gyr = [0.0, 0.0, 0.0]
        if en & 0x40:
            acc = [((v - 256) if v & 0x80 else v) * ACCEL_OFFSET_G_PER_LSB
                   for v in self.regs[REG_OFFSET : REG_OFFSET + 3]]
        if en & 0x80:
            for k in range(3):
                raw = self.regs[REG_OFFSET + 3 + k] | (((en >> (2 * k)) & 3) << 8)
                gyr[k] = ((raw - 1024) if raw & 0x200 else raw) * GYRO_OFFSET_DPS_PER_LSB
        return acc, gyr

    def _measured(self) -> tuple[list[float], list[float]]:
        """Without offsets: accel in g, gyro in deg/s."""
        acc = [(a + b) / G for a, b in zip(self.accel_mps2, self.accel_bias_mps2)]
        gyr = [math.degrees(w + b) for w, b in zip(self.gyro_rads, self.gyro_bias_rads)]
        return acc, gyr

    def _latch(self, kind: str) -> None:
        acc, gyr = self._measured()
        off_a, off_g = self._offsets()
        if kind == "acc":
            lsb = self._accel_lsb_per_g()
            values, base = [(a + o) * lsb for a, o in zip(acc, off_a)], REG_DATA_ACCEL
        else:
            lsb = self._gyro_lsb_per_dps()
            values, base = [(w + o) * lsb for w, o in zip(gyr, off_g)], REG_DATA_GYRO
        for k, v in enumerate(values):
            self.regs[base + 2 * k], self.regs[base + 2 * k + 1] = _le16(_sat16(v))
        self.samples_latched += 1

    def _fifo_push(self, n_acc: int, n_gyr: int) -> None:
        """Append one frame per new sample period (state is constant between
        updates, so the data registers hold every frame's values)."""
        conf = self.regs[REG_FIFO_CONFIG_1]
        acc_on, gyr_on, header = bool(conf & 0x40), bool(conf & 0x80), bool(conf & 0x10)
        count = max(n_acc if acc_on else 0, n_gyr if gyr_on else 0)
        if not count:
            return
        has_acc, has_gyr = acc_on and n_acc > 0, gyr_on and n_gyr > 0
        frame = bytearray()
        if header:
            frame.append(0x80 | (0x08 if has_gyr else 0) | (0x04 if has_acc else 0))
        if has_gyr:
            frame += self.regs[REG_DATA_GYRO : REG_DATA_GYRO + 6]
        if has_acc:
            frame += self.regs[REG_DATA_ACCEL : REG_DATA_ACCEL + 6]
        frame = bytes(frame)
        for _ in range(count):
            self._fifo.append(frame)
            self._fifo_bytes += len(frame)
            while self._fifo_bytes > FIFO_CAPACITY:
                dropped = self._fifo.popleft()
                self._fifo_bytes -= len(dropped) - self._fifo_head
                self._fifo_head = 0
                self._fifo_dropped += 1

    def _fifo_length(self) -> int:
        skip = 2 if self._fifo_dropped and self.regs[REG_FIFO_CONFIG_1] & 0x10 else 0
        return self._fifo_bytes - self._fifo_head + len(self._fifo_out) + skip

    def _fifo_read(self, length: int) -> list[int]:
        out = bytearray()
        conf = self.regs[REG_FIFO_CONFIG_1]
        if self._fifo_dropped and conf & 0x10 and self._fifo_head == 0:
            self._fifo_out[:0] = bytes((0x40, min(255, self._fifo_dropped)))
            self._fifo_dropped = 0
        while len(out) < length:
            if self._fifo_out:
                take = self._fifo_out[: length - len(out)]
                del self._fifo_out[: len(take)]
                out += take
                continue
            if not self._fifo:
                break
            frame = self._fifo[0]
            take = frame[self._fifo_head : self._fifo_head + length - len(out)]
            out += take
            self._fifo_head += len(take)
            if self._fifo_head == len(frame):
                self._fifo.popleft()
                self._fifo_bytes -= len(frame)
                self._fifo_head = 0
                if not self._fifo and conf & 0x12 == 0x12:  # read to empty: sensortime frame
                    self._fifo_out += bytes([0x44]) + bytes(self.regs[REG_SENSORTIME : REG_SENSORTIME + 3])
        out += b"\x80" * (length - len(out))  # over-read
        return list(out)

    def _finish_foc(self) -> None:
        self._foc_due = None
        conf = self.regs[REG_FOC_CONF]
        acc, gyr = self._measured()
        target = {1: 1.0, 2: -1.0, 3: 0.0}
        for k, shift in enumerate((4, 2, 0)):
            code = (conf >> shift) & 3
            if code:
                off = round((target[code] - acc[k]) / ACCEL_OFFSET_G_PER_LSB)
                self.regs[REG_OFFSET + k] = max(-128, min(127, off)) & 0xFF
        if conf & 0x40:
            en = self.regs[REG_OFFSET_EN] & 0xC0
            for k in range(3):
                off = max(-512, min(511, round(-gyr[k] / GYRO_OFFSET_DPS_PER_LSB))) & 0x3FF
                self.regs[REG_OFFSET + 3 + k] = off & 0xFF
                en |= (off >> 8) << (2 * k)
            self.regs[REG_OFFSET_EN] = en
        self._status |= STATUS_FOC_RDY

    def _command(self, cmd: int) -> None:
        now = self.clock()
        if cmd == 0xB6:
            self.power_on_reset()
            return
        if cmd == 0xB0:
            self._fifo.clear()
            self._fifo_bytes = self._fifo_head = self._fifo_dropped = 0
            self._fifo_out.clear()
            return
        if cmd == 0x03:
            self._status &= ~STATUS_FOC_RDY
            self._foc_due = now + FOC_DURATION_S
            return
        modes = {0x10: (0, 0), 0x11: (0, 1), 0x12: (0, 2), 0x14: (1, 0), 0x15: (1, 1), 0x17: (1, 3),
                 0x18: (2, 0), 0x19: (2, 1), 0x1A: (2, 2)}
        if cmd in modes:
            field, mode = modes[cmd]
            self._pending = [p for p in self._pending if p[1] != field]
            self._pending.append((now + _STARTUP_S.get(cmd, 0.0), field, mode))
        # unknown commands: ignored, as by the chip

    # -- register access -------------------------------------------------------
    def read(self, reg: int, length: int = 1) -> list[int]:
        self._update()
        n = self._fifo_length()
        self.regs[REG_FIFO_LENGTH], self.regs[REG_FIFO_LENGTH + 1] = n & 0xFF, (n >> 8) & 0x07
        if reg == REG_FIFO_DATA:  # no auto-increment: a burst drains the FIFO
            return self._fifo_read(length)
        out = [self.regs[(reg + i) & 0x7F] for i in range(length)]
        span = range(reg, reg + length)
        if any(r in span for r in range(REG_DATA_ACCEL, REG_DATA_ACCEL + 6)):
            self._status &= ~STATUS_DRDY_ACC
        if any(r in span for r in range(REG_DATA_GYRO, REG_DATA_GYRO + 6)):
            self._status &= ~STATUS_DRDY_GYR
        self.regs[REG_STATUS] = self._status
        return out

    _READ_ONLY = frozenset(range(0x00, 0x40))

    def write(self, reg: int, values: list[int]) -> None:
        self._update()
        for i, v in enumerate(values):
            r = (reg + i) & 0x7F
            if r == REG_CMD:
                self._command(v & 0xFF)
            elif r not in self._READ_ONLY:
                self.regs[r] = v & 0xFF
        self._update()


class FakeSMBus:
    """An SMBus with fake BMX160s at addresses (``{0x68: FakeBMX160(), ...}``);
    ``bus`` names it.  Remove a device from ``devices`` to unplug it."""

    def __init__(self, devices: dict[int, FakeBMX160] | None = None, bus: int | str = "fake") -> None:
        self.devices = dict(devices or {})
        self.bus = bus
        self.closed = False

    def _device(self, addr: int) -> FakeBMX160:
        if self.closed:
            raise OSError(errno.EBADF, "bus closed")
        try:
            return self.devices[addr]
        except KeyError:
            raise OSError(errno.EREMOTEIO, "Remote I/O error") from None

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self._device(i2c_addr).read(register)[0]

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._device(i2c_addr).write(register, [value])

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]:
        if length > 32:
            raise ValueError("Desired block length over 32 bytes")
        return self._device(i2c_addr).read(register, length)

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int], force: bool | None = None) -> None:
        if len(data) > 32:
            raise ValueError("Data length cannot exceed 32 bytes")
        self._device(i2c_addr).write(register, list(data))

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> "FakeSMBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def demo_bus(clock: Callable[[], float] = time.monotonic) -> FakeSMBus:
    """Two fake BMX160s at rest (0x68: gravity on +z; 0x69: gravity split
    between y and z), a little bias and warm: the ``i2c://fake`` backend."""
    s0 = FakeBMX160(clock, accel_mps2=(0.0, 0.0, G), temp_c=31.0)
    s1 = FakeBMX160(clock, accel_mps2=(0.0, G * math.sin(math.radians(30)), G * math.cos(math.radians(30))),
                    temp_c=31.5)
    s0.gyro_bias_rads = (0.001, -0.0005, 0.0002)
    s1.accel_bias_mps2 = (0.02, -0.01, 0.0)
    return FakeSMBus({0x68: s0, 0x69: s1}, bus="fake")
