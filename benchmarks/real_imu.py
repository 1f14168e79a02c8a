"""CPE on real IMU recordings with optical truth (issue 11): a table per recording.

Run: ``python benchmarks/real_imu.py [--dir ../shared/vectors/real_imu] [--recording broad_03 ...]``
(needs VQF, in the ``bench`` and ``test`` extras: ``pip install -e '.[bench]'``).

Each recording (see its README) is a bare MEMS IMU moved by hand, converted to
a CPE capture, with the world's up direction in the sensor frame from optical
motion capture (``truth.csv``: ``t_s, up_x, up_y, up_z, moving``) and a
configuration that reads the sensor as a tiny probe on a large level pipe.
The capture runs through ``cpe_service.engine.Engine`` as ``cpe process``
does.  Scoring, as the README says: a pose's up vector (the forward model at
its alpha, omega) against the truth's at the pose's own ``t_s`` (interpolated,
renormalized; no score where the markers were lost), with
sigma = sqrt(omega_std^2 + (alpha_std sin omega)^2).  ``moving`` is BROAD's
own flag at the truth sample at or before the pose.

Per recording, at rest:

  rest n             resting truth instants with an up vector
  published %        share of them covered by a claimed pose (``ok``/``degraded``; the latest pose at or
                     before the instant, within 0.1 s)  (goal >= 90)
  CPE rmse           inclination RMSE (deg) of CPE's claimed poses at rest
  accel rmse         the accelerometer direction alone, at the same instants (goal: CPE <= this)
  VQF rmse           VQF 6D (Laidig & Seel 2023, the ``vqf`` package, causal, default parameters) at the
                     same instants (goal: CPE within 0.1 deg of this)
  in 3s %            share of CPE's claimed poses at rest within 3 sigma  (goal >= 99)

and in motion (BROAD's ``moving`` flag):

  claimed            CPE's claimed poses while moving
  CPE rmse / max     inclination RMSE / max (deg) of those poses
  VQF rmse           VQF 6D at the same instants
  in 3s %            share of CPE's claimed poses in motion within 3 sigma  (goal >= 99)

The scoring functions (:func:`score`, :func:`reference_up`, :func:`load_recording`,
:func:`head`) are importable (the tests use them).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as bc  # noqa: E402

#: Goals of issue 11 for the real-IMU recordings.
GOALS = {"published_min": 0.90, "vqf_slack_deg": 0.1, "within_min": 0.99}
#: A truth instant counts as published when the latest pose before it is at most this old (s).
POSE_MAX_AGE_S = 0.1


def default_dir() -> Path:
    """The recordings: ../shared/vectors/real_imu beside the repository, else the tests' copy."""
    for d in (bc.ROOT.parent / "shared" / "vectors" / "real_imu", Path("/work/shared/vectors/real_imu"),
              bc.ROOT / "tests" / "vectors" / "real_imu"):
        if d.is_dir():
            return d
    raise FileNotFoundError("no real_imu recordings found; pass --dir")


@dataclass
class Recording:
    """One recording: the capture, its configuration, the truth, and the raw sensor-0 samples."""

    name: str
    capture: bytes
    config: object  # cpe_service.config.Config
    truth_t_s: np.ndarray
    truth_up: np.ndarray  # (N, 3), NaN where the markers were lost
    moving: np.ndarray  # (N,) bool
    imu_t_s: np.ndarray  # sensor-0 sample times (capture t_s)
    accel: np.ndarray  # (N, 3) m/s^2, sensor frame
    gyro: np.ndarray  # (N, 3) rad/s, sensor frame


def load_recording(folder: Path) -> Recording:
    """Read ``capture.bin``, ``cpe.toml`` and ``truth.csv`` of one recording folder."""
    from cpe_service.config import load_config
    from drivers.protocol import Decoder, ImuSample

    capture = (folder / "capture.bin").read_bytes()
    cfg = load_config(folder / "cpe.toml")
    data = np.genfromtxt(folder / "truth.csv", delimiter=",", names=True)
    up = np.stack([data["up_x"], data["up_y"], data["up_z"]], -1)
    recs = Decoder().feed(capture)
    t0 = recs[0].t_us
    imu = [r for r in recs if isinstance(r, ImuSample) and r.sensor == 0]
    return Recording(
        name=folder.name,
        capture=capture,
        config=cfg,
        truth_t_s=np.asarray(data["t_s"], dtype=float),
        truth_up=up,
        moving=np.asarray(data["moving"]).astype(bool),
        imu_t_s=(np.array([r.t_us for r in imu], dtype=float) - t0) * 1e-6,
        accel=np.array([r.accel for r in imu], dtype=float),
        gyro=np.array([r.gyro for r in imu], dtype=float),
    )


