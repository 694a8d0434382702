r"""The patient's forearm and hand as an impedance on the output plate.

The paper models the forearm as its weight alone (Eq. 21: a load force
$m g \sin\theta(t)$ on the output, along a prescribed elbow sweep). A real limb also has
inertia, passive stiffness and damping about the elbow, and after a stroke a spastic
"catch" that resists fast stretch. These change the dynamics the controller acts on, not
only the load it rejects. `Patient` holds them about the elbow axis; the actuator is
taken attached at the forearm's centre of mass, at `com_distance` $a$ from the elbow
(then Eq. 21 holds as written, `arm_ratio = 1`), and moves the elbow by $\delta\theta =
x_2 / a$ from `start_angle` (small-angle linkage). On the output plate the limb is

$$m_{limb} = I_{elbow}/a^2,\qquad b_{limb} = B/a^2,\qquad
  F_{limb} = -\frac{K}{a}(\theta - \theta_{rest}) - \frac{1}{a}\,\tau_{catch}(\dot\theta),
  \qquad \theta = \theta_0 + x_2/a,$$

the reflected inertia moving with the plate and the damping acting like the plate's guide
damping `c2`; the weight stays the scenario's `ForearmLoad` (the prescribed sweep of the
benchmark task), with the patient's forearm mass. The spastic catch is a velocity-dependent
resistance above a threshold speed (Lance 1980: "a velocity dependent increase in the tonic
stretch reflex"), smoothed so that gradients flow:

$$\tau_{catch}(\omega) = G\,[\sigma(\omega - \omega_{th}) - \sigma(-\omega - \omega_{th})],
  \qquad \sigma(z) = w \log(1 + e^{z/w}),$$

resisting stretch in both directions (flexors and extensors alike, a simplification).

Numbers (the sources are collected in `docs/patients.md`, with how sure each is):

- inertia from body mass $M$ and stature $H$ (Dempster 1955 as adapted in Winter 2009,
  Table 4.1, forearm + hand): $m = 0.022 M$, forearm length $L = 0.146 H$ (Drillis &
  Contini 1966, via Winter), centre of mass $0.682 L$ from the elbow, radius of gyration
  about the elbow $0.827 L$: $I = m (0.827 L)^2$ (70 kg, 1.75 m: 1.54 kg, 0.0688 kg m^2);
- passive stiffness and damping indexed by the Modified Ashworth Scale (McCrea, Eng &
  Hodgson 2003, 17 chronic stroke patients; linear fits to digitised figures, a secondary
  source): $K = (2.22\,\mathrm{MAS} + 1.62)\cdot 10^{-4}$ N m/deg/kg and
  $B = (7.12\,\mathrm{MAS} + 2.47)\cdot 10^{-5}$ N m s/deg/kg times body mass
  (70 kg: 0.65-3.3 N m/rad and 0.10-0.96 N m s/rad over MAS 0-3; healthy relaxed
  elbows 0.40-1.8 N m/rad, Wiegner & Watts 1986), rest angle 107 deg (Wiegner & Watts);
- the catch: threshold speeds within the tested stretch velocities (5-180 deg/s; no
  population value is published) and a gain of the order of the apparent velocity gain of
  chronic hemiplegic elbow flexors, 2.1 N m s/rad (Li et al. 2017: 2.82 N m at 5 deg/s,
  6.28 N m at 100 deg/s), scaled by MAS/3.

`Patient.paper()` is the paper's patient, one member of the family: the 2.1 kg forearm's
weight and nothing else (no inertia, stiffness, damping or catch). `sample_patients` draws
a population; every field is an array leaf, so a batch of patients is one `Patient` with
a leading axis that `jax.vmap` maps.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._params import SEAParams

__all__ = ["Patient", "sample_patients", "MAS_GRADES"]

_DEG = math.pi / 180

# Winter (2009) Table 4.1 (Dempster), forearm + hand, and Fig. 4.1 (segment lengths)
FOREARM_HAND_MASS_FRACTION = 0.022  # of body mass
FOREARM_LENGTH_FRACTION = 0.146  # of stature (elbow axis - ulnar styloid)
COM_FRACTION = 0.682  # of forearm length, from the elbow
GYRATION_FRACTION = 0.827  # radius of gyration about the elbow, of forearm length
# McCrea et al. (2003), MAS-indexed fits (per degree and per kg of body mass)
_K_PER_MAS, _K_AT_ZERO = 2.22e-4 / _DEG, 1.62e-4 / _DEG  # N m/rad/kg
_B_PER_MAS, _B_AT_ZERO = 7.12e-5 / _DEG, 2.47e-5 / _DEG  # N m s/rad/kg
CATCH_GAIN_MAS3 = 2.1  # N m s/rad (Li et al. 2017, apparent velocity gain)
REST_ANGLE = 107 * _DEG  # rad (Wiegner & Watts 1986, relaxed neutral angle)
MAS_GRADES = (0.0, 1.0, 1.5, 2.0, 3.0)  # 0, 1, 1+, 2, 3 (ordinal; 1+ taken as 1.5)


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _softplus(z, w):
    return w * jax.nn.softplus(z / w)


class Patient(eqx.Module):
    r"""A patient's forearm and hand about the elbow, as seen by the output plate.

    **Fields** (SI units, about the elbow axis): `forearm_mass` (kg, forearm + hand; the
    weight of Eq. 21), `com_distance` (m, elbow to the centre of mass = the actuator's
    attachment, $a$), `inertia` (kg m^2), `stiffness` $K$ (N m/rad), `damping` $B$
    (N m s/rad), `rest_angle` (rad, where the passive torque is zero), `start_angle`
    (rad, the elbow angle at $x_2 = 0$; the benchmark sweep's 30 deg; `from_body` sets
    `rest_angle` to it by default), `catch_velocity`
    $\omega_{th}$ (rad/s), `catch_gain` $G$ (N m s/rad), `catch_width` $w$ (rad/s, the
    smoothing of the threshold).

    **Methods:** `load(params)` (the `SEAParams` with the limb's inertia, damping and
    forearm mass on the output plate), `plate_force(x2, v2)` (the stiffness and catch
    force on the plate, N), `reflected_mass`, `reflected_damping`, `reflected_stiffness`.
    """

    forearm_mass: Float[Array, ""] = eqx.field(converter=_f, default=2.1)
    com_distance: Float[Array, ""] = eqx.field(converter=_f, default=0.174)
    inertia: Float[Array, ""] = eqx.field(converter=_f, default=0.0)
    stiffness: Float[Array, ""] = eqx.field(converter=_f, default=0.0)
    damping: Float[Array, ""] = eqx.field(converter=_f, default=0.0)
    rest_angle: Float[Array, ""] = eqx.field(converter=_f, default=REST_ANGLE)
    start_angle: Float[Array, ""] = eqx.field(converter=_f, default=30 * _DEG)
    catch_velocity: Float[Array, ""] = eqx.field(converter=_f, default=1.0)
    catch_gain: Float[Array, ""] = eqx.field(converter=_f, default=0.0)
    catch_width: Float[Array, ""] = eqx.field(converter=_f, default=2 * _DEG)

    def __check_init__(self):
        for name in ("forearm_mass", "inertia", "stiffness", "damping", "catch_gain",
                     "catch_velocity"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue
            a = np.asarray(v)
            if not np.all(np.isfinite(a) & (a >= 0)):
                raise ValueError(f"`Patient.{name}` must be finite and >= 0; got {a!r}")
        for name in ("com_distance", "catch_width"):
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue
            a = np.asarray(v)
            if not np.all(np.isfinite(a) & (a > 0)):
                raise ValueError(f"`Patient.{name}` must be finite and > 0; got {a!r}")

    @classmethod
    def paper(cls) -> Patient:
        """The paper's patient: the 2.1 kg forearm's weight (Eq. 21), nothing else."""
        return cls()

    @classmethod
    def from_body(
        cls,
        body_mass: float,  # kg
        height: float,  # m
        *,
        mas: float = 0.0,  # Modified Ashworth grade, 0-4 (1+ as 1.5)
        catch_velocity: float = 30 * _DEG,  # rad/s
        catch_gain: float | None = None,  # N m s/rad; default 2.1 * mas / 3
        start_angle: float = 30 * _DEG,  # rad
        rest_angle: float | None = None,  # rad; default: relaxed at the start
        mass_fraction: float = FOREARM_HAND_MASS_FRACTION,  # of body mass
    ) -> Patient:
        r"""A patient from body mass (kg), stature (m) and spasticity grade (module doc).

        $m = 0.022 M$, $L = 0.146 H$, $a = 0.682 L$, $I = m(0.827 L)^2$,
        $K = (2.22\,\mathrm{MAS} + 1.62)10^{-4} M$ N m/deg, $B = (7.12\,\mathrm{MAS} +
        2.47)10^{-5} M$ N m s/deg, $G = 2.1\,\mathrm{MAS}/3$ N m s/rad. The limb is relaxed
        at the start of the movement (`rest_angle = start_angle`) unless `rest_angle` is
        given: a trial starts from rest, and a passive torque already present at the start
        would be a load step at `t = 0` that the device holds before any trial begins.
        """
        M, H = _f(body_mass), _f(height)
        mas = _f(mas)
        m = mass_fraction * M
        L = FOREARM_LENGTH_FRACTION * H
        gain = CATCH_GAIN_MAS3 * mas / 3 if catch_gain is None else _f(catch_gain)
        return cls(
            forearm_mass=m, com_distance=COM_FRACTION * L,
            inertia=m * (GYRATION_FRACTION * L) ** 2,
            stiffness=(_K_PER_MAS * mas + _K_AT_ZERO) * M,
            damping=(_B_PER_MAS * mas + _B_AT_ZERO) * M,
            start_angle=start_angle, rest_angle=start_angle if rest_angle is None else rest_angle,
            catch_velocity=catch_velocity, catch_gain=gain,
        )  # fmt: skip

    @property
    def reflected_mass(self) -> Array:
        """`inertia / a^2`, kg: the limb's inertia as a mass on the output plate."""
        return self.inertia / self.com_distance**2

    @property
    def reflected_damping(self) -> Array:
        """`B / a^2`, N s/m."""
        return self.damping / self.com_distance**2

    @property
    def reflected_stiffness(self) -> Array:
        """`K / a^2`, N/m."""
        return self.stiffness / self.com_distance**2

    def load(self, params: SEAParams) -> SEAParams:
        """`params` with the limb on the output plate: `m3 + I/a^2`, `c2 + B/a^2`, and the
        patient's `forearm_mass` (the weight of the scenario's `ForearmLoad`)."""
        return params.replace(
            m3=params.m3 + self.reflected_mass,
            c2=params.c2 + self.reflected_damping,
            forearm_mass=self.forearm_mass,
        )

    def catch_torque(self, omega: Float[Array, "..."]) -> Float[Array, "..."]:
        """The smoothed spastic catch, N m, resisting an elbow speed `omega` (rad/s)."""
        w, th = self.catch_width, self.catch_velocity
        return self.catch_gain * (_softplus(omega - th, w) - _softplus(-omega - th, w))

    def plate_force(self, x2: Float[Array, "..."], v2: Float[Array, "..."]) -> Float[Array, "..."]:
        """The limb's stiffness and catch force on the output plate, N (module doc); the
        inertia and damping are in `load(params)`."""
        a = self.com_distance
        theta = self.start_angle + x2 / a
        return -(self.stiffness * (theta - self.rest_angle) + self.catch_torque(v2 / a)) / a


