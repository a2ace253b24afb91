"""Simulated navigation sensors: IMU (attitude + gyro) and DVL (velocity over ground).

Pure numpy, no ROS. Each sensor owns a seeded :class:`numpy.random.Generator`, so a sensor built
twice from the same parameters and seed returns the same samples for the same inputs.

IMU (Sec. 3: "the IMU provides measurements of the angular velocity Ω and an approximate of the
gravity direction Rᵀe3"), sampled at ``rate_hz`` (100 Hz):

* orientation of B w.r.t. NED: ``R_meas = R · exp((n_R)_×)``, ``n_R ~ N(0, σ_R² I₃)`` [rad],
  published as the quaternion ``(x, y, z, w)`` of ``R_meas``;
* angular velocity in B: ``Ω_meas = Ω + b_ω + n_ω``, ``n_ω ~ N(0, σ_ω² I₃)`` [rad/s], with the
  bias ``b_ω`` starting at ``gyro_bias`` and following a random walk
  ``b_ω(t + Δt) = b_ω(t) + σ_b √Δt · N(0, I₃)`` (σ_b in rad/s/√s).

DVL (Sec. 3: "the DVL measures the translational velocity V"), sampled at ``rate_hz`` (5 Hz):

* velocity of B over ground in B: ``V_meas = V + b_V + n_V``, ``n_V ~ N(0, σ_V² I₃)`` [m/s];
* each measurement is lost with probability ``dropout_prob`` (counted, never silently);
* a measurement taken at ``t`` is delivered at ``t + latency_s`` and keeps the stamp ``t``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pipeline_servo.geometry import Mat3, Quat, Vec3, quat_of_rows
from pipeline_servo.sim.dynamics import _exp3, _mm3  # float-tuple kernels (per-sample path)


class SensorError(ValueError):
    """Invalid sensor parameters or inputs (out of range, non-finite, time going backwards)."""


def _finite_vec3(x: ArrayLike, name: str) -> Vec3:
    v = np.asarray(x, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise SensorError(f"{name} must be 3 finite numbers, got {x!r}")
    return v


def _check_range(name: str, value: float, lo: float, hi: float) -> float:
    v = float(value)
    if not (np.isfinite(v) and lo <= v <= hi):
        raise SensorError(f"{name} = {value!r} is outside [{lo}, {hi}]")
    return v


def _from_mapping(cls: type, params: Mapping[str, Any], prefix: str) -> Any:
    """Build a parameter dataclass from ``{prefix + field: value}``; unknown keys are ignored."""
    kwargs: dict[str, Any] = {}
    for name in cls.__dataclass_fields__:
        key = prefix + name
        if key in params:
            value = params[key]
            if isinstance(value, Sequence) and not isinstance(value, str):
                value = tuple(float(v) for v in value)
            kwargs[name] = value
    return cls(**kwargs)


# ----------------------------------------------------------------------------------------- IMU
@dataclass(frozen=True)
class ImuParams:
    """IMU noise model (ROS parameters ``imu_<field>`` of the simulator).

    Attributes:
        rate_hz: sample rate [Hz], range (0, 1000]; default 100.
        gyro_noise_std: σ_ω, white noise of each gyro axis per sample [rad/s], [0, 1].
        gyro_bias: initial gyro bias b_ω(0) in B [rad/s], each |·| ≤ 0.1.
        gyro_bias_walk_std: σ_b, bias random walk [rad/s/√s], [0, 0.01].
        attitude_noise_std: σ_R, attitude error per axis [rad], [0, 0.2].
    """

    rate_hz: float = 100.0
    gyro_noise_std: float = 5e-4
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias_walk_std: float = 0.0
    attitude_noise_std: float = 5e-4

    def __post_init__(self) -> None:
        _check_range("imu rate_hz", self.rate_hz, 1e-6, 1000.0)
        _check_range("imu gyro_noise_std", self.gyro_noise_std, 0.0, 1.0)
        _check_range("imu gyro_bias_walk_std", self.gyro_bias_walk_std, 0.0, 0.01)
        _check_range("imu attitude_noise_std", self.attitude_noise_std, 0.0, 0.2)
        b = _finite_vec3(self.gyro_bias, "imu gyro_bias")
        if (np.abs(b) > 0.1).any():
            raise SensorError(f"imu gyro_bias components must lie in [-0.1, 0.1], got {b}")
        object.__setattr__(self, "gyro_bias", tuple(float(v) for v in b))

    @classmethod
    def from_params(cls, params: Mapping[str, Any], prefix: str = "imu_") -> ImuParams:
        """From ``{"imu_rate_hz": ..., "imu_gyro_bias": [...], ...}`` (missing keys: defaults)."""
        return _from_mapping(cls, params, prefix)


@dataclass(frozen=True)
class ImuSample:
    """One IMU sample.

    Attributes:
        stamp_s: sample time [s].
        orientation: (4,) quaternion ``(x, y, z, w)`` of B w.r.t. NED (measured).
        R: (3, 3) measured rotation body → world (same attitude as ``orientation``).
        angular_velocity: (3,) measured Ω in B [rad/s].
        orientation_var: variance of the attitude error per axis [rad²].
        angular_velocity_var: variance of the gyro noise per axis [(rad/s)²].
    """

    stamp_s: float
    orientation: Quat
    R: Mat3
    angular_velocity: Vec3
    orientation_var: float
    angular_velocity_var: float


class Imu:
    """Stateful IMU simulator (gyro bias and random generator are its state)."""

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._bias = np.array(params.gyro_bias, dtype=float)
        self._last_stamp: float | None = None
        self.samples = 0

    @property
    def bias(self) -> Vec3:
        """Current gyro bias b_ω in B [rad/s] (a copy)."""
        return self._bias.copy()

    def measure(self, stamp_s: float, R: ArrayLike, Omega: ArrayLike) -> ImuSample:
        """Sample the IMU at ``stamp_s`` for the true attitude ``R`` and angular velocity ``Ω``.

        Raises :class:`SensorError` for non-finite inputs or a stamp earlier than the last one.
        """
        t = float(stamp_s)
        Rm = np.asarray(R, dtype=float).reshape(3, 3)
        w = _finite_vec3(Omega, "Omega")
        if not (np.isfinite(t) and np.isfinite(Rm).all()):
            raise SensorError("IMU input (stamp or attitude) is not finite")
        if self._last_stamp is not None:
            dt = t - self._last_stamp
            if dt < 0.0:
                raise SensorError(f"IMU stamp went backwards ({self._last_stamp} -> {t})")
            if self.params.gyro_bias_walk_std > 0.0 and dt > 0.0:
                self._bias = self._bias + (
                    self.params.gyro_bias_walk_std * np.sqrt(dt) * self._rng.standard_normal(3)
                )
        self._last_stamp = t
        p = self.params
        n_R = p.attitude_noise_std * self._rng.standard_normal(3)
        n_w = p.gyro_noise_std * self._rng.standard_normal(3)
        # R_meas = R exp((n_R)_×), on float tuples (this runs at the IMU rate on the lockstep
        # path), then one Newton step of the polar decomposition, R (3 I − RᵀR) / 2, which
        # removes the rounding drift of the product
        M = _mm3(tuple(Rm.reshape(-1).tolist()), _exp3(*n_R.tolist()))
        MT = (M[0], M[3], M[6], M[1], M[4], M[7], M[2], M[5], M[8])
        E = _mm3(MT, M)
        M = _mm3(M, tuple((1.5 if i in (0, 4, 8) else 0.0) - 0.5 * E[i] for i in range(9)))
        self.samples += 1
        return ImuSample(
            stamp_s=t,
            orientation=quat_of_rows(M),
            R=np.array(M).reshape(3, 3),
            angular_velocity=w + self._bias + n_w,
            orientation_var=p.attitude_noise_std**2,
            angular_velocity_var=p.gyro_noise_std**2,
        )


# ----------------------------------------------------------------------------------------- DVL
@dataclass(frozen=True)
class DvlParams:
    """DVL noise model (ROS parameters ``dvl_<field>`` of the simulator).

    Attributes:
        rate_hz: sample rate [Hz], range (0, 100]; default 5.
        noise_std: σ_V, white noise per axis [m/s], [0, 1].
        bias: constant bias b_V in B [m/s], each |·| ≤ 0.5.
        latency_s: delay between measurement and delivery [s], [0, 2]; stamps stay the
            measurement time.
        dropout_prob: probability that a measurement is lost, [0, 1).
    """

    rate_hz: float = 5.0
    noise_std: float = 3e-3
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    latency_s: float = 0.05
    dropout_prob: float = 0.02

    def __post_init__(self) -> None:
        _check_range("dvl rate_hz", self.rate_hz, 1e-6, 100.0)
        _check_range("dvl noise_std", self.noise_std, 0.0, 1.0)
        _check_range("dvl latency_s", self.latency_s, 0.0, 2.0)
        _check_range("dvl dropout_prob", self.dropout_prob, 0.0, 0.999)
        b = _finite_vec3(self.bias, "dvl bias")
        if (np.abs(b) > 0.5).any():
            raise SensorError(f"dvl bias components must lie in [-0.5, 0.5], got {b}")
        object.__setattr__(self, "bias", tuple(float(v) for v in b))

    @classmethod
    def from_params(cls, params: Mapping[str, Any], prefix: str = "dvl_") -> DvlParams:
        """From ``{"dvl_rate_hz": ..., "dvl_bias": [...], ...}`` (missing keys: defaults)."""
        return _from_mapping(cls, params, prefix)


@dataclass(frozen=True)
class DvlSample:
    """One DVL measurement.

    Attributes:
        stamp_s: measurement time [s] (delivery happens ``latency_s`` later).
        velocity: (3,) measured V of B over ground, in B [m/s].
        variance: noise variance per axis [(m/s)²].
    """

    stamp_s: float
    velocity: Vec3
    variance: float


@dataclass
class DvlCounters:
    """How many DVL measurements were taken, lost (dropouts) and delivered."""

    taken: int = 0
    dropped: int = 0
    delivered: int = 0


class Dvl:
    """Stateful DVL simulator with latency (a delivery queue) and dropouts."""

    def __init__(self, params: DvlParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._queue: deque[tuple[float, DvlSample]] = deque()
        self._last_stamp: float | None = None
        self.counters = DvlCounters()

    def measure(self, stamp_s: float, V: ArrayLike) -> DvlSample | None:
        """Take a measurement at ``stamp_s`` of the true body velocity ``V``.

        Returns the sample (queued for delivery at ``stamp_s + latency_s``) or ``None`` when
        it is lost (counted in :attr:`counters`). Raises :class:`SensorError` on bad input.
        """
        t = float(stamp_s)
        v = _finite_vec3(V, "V")
        if not np.isfinite(t):
            raise SensorError("DVL stamp is not finite")
        if self._last_stamp is not None and t < self._last_stamp:
            raise SensorError(f"DVL stamp went backwards ({self._last_stamp} -> {t})")
        self._last_stamp = t
        p = self.params
        self.counters.taken += 1
        # Draw the noise first so the noise sequence does not depend on the dropout outcome.
        noise = p.noise_std * self._rng.standard_normal(3)
        lost = bool(self._rng.random() < p.dropout_prob)
        if lost:
            self.counters.dropped += 1
            return None
        sample = DvlSample(stamp_s=t, velocity=v + np.asarray(p.bias) + noise,
                           variance=p.noise_std**2)
        self._queue.append((t + p.latency_s, sample))
        return sample

    def deliver(self, now_s: float) -> list[DvlSample]:
        """Pop every queued measurement whose delivery time is ``<= now_s`` (oldest first).

        A tolerance of 1 ns absorbs the rounding of ``t + latency_s``.
        """
        out: list[DvlSample] = []
        while self._queue and self._queue[0][0] <= float(now_s) + 1e-9:
            out.append(self._queue.popleft()[1])
        self.counters.delivered += len(out)
        return out

    @property
    def pending(self) -> int:
        """Measurements taken but not yet delivered."""
        return len(self._queue)


# ----------------------------------------------------------------------------------------- rates
NS_PER_S = 1_000_000_000


class SampleSchedule:
    """Sample times of a sensor at ``rate_hz`` on the physics grid, in integer nanoseconds.

    The n-th sample is nominally at ``round(n · 10⁹ / rate_hz)`` ns; it is taken at the first
    physics step ``t_k`` with ``t_k >= `` that time (so 7 Hz from a 100 Hz physics grid gives
    exactly 7 samples per second, each at most one physics step late). Integer nanoseconds
    avoid the float rounding that would make two nodes disagree on a tick.
    """

    def __init__(self, rate_hz: float, name: str = "sensor") -> None:
        if not (np.isfinite(rate_hz) and rate_hz > 0.0):
            raise SensorError(f"{name} rate must be positive, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self._n = 0

    def nominal_ns(self, n: int) -> int:
        """Nominal time of sample ``n`` [ns]."""
        return round(n * NS_PER_S / self.rate_hz)

    def due(self, t_ns: int) -> bool:
        """True (and the schedule advances) when a sample is due at physics time ``t_ns``."""
        if int(t_ns) >= self.nominal_ns(self._n):
            self._n += 1
            while int(t_ns) >= self.nominal_ns(self._n):  # a long gap: skip missed samples
                self._n += 1
            return True
        return False