def head(rec: Recording, seconds: float) -> Recording:
    """The first ``seconds`` of a recording (the capture cut at a packet boundary), for short tests."""
    if seconds >= rec.imu_t_s[-1]:
        return rec
    cut = rec.capture.find(b"\x00", int(len(rec.capture) * seconds / rec.imu_t_s[-1]))
    cut = len(rec.capture) if cut < 0 else cut + 1
    n_t = int(np.searchsorted(rec.truth_t_s, seconds))
    n_i = int(np.searchsorted(rec.imu_t_s, seconds))
    return Recording(rec.name, rec.capture[:cut], rec.config, rec.truth_t_s[:n_t], rec.truth_up[:n_t],
                     rec.moving[:n_t], rec.imu_t_s[:n_i], rec.accel[:n_i], rec.gyro[:n_i])


def truth_up_at(rec: Recording, t: np.ndarray) -> np.ndarray:
    """The truth's up vector at times t (interpolated, renormalized; NaN where lost or outside)."""
    tt = rec.truth_t_s
    up = np.stack([np.interp(t, tt, rec.truth_up[:, i], left=np.nan, right=np.nan) for i in range(3)], -1)
    n = np.linalg.norm(up, axis=-1, keepdims=True)
    return up / n


def moving_at(rec: Recording, t: np.ndarray) -> np.ndarray:
    """BROAD's moving flag at the truth sample at or before each time."""
    i = np.clip(np.searchsorted(rec.truth_t_s, t, side="right") - 1, 0, len(rec.truth_t_s) - 1)
    return rec.moving[i]


def reference_up(rec: Recording) -> dict[str, np.ndarray]:
    """Up in the sensor frame at each sensor-0 sample from the reference methods:
    ``accel`` (the accelerometer's direction alone) and ``vqf`` (VQF 6D, causal)."""
    from vqf import VQF

    acc = rec.accel / np.linalg.norm(rec.accel, axis=-1, keepdims=True)
    ts = float(np.median(np.diff(rec.imu_t_s)))
    out = VQF(ts).updateBatch(np.ascontiguousarray(rec.gyro), np.ascontiguousarray(rec.accel))
    q = out["quat6D"]  # sensor-to-earth, [w x y z]; up_S = R^T e_z = third row of R
    w, x, y, z = q.T
    up_vqf = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1)
    return {"accel": acc, "vqf": up_vqf}


@dataclass
class Score:
    """One recording's scores (see the module's docstring)."""

    name: str
    rest_n: int
    published: float
    cpe_rest_rmse: float
    accel_rest_rmse: float
    vqf_rest_rmse: float
    rest_within: float
    rest_claimed: int
    move_claimed: int
    cpe_move_rmse: float
    cpe_move_max: float
    vqf_move_rmse: float
    move_within: float

    def misses(self) -> list[str]:
        """Issue 11's real-IMU goals this recording misses."""
        out = []
        if not self.published >= GOALS["published_min"]:
            out.append(f"published {100 * self.published:.1f}%<{100 * GOALS['published_min']:g}%")
        if not self.cpe_rest_rmse <= self.accel_rest_rmse:
            out.append(f"rest rmse {self.cpe_rest_rmse:.2f}>accel {self.accel_rest_rmse:.2f}")
        if not self.cpe_rest_rmse <= self.vqf_rest_rmse + GOALS["vqf_slack_deg"]:
            out.append(f"rest rmse {self.cpe_rest_rmse:.2f}>VQF {self.vqf_rest_rmse:.2f}+{GOALS['vqf_slack_deg']:g}")
        for what, v in (("rest", self.rest_within), ("motion", self.move_within)):
            if np.isfinite(v) and v < GOALS["within_min"]:
                out.append(f"{what} within 3s {100 * v:.1f}%<{100 * GOALS['within_min']:g}%")
        return out


def _rmse(e: np.ndarray) -> float:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if len(e) else math.nan


