r"""Identified models on disk: `save_models`, `load_models`, `load_model` (NPZ, no pickle).

**The format** (`MODEL_FILE_FORMAT = "seajax.ident_models/1"`): one NumPy `.npz` archive.

- `__meta__`: a 0-d unicode array holding one JSON object: `format`, `chosen` (the
  family `load_model` returns by default), `dt` (s), `input_names`, `output_names`,
  `input_units`, `output_units`, `source` (the estimation record), `validation_source`,
  `scores` (`IdentifyResult.scores()`: free-run and 1-step scores per family, each with
  its horizon and initial-state rule), `orders`, `plant` (what generated the data when it
  is known, e.g. a simulated bench experiment; `null` for measured data), `seajax` (the
  version that wrote it) and `models`: one *spec* per family.
- A spec describes a model's tree: a Module is `{"module": class name, "fields": {name:
  spec}}` (the classes of `seajax.ident`, and `eqx.nn.MLP` / `eqx.nn.Linear`); an array is
  `{"array": key}`, its values stored under that key (`"<family>/<field path>"`, float64,
  the exact bits); numbers, strings and `None` are `{"value": v}`, tuples `{"tuple": [...]}`;
  an `eqx.nn.MLP` also records its sizes and its activation by name (`tanh`).

Read with `numpy.load(path)` (`allow_pickle=False` suffices) and `json.loads(str(f[
"__meta__"]))`: any language with an NPZ reader can use the matrices of a linear model.
A loaded model gives the same predictions as the saved one, bit for bit: the arrays are
the saved bits, and nothing is recomputed on load.

**Errors** (`ModelFileError`, a `ValueError` naming the file): not found, not an NPZ
archive, no `__meta__` or another format, a model class this version does not know, an
array missing or of another shape than its spec, a family not in the file.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import zipfile
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from .._io import atomic_write_bytes
from ._arx import PolyModel
from ._ensemble import MedianEnsemble
from ._network import NNModel
from ._neural_ss import NeuralSSModel, NeuralSSParams
from ._nss import CascadeParams, NSSModel
from ._statespace import StateSpaceModel

__all__ = [
    "MODEL_FILE_FORMAT", "ModelFileError", "SavedModels",
    "save_models", "load_models", "load_model",
]

MODEL_FILE_FORMAT = "seajax.ident_models/1"
_META = "__meta__"
_CLASSES = {c.__name__: c for c in (StateSpaceModel, PolyModel, NNModel, NSSModel, CascadeParams,
                                     NeuralSSModel, NeuralSSParams, MedianEnsemble)}
_ACTIVATIONS = {"tanh": jnp.tanh}


class ModelFileError(ValueError):
    """A model file that cannot be read or written (the message names the file)."""


@dataclasses.dataclass(frozen=True)
class SavedModels:
    """The contents of a model file (`load_models`).

    `models` (`{family: model}`), `chosen` (a family), `dt` (s), `input_names`,
    `output_names`, `input_units`, `output_units` (tuples), `scores` and `orders` (as
    `identify` gave them), `source`, `validation_source`, `plant` (dict or `None`),
    `meta` (the whole JSON object) and `path`. `model` is `models[chosen]`.
    """

    models: dict
    chosen: str
    dt: float
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]
    scores: dict
    orders: dict
    source: str
    validation_source: str
    plant: dict | None
    meta: dict
    path: str

    @property
    def model(self):
        """The chosen model."""
        return self.models[self.chosen]


# ---------------------------------------------------------------------------- encoding


@functools.cache
def _default_final_activation():
    """`eqx.nn.MLP`'s default final activation (the identity), asked of equinox once."""
    return eqx.nn.MLP(1, 1, 1, 0, key=jr.PRNGKey(0)).final_activation


