"""`SEAParams`: every physical parameter of the series elastic actuator, in SI units."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["SEAParams", "forearm_mass_from_body"]


def _arr(x) -> Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


# Fields that must be strictly positive, and those that may be zero.
_POSITIVE = (
    "m1",
    "m2",
    "m3",
    "k",
    "lead",
    "efficiency",
    "resistance",
    "inductance",
    "torque_constant",
    "rated_current",
    "rotor_inertia",
    "supply_voltage",
    "g",
    "speed_limit",
    "stop_stiffness",
)
_NON_NEGATIVE = ("c1", "c2", "rotor_friction", "detent_torque", "forearm_mass", "stop_damping")


class SEAParams(eqx.Module):
    r"""Parameters of the SEA: stepper motor, lead screw, two masses, four springs, forearm.

    Every numeric field is an array leaf, so a batch of actuators is a `SEAParams` whose
    leaves carry a leading axis (build it with `jax.vmap` or `SEAParams.stack`), and
    gradients flow to every field. Defaults are the paper's values where it gives a
    usable one; where it is silent or contradicts itself (paper_notes.md items 4-9) the default
    is a named datasheet assumption, stated per field below.

    **Fields** (unit; source):

    - `m1`: carriage (middle plate) mass, kg; Table 3 (0.2 kg).
    - `m2`, `m3`: output plates, kg; Table 3 (0.2 kg each). They move as one body of
      mass `m2 + m3` (Eq. 12, paper_notes.md item 10).
    - `k`: stiffness of *each* of the four springs, N/m; Table 2 trial 1 (50 N/mm).
      Table 3's 0.01 N/m is rejected (paper_notes.md item 6): it makes the spring irrelevant.
    - `c1`: damping of each of the two carriage-output rods, N s/m; Table 3 (0.01).
    - `c2`: damping of the output-plate guide, N s/m; Table 3 (0.01).
    - `lead`: lead-screw lead (travel per revolution), m. Paper silent (Eq. 11 has a
      pitch `N` in mm but no value; paper_notes.md item 4): 8 mm, a Tr8x8 trapezoidal screw.
    - `efficiency`: lead-screw efficiency, 1. Paper silent: 0.4, typical of a
      trapezoidal screw. Force `F = 2 pi eta T / lead` (paper_notes.md item 4).
    - `resistance`: phase winding resistance, Ohm. Datasheet assumption (NEMA 17,
      17HS4401-class, 1.7 A): 1.5 Ohm.
    - `inductance`: phase winding inductance, H. Same datasheet: 2.8 mH (L/R = 1.9 ms).
    - `torque_constant`: `k_m` of Eqs. 1-7, N m/A (equals the back-emf constant in
      V s/rad). Same datasheet: 0.4 N m holding torque at 1.7 A -> 0.235 N m/A.
    - `rated_current`: drive current limit per phase, A. Same datasheet: 1.7 A. The
      microstepping drive regulates the phase-current amplitude to `duty * rated_current`;
      in torque mode the current command is clipped to it.
    - `n_r`: number of rotor teeth, 50 for a 1.8 deg step (Table 3; `p` and `N_r` of
      Eqs. 1-7 are this one number, paper_notes.md item 5). A Python int (it fixes no shape but
      is a count, not a tunable number).
    - `rotor_inertia`: rotor inertia `J` (Eq. 7), kg m^2. Table 3 says 0.45 g m^2 =
      4.5e-4 kg m^2, about 80x a NEMA 17 rotor (paper_notes.md item 8); datasheet value 5.4e-6
      kg m^2 (54 g cm^2) is used.
    - `rotor_friction`: rotor viscous friction, N m s/rad. Paper silent (Eq. 7 has
      none, paper_notes.md item 5): 1e-4.
    - `detent_torque`: amplitude of the detent (cogging) torque, N m, acting as
      `-T_d sin(4 N_r theta)`. Paper silent: 0.015 N m (datasheet order).
    - `supply_voltage`: drive supply, V. Paper silent: 24 V. Phase voltages are clipped
      to +-supply_voltage (this, with the back-emf, sets the torque-speed curve).
    - `forearm_mass`: `m_arm` of Eq. 21, kg; paper 2.1 kg. (2.2 % of 70 kg is 1.54 kg,
      paper_notes.md item 9; use `forearm_mass_from_body` for a patient.)
    - `g`: gravitational acceleration, m/s^2; 9.81.
    - `stroke_min`, `stroke_max`: carriage end stops, m. Paper silent: +-0.1 m.
    - `stop_stiffness`, `stop_damping`: end-stop contact law, N/m and N s/m (1e6, 200).
    - `speed_limit`: motor speed limit, rad/s. Paper silent: 600 rpm (62.8 rad/s),
      above Table 2's 350 rpm.
    """

    m1: Float[Array, ""] = eqx.field(converter=_arr, default=0.2)
    m2: Float[Array, ""] = eqx.field(converter=_arr, default=0.2)
    m3: Float[Array, ""] = eqx.field(converter=_arr, default=0.2)
    k: Float[Array, ""] = eqx.field(converter=_arr, default=50e3)
    c1: Float[Array, ""] = eqx.field(converter=_arr, default=0.01)
    c2: Float[Array, ""] = eqx.field(converter=_arr, default=0.01)
    lead: Float[Array, ""] = eqx.field(converter=_arr, default=8e-3)
    efficiency: Float[Array, ""] = eqx.field(converter=_arr, default=0.4)
    resistance: Float[Array, ""] = eqx.field(converter=_arr, default=1.5)
    inductance: Float[Array, ""] = eqx.field(converter=_arr, default=2.8e-3)
    torque_constant: Float[Array, ""] = eqx.field(converter=_arr, default=0.235)
    rated_current: Float[Array, ""] = eqx.field(converter=_arr, default=1.7)
    rotor_inertia: Float[Array, ""] = eqx.field(converter=_arr, default=5.4e-6)
    rotor_friction: Float[Array, ""] = eqx.field(converter=_arr, default=1e-4)
    detent_torque: Float[Array, ""] = eqx.field(converter=_arr, default=0.015)
    supply_voltage: Float[Array, ""] = eqx.field(converter=_arr, default=24.0)
    forearm_mass: Float[Array, ""] = eqx.field(converter=_arr, default=2.1)
    g: Float[Array, ""] = eqx.field(converter=_arr, default=9.81)
    stroke_min: Float[Array, ""] = eqx.field(converter=_arr, default=-0.1)
    stroke_max: Float[Array, ""] = eqx.field(converter=_arr, default=0.1)
    stop_stiffness: Float[Array, ""] = eqx.field(converter=_arr, default=1e6)
    stop_damping: Float[Array, ""] = eqx.field(converter=_arr, default=200.0)
    speed_limit: Float[Array, ""] = eqx.field(converter=_arr, default=600.0 * 2 * math.pi / 60)
    n_r: int = eqx.field(static=True, default=50)

    def __check_init__(self):
        # Concrete values are checked at once. Traced values (inside jit/vmap/grad) cannot
        # be read here, and an `eqx.error_if` made here would be dead code (its output
        # cannot replace the field), so they pass through: `simulate`, `integrate` and
        # `linear_model` check them at run time (`check_params`).
        concrete = [(name, getattr(self, name)) for name in _CHECKED]
        concrete = [(name, value) for name, value in concrete if _concrete(value)]
        if concrete:
            _check_concrete(concrete)
        if not isinstance(self.n_r, int) or self.n_r <= 0:
            raise ValueError(f"SEAParams.n_r must be a positive int; got {self.n_r!r}")
        if _concrete(self.stroke_min) and _concrete(self.stroke_max):
            problem = _stroke_violation(np.asarray(self.stroke_min), np.asarray(self.stroke_max))
            if problem:
                raise ValueError(problem)

    @property
    def m_out(self) -> Array:
        """Output mass `m2 + m3`, kg (the two output plates move as one body)."""
        return self.m2 + self.m3

    @property
    def screw_ratio(self) -> Array:
        """`lead / (2 pi)`, m/rad: carriage travel per radian of motor rotation."""
        return self.lead / (2 * jnp.pi)

    def replace(self, **changes) -> SEAParams:
        """A copy with some fields changed, e.g. `params.replace(k=100e3)`."""
        unknown = sorted(set(changes) - set(_field_names()))
        if unknown:
            raise ValueError(f"SEAParams has no field(s) {unknown}; fields are {_field_names()}")
        values = {name: getattr(self, name) for name in _field_names()}
        values.update(changes)
        return SEAParams(**values)

    @staticmethod
    def stack(params: list[SEAParams]) -> SEAParams:
        """Stack a list of `SEAParams` (same `n_r`) into one batched `SEAParams`."""
        if not params:
            raise ValueError("SEAParams.stack needs at least one SEAParams; got an empty list")
        import jax

        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


def _field_names() -> list[str]:
    import dataclasses

    return [f.name for f in dataclasses.fields(SEAParams)]


_CHECKED = _POSITIVE + _NON_NEGATIVE + ("stroke_min", "stroke_max")
# What each kind of field must be, for the messages of the run-time (traced) checks.
_RULE = {
    **{name: "finite and > 0" for name in _POSITIVE},
    **{name: "finite and >= 0" for name in _NON_NEGATIVE},
    "efficiency": "finite and in (0, 1]",
    "stroke_min": "finite",
    "stroke_max": "finite",
}
# The fields each model reads (checked at run time where that model is built or run).
LINEAR_FIELDS = ("m1", "m2", "m3", "k", "c1", "c2")
ROTOR_FIELDS = ("lead", "efficiency", "rotor_inertia", "rotor_friction")


def _violation(name: str, v: np.ndarray) -> str | None:
    """The eager message for a concrete field value that breaks its rule, else None."""
    if not np.all(np.isfinite(v)):
        return f"SEAParams.{name} must be finite; got {_show(v)}"
    if name in _POSITIVE and not np.all(v > 0):
        return f"SEAParams.{name} must be > 0; got {_show(v)}"
    if name in _NON_NEGATIVE and not np.all(v >= 0):
        return f"SEAParams.{name} must be >= 0; got {_show(v)}"
    if name == "efficiency" and not np.all(v <= 1):
        return f"SEAParams.efficiency must be in (0, 1]; got {_show(v)}"
    return None


def _stroke_violation(lo: np.ndarray, hi: np.ndarray) -> str | None:
    if not np.all(lo < hi):
        return f"SEAParams.stroke_min must be < stroke_max; got {_show(lo)} and {_show(hi)}"
    return None


def _traced_bad(name: str, v) -> Array:
    """Traced predicate: True where the field breaks its rule (the rule of `_violation`)."""
    bad = ~jnp.isfinite(v)
    if name in _POSITIVE:
        bad = bad | ~(v > 0)
    if name in _NON_NEGATIVE:
        bad = bad | ~(v >= 0)
    if name == "efficiency":
        bad = bad | ~(v <= 1)
    return bad


def _is_traced(x) -> bool:
    import jax

    return isinstance(x, jax.core.Tracer)


def require_unbatched(params, where: str) -> None:
    """Raise a `ValueError` when `params` carries batch axes (`where` takes one actuator).

    Shapes are static, so this check holds under `jit`; under `jax.vmap` the fields
    are scalars and it passes.
    """
    if not isinstance(params, SEAParams):
        raise TypeError(f"`params` must be a SEAParams; got {type(params).__name__}")
    shapes = {name: tuple(jnp.shape(getattr(params, name))) for name in _ARRAY_FIELDS}
    batched = {name: shape for name, shape in shapes.items() if shape != ()}
    if not batched:
        return
    if len(batched) == len(shapes) and len(set(batched.values())) == 1:
        shape = next(iter(batched.values()))
        which = f"every field ({', '.join(list(batched)[:3])}, ...) has shape {shape}"
    else:
        listed = ", ".join(f"{name} {shape}" for name, shape in batched.items())
        which = f"field(s) {listed} have a leading batch axis"
    lead = sorted({shape[0] for shape in batched.values()})
    if len(lead) > 1:
        which += (
            f"; their batch sizes differ ({', '.join(map(str, lead))}), so they are not one batch"
        )
    elif len(set(batched.values())) > 1:
        which += f"; their shapes differ ({', '.join(map(str, sorted(set(batched.values()))))})"
    raise ValueError(
        f"`params` is batched: {where} takes one actuator (every SEAParams field a scalar), "
        f"but {which}. To run a batch, use `jax.vmap`: "
        f"`jax.vmap(lambda p: {where}(p, ...))(batch)` with `batch = SEAParams.stack([...])` "
        "(every field batched alike), or sweep one field with "
        f"`jax.vmap(lambda k: {where}(params.replace(k=k), ...))(ks)`."
    )


def check_params(params, x, fields=None):
    """Check `params`' `fields` (default: all) where they are used; returns `x`.

    Concrete fields that break their rule (also ones that skipped `SEAParams.__init__`,
    e.g. made by `jax.tree_util.tree_map` or an optimiser update) raise a `ValueError`
    at once, as on construction. Traced fields (under `jit`/`vmap`/`grad`) get one
    `eqx.branched_error_if` on `x`, which raises at run time naming the first bad
    field; thread the returned `x` into the computation, or the check is removed as
    dead code. Gradients pass through unchanged. Expects unbatched `params`
    (`require_unbatched` first).
    """
    preds, msgs = param_conditions(params, fields)
    if not preds:
        return x
    import equinox as eqx

    bad = jnp.stack(preds)
    # the first bad field names the message (argmax of a bool vector is its first True)
    return eqx.branched_error_if(x, jnp.any(bad), jnp.argmax(bad), msgs)


def param_conditions(params, fields=None) -> tuple[list, list[str]]:
    """The eager part of `check_params` (raises for concrete fields), and the traced
    predicates (True: bad) with their messages, for a caller to fold into its own one
    run-time check."""
    fields = _CHECKED if fields is None else tuple(fields)
    values = [getattr(params, name) for name in fields]
    traced = [_is_traced(v) for v in values]
    concrete = [(n, v) for n, v, t in zip(fields, values, traced) if not t]
    if concrete:
        _check_concrete(concrete)
    preds, msgs = [], []
    for name, value, is_traced in zip(fields, values, traced):
        if is_traced:
            preds.append(jnp.any(_traced_bad(name, value)))
            msgs.append(
                f"SEAParams.{name} must be {_RULE[name]}; the value is traced (jit, vmap "
                "or grad), so this was checked at run time"
            )
    if "stroke_min" in fields and "stroke_max" in fields:
        lo, hi = params.stroke_min, params.stroke_max
        if _is_traced(lo) or _is_traced(hi):
            preds.append(jnp.any(~(jnp.asarray(lo) < jnp.asarray(hi))))
            msgs.append(
                "SEAParams.stroke_min must be < stroke_max; the values are traced (jit, "
                "vmap or grad), so this was checked at run time"
            )
        else:
            problem = _stroke_violation(np.asarray(lo), np.asarray(hi))
            if problem:
                raise ValueError(problem)
    return preds, msgs


def _check_concrete(named_values) -> None:
    """The rules of `_violation` on concrete fields, vectorised (it runs on every call of
    `simulate`/`linear_model`); the per-field messages only when one fails."""
    try:
        v = np.array([np.asarray(value, dtype=np.float64) for _, value in named_values])
    except (TypeError, ValueError):  # not scalars: field by field
        v = None
    if v is not None and v.ndim == 1:
        names = [name for name, _ in named_values]
        pos = np.array([n in _POSITIVE for n in names])
        nonneg = np.array([n in _NON_NEGATIVE for n in names])
        eff = np.array([n == "efficiency" for n in names])
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(v) & (~pos | (v > 0)) & (~nonneg | (v >= 0)) & (~eff | (v <= 1))
        if ok.all():
            return
    for name, value in named_values:
        problem = _violation(name, np.asarray(value))
        if problem:
            raise ValueError(problem)


_ARRAY_FIELDS = tuple(name for name in _field_names() if name != "n_r")


def _concrete(x) -> bool:
    try:
        np.asarray(x)
        return True
    except Exception:
        return False


def _show(v) -> str:
    v = np.asarray(v)
    return repr(v.item()) if v.ndim == 0 else repr(v)


def forearm_mass_from_body(body_mass, fraction: float = 0.022) -> Array:
    """Forearm mass from body mass, kg: `fraction * body_mass` (2.2 %, paper Sec. 2.3 [29]).

    The paper quotes 2.1 kg for a 70 kg body, but 2.2 % of 70 kg is 1.54 kg (paper_notes.md item 9);
    this function follows the stated fraction.
    """
    return fraction * jnp.asarray(body_mass, dtype=jnp.result_type(float))
