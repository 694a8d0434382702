"""Identified models saved and loaded (`seajax.ident.save_models` / `load_model`): the same
predictions bit for bit, the metadata kept, and every bad file named."""

import json
import zipfile

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from seajax import cli, ident
from seajax.ident import ModelFileError


def _record(seed, n=400):
    """A 2-input, 1-output record of a mildly nonlinear system, with noise."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 2))
    y = np.zeros((n, 1))
    for t in range(2, n):
        y[t] = (0.6 * y[t - 1] - 0.1 * y[t - 2] + 0.5 * u[t - 1, 0] + 0.2 * u[t - 1, 1]
                + 0.3 * np.tanh(u[t - 1, 0]))  # fmt: skip
    y += 0.01 * rng.standard_normal(y.shape)
    return ident.IOData(u, y, 0.01, input_names=["a", "b"], output_names=["y"],
                        input_units=["N", "V"], output_units=["m"], source="rec")  # fmt: skip


def _nss_model():
    """A two-tank neural state-space model with arbitrary (untrained) parameters."""
    k = jr.split(jr.PRNGKey(0), 3)
    p = ident._nss.CascadeParams(
        torricelli=jnp.array([0.3, 0.2]), linear=jnp.array([0.1, -0.2]),
        in_weight=jr.normal(k[0], (2, 3)), bias=jr.normal(k[1], (2, 3)),
        out_weight=jr.normal(k[2], (2, 3)), pump=jnp.array(0.4),
    )  # fmt: skip
    return ident.NSSModel(params=p, level_mean=4.0, level_std=1.5, dt=4.0, substeps=2)


@pytest.fixture(scope="module")
def models():
    tr = _record(0)
    va = _record(1, 150)
    return tr, va, {
        "ss": ident.n4sid(tr, max_order=3, stable=True, detrend=True),
        "arx": ident.arx(tr, na=2, nb=2),
        "armax": ident.armax(tr, na=2, nb=2, nc=1),
        "nn": ident.nn(tr, va, key=jr.PRNGKey(0), na=2, nb=2, hidden=4, epochs=20,
                       linear_bypass=True).model,
    }  # fmt: skip


@pytest.mark.slow
def test_every_family_round_trips_bit_for_bit(models, tmp_path):
    tr, va, ms = models
    path = ident.save_models(tmp_path / "m.npz", ms, chosen="arx", dt=tr.dt,
                             input_names=tr.input_names, output_names=tr.output_names,
                             input_units=tr.input_units, output_units=tr.output_units,
                             scores={"arx": {"fit": 1.5}}, orders={"arx": {"na": 2}},
                             source="rec.csv", plant={"model": "linear"})  # fmt: skip
    saved = ident.load_models(path)
    assert list(saved.models) == list(ms) and saved.chosen == "arx"
    for fam, m in ms.items():
        back = saved.models[fam]
        assert type(back) is type(m)
        assert bool(eqx.tree_equal(back, m))  # arrays, static fields and structure
        for h in (None, 1, 5):
            a, b = m.predict(va, horizon=h), back.predict(va, horizon=h)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert ident.load_model(path) is not None
    np.testing.assert_array_equal(np.asarray(ident.load_model(path).a), np.asarray(ms["arx"].a))
    ss = ident.load_model(path, "ss")
    np.testing.assert_array_equal(np.asarray(ss.A), np.asarray(ms["ss"].A))
    assert saved.dt == tr.dt and saved.input_names == ("a", "b") and saved.output_units == ("m",)
    assert saved.scores == {"arx": {"fit": 1.5}} and saved.orders == {"arx": {"na": 2}}
    assert saved.source == "rec.csv" and saved.plant == {"model": "linear"}
    # the documented layout: NumPy alone reads it, without pickle
    with np.load(path, allow_pickle=False) as f:
        meta = json.loads(str(f["__meta__"]))
        assert meta["format"] == ident.MODEL_FILE_FORMAT
        A = f[meta["models"]["ss"]["fields"]["A"]["array"]]
    np.testing.assert_array_equal(A, np.asarray(ms["ss"].A))


@pytest.mark.slow
def test_the_two_tank_neural_state_space_round_trips(tmp_path):
    m = _nss_model()
    data = ident.IOData(np.linspace(2.0, 5.0, 60), 4.0 + np.sin(np.arange(60) / 9.0), 4.0)
    path = ident.save_models(tmp_path / "nss.npz", {"nss": m}, dt=4.0)
    back = ident.load_model(path)
    assert bool(eqx.tree_equal(back, m))
    np.testing.assert_array_equal(np.asarray(m.predict(data, horizon=None)),
                                  np.asarray(back.predict(data, horizon=None)))  # fmt: skip


def _rewrite(path, out, *, meta=None, drop=None):
    with np.load(path, allow_pickle=False) as f:
        items = {k: f[k] for k in f.files if k != drop}
    if meta is not None:
        items["__meta__"] = np.array(json.dumps(meta(json.loads(str(items["__meta__"])))))
    np.savez(out, **items)
    return out


def test_a_field_with_a_default_absent_from_the_file_loads_as_the_constructor_stores_it(
        models, tmp_path):  # fmt: skip
    """A field added with a default after a file was written loads as its default, through
    the field's converter (here `singular_values`, `()` stored as an empty float array)."""
    _, _, ms = models
    path = ident.save_models(tmp_path / "m.npz", {"ss": ms["ss"]}, dt=ms["ss"].dt)

    def drop(meta):
        del meta["models"]["ss"]["fields"]["singular_values"]
        return meta

    back = ident.load_model(_rewrite(path, tmp_path / "old.npz", meta=drop))
    fresh = ident.StateSpaceModel(A=back.A, B=back.B, C=back.C, D=back.D, K=back.K,
                                  noise_cov=back.noise_cov, u0=back.u0, y0=back.y0, dt=back.dt)
    assert isinstance(back.singular_values, type(fresh.singular_values))
    assert back.singular_values.shape == (0,) == fresh.singular_values.shape
    assert back.singular_values.dtype == fresh.singular_values.dtype
    np.testing.assert_array_equal(np.asarray(back.A), np.asarray(ms["ss"].A))