def _encode(obj, key: str, arrays: dict, where: str):
    if isinstance(obj, eqx.nn.MLP):
        act = [n for n, f in _ACTIVATIONS.items() if obj.activation is f]
        if not act or obj.final_activation is not _default_final_activation():
            raise ModelFileError(
                f"{where}: an eqx.nn.MLP with activation {obj.activation!r} and final "
                f"activation {obj.final_activation!r} cannot be saved; supported: activation "
                f"{sorted(_ACTIVATIONS)}, the identity as final activation"
            )
        return {
            "mlp": {k: getattr(obj, k) for k in
                    ("in_size", "out_size", "width_size", "depth", "use_bias", "use_final_bias")},
            "activation": act[0],
            "layers": [_encode(lay, f"{key}.layers[{i}]", arrays, where)
                       for i, lay in enumerate(obj.layers)],
        }  # fmt: skip
    if isinstance(obj, eqx.nn.Linear):
        out = {"linear": [obj.in_features, obj.out_features, obj.use_bias]}
        out["weight"] = _encode(obj.weight, f"{key}.weight", arrays, where)
        out["bias"] = _encode(obj.bias, f"{key}.bias", arrays, where)
        return out
    if isinstance(obj, eqx.Module):
        name = type(obj).__name__
        if _CLASSES.get(name) is not type(obj):
            raise ModelFileError(
                f"{where}: cannot save a {name} (not a model class of seajax.ident: "
                f"{sorted(_CLASSES)})"
            )
        fields = {
            f.name: _encode(getattr(obj, f.name), f"{key}.{f.name}", arrays, where)
            for f in dataclasses.fields(obj)
        }
        return {"module": name, "fields": fields}
    if isinstance(obj, (jax.Array, np.ndarray)):
        arrays[key] = np.asarray(obj)
        return {"array": key}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return {"value": obj}
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return {"value": obj.item()}
    if isinstance(obj, tuple):
        return {"tuple": [_encode(v, f"{key}[{i}]", arrays, where) for i, v in enumerate(obj)]}
    raise ModelFileError(f"{where}: cannot save a field of type {type(obj).__name__} ({key})")


def _decode(spec, arrays, path: Path):
    bad = ModelFileError
    if not isinstance(spec, dict):
        raise bad(f"{path}: a model spec is not a JSON object: {spec!r}")
    if "array" in spec:
        k = spec["array"]
        if k not in arrays:
            raise bad(f"{path}: array {k!r} is missing from the file")
        return jnp.asarray(arrays[k])
    if "value" in spec:
        return spec["value"]
    if "tuple" in spec:
        return tuple(_decode(v, arrays, path) for v in spec["tuple"])
    if "mlp" in spec:
        s = spec["mlp"]
        act = _ACTIVATIONS.get(spec.get("activation"))
        if act is None:
            raise bad(f"{path}: unknown MLP activation {spec.get('activation')!r}")
        mlp = eqx.nn.MLP(s["in_size"], s["out_size"], s["width_size"], s["depth"],
                         activation=act, use_bias=s["use_bias"],
                         use_final_bias=s["use_final_bias"], key=jr.PRNGKey(0))  # fmt: skip
        layers = tuple(_decode(v, arrays, path) for v in spec["layers"])
        if len(layers) != len(mlp.layers):
            raise bad(f"{path}: an MLP of depth {s['depth']} with {len(layers)} layers")
        return eqx.tree_at(lambda m: m.layers, mlp, layers)
    if "linear" in spec:
        n_in, n_out, use_bias = spec["linear"]
        lin = eqx.nn.Linear(n_in, n_out, use_bias=use_bias, key=jr.PRNGKey(0))
        w = _decode(spec["weight"], arrays, path)
        b = _decode(spec["bias"], arrays, path)
        _same_shape(path, "weight", lin.weight, w)
        if use_bias:
            _same_shape(path, "bias", lin.bias, b)
        if not use_bias:
            return eqx.tree_at(lambda m: m.weight, lin, w)
        return eqx.tree_at(lambda m: (m.weight, m.bias), lin, (w, b))
    if "module" in spec:
        cls = _CLASSES.get(spec["module"])
        if cls is None:
            raise bad(
                f"{path}: unknown model class {spec['module']!r} (this seajax reads "
                f"{sorted(_CLASSES)}); was it written by a newer seajax?"
            )
        fields = {f.name: f for f in dataclasses.fields(cls)}
        got = set(spec.get("fields", {}))
        # a field added later with a default (its value in every earlier file) may be absent
        later = {n for n, f in fields.items() if f.default is not dataclasses.MISSING}
        if not (set(fields) - later <= got <= set(fields)):
            raise bad(
                f"{path}: a {cls.__name__} needs fields {sorted(fields)}; the file has "
                f"{sorted(got)}"
            )
        obj = object.__new__(cls)  # the saved values as they are: no converter reruns
        for name in sorted(later - got):  # the default as the constructor would store it
            convert = fields[name].metadata.get("converter", lambda v: v)
            object.__setattr__(obj, name, convert(fields[name].default))
        for name, s in spec["fields"].items():
            object.__setattr__(obj, name, _decode(s, arrays, path))
        return obj
    raise bad(f"{path}: unknown model spec {sorted(spec)}")


