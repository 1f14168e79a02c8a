"""The simulated probe's byte stream: IMU, encoder, event, device info and
status packets in the CPE serial protocol, with optional faults.

:class:`StreamGenerator` produces the stream block by block (1 s of device
time each, random draws seeded by ``(seed, block)``), so a capture of any
length, or an endless stream for the virtual device, comes from the same
code.  Packets are ordered by device time and numbered (``seq``) in that
order; faults are applied to the framed bytes afterwards:

* ``drop_rate``: packets lost on the way (a ``seq`` gap);
* ``crc_rate``: one bit flipped inside the packet (a CRC error);
* ``truncate_rate``: the packet cut short;
* ``garbage_rate``: random bytes (and a delimiter) before a packet;
* ``s1_silent``: windows (s) in which sensor 1 does not answer: no S1
  samples, status bit 1 set;
* ``unplugged``: windows (s) in which nothing reaches the host (the device
  keeps counting, so ``seq`` and ``t_us`` jump).

Stream time ``t`` (s) is 0 at the first packet (the power-up device info);
the device clock reads ``t0_s + t``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from cpe_service.contact.geometry import STANDARD_GRAVITY, Pipe, wrap_alpha_deg, wrap_omega_deg
from drivers import protocol as proto

from .encoders import EncoderSpec, EncoderState, encoder_packets
from .kinematics import Trajectory, sensor_motion
from .sensor import SensorSpec, UnitErrors, readings, sample_times, sensortime

BLOCK_S = 1.0
_IMU_FRAME = 36  # COBS(8 + 22 + 4 bytes) + delimiter
_PRIO = {proto.TYPE_DEVICE_INFO: 0, proto.TYPE_STATUS: 1, proto.TYPE_EVENT: 2, proto.TYPE_ENCODER: 3, proto.TYPE_IMU: 4}


@dataclass(frozen=True)
class DeviceSpec:
    """Firmware identity and the device clock at the first packet."""

    serial: str = "CPE-SIM-0001"
    fw_version: int = 0x0102
    t0_s: float = 5.0
    info_period_s: float = 5.0
    status_period_s: float = 1.0
    status_offset_s: float = 0.5
    contact_switch: bool = True  # False: no contact events (a bare IMU board)


@dataclass(frozen=True)
class FaultPlan:
    """Faults injected into the stream (rates per packet, windows in stream s)."""

    drop_rate: float = 0.0
    crc_rate: float = 0.0
    truncate_rate: float = 0.0
    garbage_rate: float = 0.0
    s1_silent: tuple[tuple[float, float], ...] = ()
    unplugged: tuple[tuple[float, float], ...] = ()

    def in_windows(self, windows, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape, dtype=bool)
        for a, b in windows:
            out |= (t >= a) & (t < b)
        return out


class Block(NamedTuple):
    """One generated block: framed packets (in order), their stream times (s),
    and the truth at each sensor-0 sample."""

    frames: list[bytes]
    t_s: np.ndarray
    truth: dict[str, np.ndarray]


@dataclass
class _Imu:
    t: np.ndarray
    sensor: np.ndarray
    flags: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    temp: np.ndarray
    st: np.ndarray

    @staticmethod
    def concat(parts: list["_Imu"]) -> "_Imu":
        return _Imu(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("t", "sensor", "flags", "acc", "gyr", "temp", "st")))

    def take(self, idx) -> "_Imu":
        return _Imu(self.t[idx], self.sensor[idx], self.flags[idx], self.acc[idx], self.gyr[idx], self.temp[idx], self.st[idx])


@dataclass
class StreamGenerator:
    """Generates a scenario's stream block by block.

    Args:
        traj: the probe's motion (trajectory time = stream time, or stream
            time modulo ``period_s`` when looping).
        pipe: the true pipe (its incline sets gravity).
        lever_m: IMU position from M in B (m).
        units: drawn sensor units by sensor number (0, 1).
        events: scenario events ``(t_s, code, value)`` within one period.
        period_s: loop the trajectory and events with this period (None: once).
    """

    traj: Trajectory
    pipe: Pipe
    lever_m: np.ndarray
    units: dict[int, UnitErrors]
    sensor_spec: SensorSpec = field(default_factory=SensorSpec)
    encoder_spec: EncoderSpec | None = field(default_factory=EncoderSpec)
    device: DeviceSpec = field(default_factory=DeviceSpec)
    events: list[tuple[float, int, int]] = field(default_factory=list)
    faults: FaultPlan = field(default_factory=FaultPlan)
    seed: int = 0
    g: float = STANDARD_GRAVITY
    period_s: float | None = None
    wheel_scales: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._block = 0
        self._seq = 0
        self._carry: _Imu | None = None
        self._enc_state = EncoderState()
        self._status_bits: int | None = None
        self._info_requested = False
        #: Faults injected so far: dropped, crc, truncated, garbage, unplugged (packets).
        self.fault_counts = dict.fromkeys(("dropped", "crc", "truncated", "garbage", "unplugged"), 0)
        #: Stream time (s) generated so far.
        self.generated_s = 0.0

    def request_info(self) -> None:
        """Answer a host's request-info command: a device info at the next block's start."""
        self._info_requested = True

    # ------------------------------------------------------------------ helpers
    def _time_of(self, t: np.ndarray) -> np.ndarray:
        if self.period_s is None:
            return t
        return np.mod(t, self.period_s)

    def _rng(self, purpose: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self._block, purpose])

    def _status_at(self, t: np.ndarray) -> np.ndarray:
        bits = np.where(self.faults.in_windows(self.faults.s1_silent, t), proto.STATUS_S1_NOT_RESPONDING, 0)
        return bits.astype(np.int64)

    def _imu(self, sensor: int, ta: float, tb: float) -> tuple[_Imu, dict[str, np.ndarray] | None]:
        unit = self.units[sensor]
        spec = self.sensor_spec
        rng = self._rng(10 + sensor)
        smp = sample_times(unit, spec, ta, tb, rng)
        truth = None
        if sensor == 0:
            tt = self._time_of(smp.t_read_s)
            tr = self.traj.truth(tt)
            omega_deg = wrap_omega_deg(np.degrees(tr["omega_rad"]))
            truth = {
                "t_s": smp.t_read_s,
                "omega_deg": omega_deg,
                "alpha_deg": wrap_alpha_deg(np.degrees(tr["alpha_rad"])),
                "axial_mm": tr["axial_m"] * 1e3,
                "arc_mm": np.radians(omega_deg) * self.pipe.radius_m * 1e3,
                "on_pipe": tr["on_pipe"].astype(bool),
                "on_model": np.asarray(tr.get("on_model", tr["on_pipe"])).astype(bool),
            }
            up = tr.get("up_b")
            if up is None:
                r_pb, _ = self.traj.pose(tt)
                up = np.einsum("...ji,j->...i", r_pb, self.pipe.specific_force_pipe(1.0))
            truth.update(up_x=up[..., 0], up_y=up[..., 1], up_z=up[..., 2])
        if sensor == 1 and self.faults.s1_silent:
            keep = ~self.faults.in_windows(self.faults.s1_silent, smp.t_read_s)
            smp = type(smp)(smp.index[keep], smp.t_ready_s[keep], smp.t_read_s[keep])
        mot = sensor_motion(self.traj, self._time_of(smp.t_ready_s), self.lever_m, self.pipe, self.g)
        acc, gyr, temp, flags = readings(unit, spec, smp.t_ready_s, mot.specific_force_b, mot.rate_b, rng)
        st = sensortime(smp, spec, unit)
        n = smp.index.size
        return _Imu(smp.t_read_s, np.full(n, sensor), flags, acc, gyr, temp, st), truth

    def _others(self, ta: float, tb: float) -> list[tuple[float, int, tuple]]:
        """Non-IMU packets in [ta, tb): (t, type, args)."""
        out: list[tuple[float, int, tuple]] = []
        d = self.device
        k = np.arange(np.ceil(ta / d.info_period_s - 1e-9), np.ceil(tb / d.info_period_s - 1e-9))
        spec = self.sensor_spec
        tpm = self.encoder_spec.ticks_per_m if self.encoder_spec else 0
        info_times = list(k * d.info_period_s)
        if self._info_requested:
            self._info_requested = False
            if not info_times or info_times[0] > ta + 1e-9:
                info_times.insert(0, ta)
        for t in info_times:
            out.append((float(t), proto.TYPE_DEVICE_INFO, (d.fw_version, d.serial, spec.accel_range, spec.gyro_range,
                                                          int(round(spec.odr_hz * 1000)), 0xD8, 0xD8, int(tpm))))
        # Status: periodically and whenever the bits change (checked every 10 ms).
        k = np.arange(int(np.ceil(ta * 100 - 1e-6)), int(np.ceil(tb * 100 - 1e-6)), dtype=np.int64)
        grid = k * 0.01
        bits = self._status_at(grid)
        period = int(round(d.status_period_s * 100))
        periodic = (k - int(round(d.status_offset_s * 100))) % period == 0
        first = self._status_bits if self._status_bits is not None else (int(bits[0]) if bits.size else 0)
        prev = np.concatenate([[first], bits[:-1]])
        send = periodic | (bits != prev)
        for t, b in zip(grid[send], bits[send]):
            out.append((float(t), proto.TYPE_STATUS, (int(b),)))
        if bits.size:
            self._status_bits = int(bits[-1])
        # Scenario events (repeated every period when looping).
        for t0, code, value in self.events:
            if self.period_s is None:
                times = [t0] if ta <= t0 < tb else []
            else:
                n0, n1 = np.ceil((ta - t0) / self.period_s - 1e-12), np.ceil((tb - t0) / self.period_s - 1e-12)
                times = [t0 + n * self.period_s for n in np.arange(n0, n1)]
            out.extend((float(t), proto.TYPE_EVENT, (int(code), int(value))) for t in times)
        enc_spec = self.encoder_spec if self.encoder_spec is not None else EncoderSpec(channels=())
        enc, contact = encoder_packets(self.traj, enc_spec, self.wheel_scales, self._enc_state, ta, tb, self._time_of)
        out.extend((t, proto.TYPE_ENCODER, (ch, c)) for t, ch, c in enc)
        if d.contact_switch:
            out.extend((t, proto.TYPE_EVENT, (proto.EVENT_CONTACT, v)) for t, v in contact)
        return out

    # ------------------------------------------------------------------ blocks
    def next_block(self, t_stop: float | None = None) -> Block:
        """Generate the next block (ending at ``t_stop`` if that is earlier)."""
        ta = self._block * BLOCK_S
        tb = ta + BLOCK_S if t_stop is None else min(ta + BLOCK_S, t_stop)
        parts = [self._carry] if self._carry is not None else []
        truth = None
        for s in sorted(self.units):
            imu, tr = self._imu(s, ta, tb)
            parts.append(imu)
            truth = tr if tr is not None else truth
        imu = _Imu.concat(parts)
        late = imu.t >= tb
        self._carry = imu.take(late) if np.any(late) and (t_stop is None or tb < t_stop) else None
        imu = imu.take(~late)
        others = self._others(ta, tb)
        t_all = np.concatenate([imu.t, np.array([o[0] for o in others], dtype=float)])
        prio = np.concatenate([np.full(imu.t.size, _PRIO[proto.TYPE_IMU]), np.array([_PRIO[o[1]] for o in others], dtype=np.int64)])
        order = np.lexsort((prio, t_all))
        seq = np.empty(order.size, dtype=np.int64)
        seq[order] = self._seq + np.arange(order.size)
        self._seq += order.size
        t_us = np.rint((self.device.t0_s + t_all) * 1e6).astype(np.int64)
        frames: list[bytes] = [b""] * order.size
        n_imu = imu.t.size
        if n_imu:
            blob = proto.encode_imu_batch(seq[:n_imu], t_us[:n_imu], imu.sensor, imu.flags, imu.acc, imu.gyr, imu.temp, imu.st)
            for i in range(n_imu):
                frames[i] = blob[i * _IMU_FRAME:(i + 1) * _IMU_FRAME]
        for j, (t, typ, args) in enumerate(others):
            i = n_imu + j
            if typ == proto.TYPE_DEVICE_INFO:
                fw, serial, ar, gr, odr, c0, c1, tpm = args
                frames[i] = proto.encode_device_info(seq[i], t_us[i], fw, serial, ar, gr, odr, c0, c1 if 1 in self.units else 0, tpm)
            elif typ == proto.TYPE_STATUS:
                frames[i] = proto.encode_status(seq[i], t_us[i], args[0])
            elif typ == proto.TYPE_EVENT:
                frames[i] = proto.encode_event(seq[i], t_us[i], *args)
            else:
                frames[i] = proto.encode_encoder(seq[i], t_us[i], *args)
        frames = [frames[i] for i in order]
        times = t_all[order]
        frames, times = self._apply_faults(frames, times)
        self._block += 1
        self.generated_s = tb
        if truth is None:
            truth = {}
        return Block(frames, times, truth)

    def _apply_faults(self, frames: list[bytes], times: np.ndarray) -> tuple[list[bytes], np.ndarray]:
        f = self.faults
        if not (f.drop_rate or f.crc_rate or f.truncate_rate or f.garbage_rate or f.unplugged):
            return frames, times
        rng = self._rng(30)
        n = len(frames)
        u = rng.uniform(size=(4, n))
        if self._block == 0:
            u[:, 0] = 1.0  # the power-up device info arrives: t_s counts from it
        unplugged = f.in_windows(f.unplugged, times)
        gone = (u[0] < f.drop_rate) | unplugged
        c = self.fault_counts
        c["unplugged"] += int(np.count_nonzero(unplugged))
        c["dropped"] += int(np.count_nonzero(gone & ~unplugged))
        out: list[bytes] = []
        kept_t: list[float] = []
        for i in range(n):
            if gone[i]:
                continue
            fr = frames[i]
            if u[1, i] < f.crc_rate:
                raw = bytearray(proto.cobs_decode(fr[:-1]))
                pos = 8 + int(rng.integers(0, len(raw) - 12))
                raw[pos] ^= 1 << int(rng.integers(0, 8))
                fr = proto.cobs_encode(bytes(raw)) + b"\x00"
                c["crc"] += 1
            elif u[2, i] < f.truncate_rate:
                fr = fr[: int(rng.integers(4, len(fr) - 2))] + b"\x00"
                c["truncated"] += 1
            if u[3, i] < f.garbage_rate:
                c["garbage"] += 1
                junk = rng.integers(0, 256, int(rng.integers(1, 24))).astype(np.uint8).tobytes()
                out.append(junk + b"\x00")
                kept_t.append(float(times[i]))
            out.append(fr)
            kept_t.append(float(times[i]))
        return out, np.asarray(kept_t)

    def run(self, duration_s: float) -> tuple[bytes, dict[str, np.ndarray]]:
        """The whole stream for ``duration_s`` seconds and its truth."""
        frames: list[bytes] = []
        truths: list[dict[str, np.ndarray]] = []
        while self._block * BLOCK_S < duration_s - 1e-9:
            blk = self.next_block(duration_s)
            frames.extend(blk.frames)
            if blk.truth:
                truths.append(blk.truth)
        truth = {k: np.concatenate([t[k] for t in truths]) for k in truths[0]} if truths else {}
        return b"".join(frames), truth