def test_bad_model_files_are_named(models, tmp_path):
    tr, _, ms = models
    good = ident.save_models(tmp_path / "good.npz", {"arx": ms["arx"]}, dt=tr.dt)
    text = tmp_path / "text.npz"
    text.write_text("not an archive")
    bare = tmp_path / "bare.npz"
    np.savez(bare, x=np.zeros(2))

    def fmt(m):
        return dict(m, format="other/9")

    def cls(m):
        m["models"]["arx"]["module"] = "Alien"
        return m

    cases = [
        (tmp_path / "missing.npz", "model file not found"),
        (text, "not a seajax model file (an NPZ archive)"),
        (bare, "no '__meta__' entry"),
        (_rewrite(good, tmp_path / "fmt.npz", meta=fmt), "format 'other/9'"),
        (_rewrite(good, tmp_path / "cls.npz", meta=cls), "unknown model class 'Alien'"),
        (_rewrite(good, tmp_path / "arr.npz", drop="arx.a"), "array 'arx.a' is missing"),
    ]
    for path, fragment in cases:
        with pytest.raises(ModelFileError) as e:
            ident.load_model(path)
        assert fragment in str(e.value) and path.name in str(e.value), (path, str(e.value))
    with pytest.raises(ModelFileError, match=r"no 'ss' model; the file holds \['arx'\]"):
        ident.load_model(good, "ss")
    assert issubclass(ModelFileError, ValueError)


def test_save_refuses_what_it_cannot_write_and_writes_nothing(models, tmp_path):
    tr, _, ms = models
    with pytest.raises(ValueError, match="`chosen` must be one of"):
        ident.save_models(tmp_path / "a.npz", {"arx": ms["arx"]}, chosen="ss", dt=tr.dt)
    with pytest.raises(ValueError, match="cannot save a IOData"):
        ident.save_models(tmp_path / "b.npz", {"arx": tr}, dt=tr.dt)
    with pytest.raises(ValueError, match="not JSON-safe"):
        ident.save_models(tmp_path / "c.npz", {"arx": ms["arx"]}, dt=tr.dt,
                          scores={"x": float("nan")})  # fmt: skip
    with pytest.raises(ValueError, match="non-empty dict"):
        ident.save_models(tmp_path / "d.npz", {}, dt=tr.dt)
    assert list(tmp_path.iterdir()) == []  # nothing written, no temporary left


def _cli_records(tmp_path):
    paths = []
    for name, seed, n in (("est.csv", 0, 400), ("val.csv", 1, 200)):
        d = _record(seed, n)
        path = tmp_path / name
        np.savetxt(path, np.column_stack([np.asarray(d.u), np.asarray(d.y)]), delimiter=",",
                   header="a,b,y", comments="")  # fmt: skip
        paths.append(path)
    return paths


@pytest.mark.slow
def test_identify_save_writes_the_models_that_it_scored(tmp_path, capsys):
    est, val = _cli_records(tmp_path)
    out, js = tmp_path / "models.npz", tmp_path / "s.json"
    rc = cli.main(["identify", str(est), "--validate", str(val), "--inputs", "a,b",
                   "--outputs", "y", "--ts", "0.01", "--model", "ss,arx", "--json", str(js),
                   "--save", str(out)])  # fmt: skip
    assert rc == 0
    assert f"wrote {out}" in capsys.readouterr().out
    saved = ident.load_models(out)
    scores = json.loads(js.read_text())
    assert saved.scores == scores and list(saved.models) == ["ss", "arx"]
    assert saved.input_names == ("a", "b") and saved.output_names == ("y",) and saved.dt == 0.01
    assert saved.source == "est.csv" and saved.validation_source.endswith("val.csv")
    free = {f: scores[f]["free-run"]["outputs"]["y"]["nrmse_std"] for f in ("ss", "arx")}
    assert saved.chosen == min(free, key=free.get)
    # the loaded models score on the validation record what the command printed
    data = ident.load_csv(val, inputs=["a", "b"], outputs=["y"], dt=0.01)
    for fam in ("ss", "arx"):
        c = ident.compare(saved.models[fam], data, horizon=None, init_samples=10)
        assert c.scores.value("rmse") == pytest.approx(
            scores[fam]["free-run"]["outputs"]["y"]["rmse"], rel=1e-12)


@pytest.mark.parametrize("save, fragment", [
    ("models.txt", "--save: the model file must end in .npz"),
    ("a_file/models.npz", "--save `"),
    ("a_dir.npz", "is a directory"),
])  # fmt: skip
def test_identify_save_path_is_checked_before_the_work(save, fragment, tmp_path, capsys):
    est, _ = _cli_records(tmp_path)
    (tmp_path / "a_file").write_text("a file, not a folder")
    (tmp_path / "a_dir.npz").mkdir()
    rc = cli.main(["identify", str(est), "--inputs", "a,b", "--outputs", "y", "--ts", "0.01",
                   "--model", "arx", "--save", str(tmp_path / save)])  # fmt: skip
    assert rc == 2
    captured = capsys.readouterr()
    assert fragment in captured.err
    assert captured.out == ""  # refused before any fitting
    assert not zipfile.is_zipfile(tmp_path / save)