def _same_shape(path, what, like, got):
    if got.shape != like.shape:
        raise ModelFileError(f"{path}: {what} has shape {got.shape}; expected {like.shape}")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("seajax")
    except PackageNotFoundError:  # a source tree that is not installed
        return "unknown"


# ---------------------------------------------------------------------------- public


def save_models(
    path,
    models: dict,
    *,
    chosen: str | None = None,
    dt: float,
    input_names=(),
    output_names=(),
    input_units=(),
    output_units=(),
    scores: dict | None = None,
    orders: dict | None = None,
    source: str = "",
    validation_source: str = "",
    plant: dict | None = None,
) -> Path:
    """Write `models` (`{family: model}`) to the NPZ file `path`, atomically (module doc).

    `chosen`: the family `load_model` returns by default (default: the first). The other
    keywords are the data's metadata and the scores, stored as given (`scores`, `orders`
    and `plant` must be JSON-safe). **Returns** the path written.
    """
    path = Path(path)
    if not isinstance(models, dict) or not models:
        raise ValueError(f"`models` must be a non-empty dict {{family: model}}; got {models!r}")
    chosen = next(iter(models)) if chosen is None else chosen
    if chosen not in models:
        raise ValueError(f"`chosen` must be one of {list(models)}; got {chosen!r}")
    arrays: dict = {}
    specs = {fam: _encode(m, fam, arrays, str(path)) for fam, m in models.items()}
    meta = {
        "format": MODEL_FILE_FORMAT, "seajax": _version(), "chosen": chosen, "dt": float(dt),
        "input_names": list(input_names), "output_names": list(output_names),
        "input_units": list(input_units), "output_units": list(output_units),
        "source": source, "validation_source": validation_source,
        "scores": scores or {}, "orders": orders or {}, "plant": plant, "models": specs,
    }  # fmt: skip
    try:
        text = json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: the metadata is not JSON-safe: {e}") from None
    buf = io.BytesIO()
    np.savez(buf, **{_META: np.array(text)}, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_models(path) -> SavedModels:
    """Every model of the file `path` with its metadata (`SavedModels`; module doc)."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            contents = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise ModelFileError(f"{path}: not a seajax model file (an NPZ archive): {e}") from None
    if _META not in contents:
        raise ModelFileError(f"{path}: not a seajax model file (no {_META!r} entry)")
    try:
        meta = json.loads(str(contents.pop(_META)))
    except json.JSONDecodeError as e:
        raise ModelFileError(f"{path}: its {_META!r} entry is not JSON: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FILE_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ModelFileError(f"{path}: format {got!r}; this seajax reads {MODEL_FILE_FORMAT!r}")
    specs = meta.get("models")
    if not isinstance(specs, dict) or not specs:
        raise ModelFileError(f"{path}: the file holds no models")
    models = {fam: _decode(s, contents, path) for fam, s in specs.items()}
    chosen = meta.get("chosen")
    if chosen not in models:
        raise ModelFileError(f"{path}: its chosen family {chosen!r} is not among {list(models)}")
    return SavedModels(
        models=models, chosen=chosen, dt=float(meta["dt"]),
        input_names=tuple(meta.get("input_names", ())),
        output_names=tuple(meta.get("output_names", ())),
        input_units=tuple(meta.get("input_units", ())),
        output_units=tuple(meta.get("output_units", ())),
        scores=meta.get("scores", {}), orders=meta.get("orders", {}),
        source=meta.get("source", ""), validation_source=meta.get("validation_source", ""),
        plant=meta.get("plant"), meta=meta, path=str(path),
    )  # fmt: skip


def load_model(path, family: str | None = None):
    """The model `family` of the file `path` (default: the file's chosen model)."""
    saved = load_models(path)
    if family is None:
        return saved.model
    if family not in saved.models:
        raise ModelFileError(
            f"{saved.path}: no {family!r} model; the file holds {list(saved.models)}"
        )
    return saved.models[family]