def sample_patients(
    key: PRNGKeyArray,
    n: int,
    *,
    body_mass: tuple[float, float] = (45.0, 120.0),  # kg
    height: tuple[float, float] = (1.50, 1.90),  # m
    mas: tuple[float, ...] = MAS_GRADES,
    catch_velocity: tuple[float, float] = (5 * _DEG, 60 * _DEG),  # rad/s
    spread: float = 0.3,
    start_angle: float = 30 * _DEG,
    mass_fraction: float = FOREARM_HAND_MASS_FRACTION,
) -> Patient:
    r"""`n` patients, a `Patient` with a leading axis of `n` (module doc for the sources).

    Body mass and stature uniform in their ranges (adults; the segment tables were not
    measured in older or post-stroke people), the spasticity grade uniform over `mas`,
    the catch threshold uniform in `catch_velocity` (within the tested stretch speeds),
    and the stiffness, damping and catch gain of `Patient.from_body` times independent
    log-normal factors of standard deviation `spread` (the scatter around the MAS fits:
    MAS correlates with measured resistance at about 0.5-0.8).
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"`n` must be an int >= 1; got {n!r}")
    for name, rng in (("body_mass", body_mass), ("height", height),
                      ("catch_velocity", catch_velocity)):  # fmt: skip
        lo, hi = rng
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"`{name}` must be a range (low, high), 0 < low <= high; got {rng}")
    grades = np.asarray(mas, dtype=float)
    if grades.ndim != 1 or grades.size == 0 or np.any(grades < 0) or np.any(grades > 4):
        raise ValueError(f"`mas` must be a non-empty sequence of grades in [0, 4]; got {mas!r}")
    if not (np.isfinite(mass_fraction) and 0 < mass_fraction <= 1):
        raise ValueError(f"`mass_fraction` must be in (0, 1]; got {mass_fraction!r}")
    if not (np.isfinite(spread) and spread >= 0):
        raise ValueError(f"`spread` must be finite and >= 0; got {spread!r}")
    ks = jr.split(key, 7)
    M = jr.uniform(ks[0], (n,), minval=body_mass[0], maxval=body_mass[1])
    H = jr.uniform(ks[1], (n,), minval=height[0], maxval=height[1])
    g = jnp.asarray(grades)[jr.randint(ks[2], (n,), 0, grades.size)]
    th = jr.uniform(ks[3], (n,), minval=catch_velocity[0], maxval=catch_velocity[1])
    p = jax.vmap(lambda M, H, g, th: Patient.from_body(
        M, H, mas=g, catch_velocity=th, start_angle=start_angle, mass_fraction=mass_fraction,
    ))(M, H, g, th)
    f = [jnp.exp(spread * jr.normal(k, (n,))) for k in ks[4:]]
    return eqx.tree_at(
        lambda q: (q.stiffness, q.damping, q.catch_gain), p,
        (p.stiffness * f[0], p.damping * f[1], p.catch_gain * f[2]),
    )