def score(rec: Recording, poses: list[dict], ref: dict[str, np.ndarray] | None = None, k: float = bc.K_SIGMA) -> Score:
    """Score CPE's poses (records as the Engine publishes them) on one recording."""
    est = bc.pose_arrays(poses)
    ref = reference_up(rec) if ref is None else ref
    cfg = rec.config
    t = est["t_s"]
    claimed = est["claimed"] & np.isfinite(est["omega_deg"])
    up_true = truth_up_at(rec, t)
    up_cpe = bc.pose_up(est["alpha_deg"], est["omega_deg"], cfg.probe(), cfg.pipe())
    err = bc.angle_between_deg(up_cpe, up_true)
    sig = bc.up_sigma_deg(est["omega_deg"], est["omega_std_deg"], est["alpha_std_deg"])
    scored = claimed & np.isfinite(err)
    mov = moving_at(rec, t)
    within = err <= k * sig
    # the reference methods at the sensor-0 sample nearest each pose
    j = np.clip(np.searchsorted(rec.imu_t_s, t), 1, len(rec.imu_t_s) - 1)
    j = np.where(np.abs(rec.imu_t_s[j - 1] - t) < np.abs(rec.imu_t_s[j] - t), j - 1, j)
    e_acc = bc.angle_between_deg(ref["accel"][j], up_true)
    e_vqf = bc.angle_between_deg(ref["vqf"][j], up_true)
    rest, move = scored & ~mov, scored & mov
    # availability at rest: each resting truth instant with an up vector, covered by a claimed pose
    tt = rec.truth_t_s
    instants = ~rec.moving & np.all(np.isfinite(rec.truth_up), axis=-1) & (tt <= (t[-1] if len(t) else -np.inf))
    i = np.searchsorted(t, tt[instants], side="right") - 1
    ok = i >= 0
    ic = np.clip(i, 0, len(t) - 1)
    covered = ok & (tt[instants] - t[ic] <= POSE_MAX_AGE_S) & claimed[ic]
    n_rest = int(instants.sum())
    return Score(
        name=rec.name,
        rest_n=n_rest,
        published=float(covered.mean()) if n_rest else math.nan,
        cpe_rest_rmse=_rmse(err[rest]),
        accel_rest_rmse=_rmse(e_acc[rest]),
        vqf_rest_rmse=_rmse(e_vqf[rest]),
        rest_within=float(within[rest].mean()) if rest.any() else math.nan,
        rest_claimed=int(rest.sum()),
        move_claimed=int(move.sum()),
        cpe_move_rmse=_rmse(err[move]),
        cpe_move_max=float(err[move].max()) if move.any() else math.nan,
        vqf_move_rmse=_rmse(e_vqf[move]),
        move_within=float(within[move].mean()) if move.any() else math.nan,
    )


HEADERS = ["recording", "rest n", "published %", "CPE rmse", "accel rmse", "VQF rmse", "in 3s %",
           "moving claimed", "CPE rmse", "CPE max", "VQF rmse", "in 3s %", "verdict"]


def row(s: Score) -> list:
    miss = s.misses()
    return [s.name, s.rest_n, 100 * s.published, s.cpe_rest_rmse, s.accel_rest_rmse, s.vqf_rest_rmse,
            100 * s.rest_within, s.move_claimed, s.cpe_move_rmse, s.cpe_move_max, s.vqf_move_rmse,
            100 * s.move_within, "PASS" if not miss else "MISS"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=None, help="folder of recordings (default: the shared vectors)")
    parser.add_argument("--recording", action="append", default=[], help="only these recordings (repeatable)")
    args = parser.parse_args(argv)
    folder = args.dir or default_dir()
    names = args.recording or sorted(p.name for p in folder.iterdir() if (p / "capture.bin").is_file())
    scores, notes = [], []
    for name in names:
        t0 = time.perf_counter()
        rec = load_recording(folder / name)
        poses, _ = bc.run_engine(rec.capture, rec.config)
        scores.append(score(rec, poses))
        notes.append(f"{name}: {rec.imu_t_s[-1]:.0f} s of data, {len(poses)} poses, {time.perf_counter() - t0:.1f} s wall")
    print(f"Real IMU recordings ({folder}): inclination error (deg) of the up vector, at rest | in motion")
    print(bc.table(HEADERS, [row(s) for s in scores]))
    print()
    print(f"goals: published >= {100 * GOALS['published_min']:g} % of resting instants; at rest CPE rmse <= accel "
          f"and <= VQF + {GOALS['vqf_slack_deg']:g}; >= {100 * GOALS['within_min']:g} % of claimed poses within 3 sigma, "
          "at rest and in motion")
    for s in scores:
        m = s.misses()
        if m:
            print(f"  {s.name}: {', '.join(m)}")
    print()
    for n in notes:
        print(n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
