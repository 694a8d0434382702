"""IOData, loaders (CSV, NPZ, MAT) with their error messages, splits and excitation signals."""

import jax.random as jr
import numpy as np
import pytest
import scipy.io

from seajax import ident


def _write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


def test_csv_roundtrip_and_time_column(tmp_path):
    t = np.arange(50) * 0.1
    rows = np.stack([t, np.sin(t), np.cos(t), t**2], 1)
    p = _write_csv(tmp_path / "ok.csv", ["time", "u", "y1", "y2"], rows)
    d = ident.load_csv(p, inputs=["u"], outputs=["y1", "y2"], time="time")
    assert d.n_samples == 50 and d.n_u == 1 and d.n_y == 2
    assert d.dt == pytest.approx(0.1, rel=1e-12)
    np.testing.assert_allclose(d.y[:, 1], t**2, rtol=0, atol=1e-12)
    assert d.output_names == ("y1", "y2")


def test_csv_errors_name_file_and_column(tmp_path):
    t = np.arange(20) * 0.1
    ok = np.stack([t, np.sin(t), np.cos(t)], 1)
    p = _write_csv(tmp_path / "a.csv", ["t", "u", "y"], ok)
    with pytest.raises(ValueError, match=r"a\.csv: column 'v' not found"):
        ident.load_csv(p, inputs=["v"], outputs=["y"], time="t")
    bad = ok.copy()
    bad[7, 2] = np.nan
    p = _write_csv(tmp_path / "nan.csv", ["t", "u", "y"], bad)
    with pytest.raises(
        ValueError, match=r"nan\.csv: column 'y' has a non-finite value \(nan\) at row 7"
    ):
        ident.load_csv(p, inputs=["u"], outputs=["y"], time="t")
    bad = ok.copy()
    bad[5:, 0] += 0.05
    p = _write_csv(tmp_path / "jit.csv", ["t", "u", "y"], bad)
    with pytest.raises(ValueError, match=r"jit\.csv: column 't' is not uniformly sampled"):
        ident.load_csv(p, inputs=["u"], outputs=["y"], time="t")
    p = tmp_path / "short.csv"
    p.write_text("t,u,y\n0,1,2\n0.1,1\n")
    with pytest.raises(ValueError, match=r"short\.csv: row 1 \(line 3\) has 2 fields"):
        ident.load_csv(p, inputs=["u"], outputs=["y"], time="t")
    p = _write_csv(tmp_path / "nodt.csv", ["u", "y"], ok[:, 1:])
    with pytest.raises(ValueError, match=r"nodt\.csv: give `dt`"):
        ident.load_csv(p, inputs=["u"], outputs=["y"])
    p = tmp_path / "txt.csv"
    p.write_text("u,y\n1,2\n1,abc\n")
    with pytest.raises(ValueError, match=r"txt\.csv: column 'y' has a non-numeric value 'abc'"):
        ident.load_csv(p, inputs=["u"], outputs=["y"], dt=1.0)


def test_npz_loader_and_errors(tmp_path):
    p = tmp_path / "d.npz"
    np.savez(p, u=np.ones((30, 1)), y=np.arange(30.0))
    d = ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.5)
    assert d.n_samples == 30 and d.dt == 0.5
    p = tmp_path / "mismatch.npz"
    np.savez(p, u=np.ones(30), y=np.arange(29.0))
    with pytest.raises(
        ValueError, match=r"mismatch\.npz: column 'y' has 29 samples but column 'u' has 30"
    ):
        ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.5)
    p = tmp_path / "inf.npz"
    y = np.arange(30.0)
    y[3] = np.inf
    np.savez(p, u=np.ones(30), y=y)
    with pytest.raises(
        ValueError, match=r"inf\.npz: column 'y' has a non-finite value \(inf\) at row 3"
    ):
        ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.5)
    p = tmp_path / "obj.npz"
    np.savez(p, u=np.array([{"a": 1}] * 30, dtype=object), y=np.arange(30.0))
    with pytest.raises(ValueError, match=r"obj\.npz: cannot read without pickle"):
        ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.5)


def test_mat_loader_and_errors(tmp_path):
    p = tmp_path / "d.mat"
    t = np.arange(40) * 1e-3
    scipy.io.savemat(p, {"t": t[:, None], "vir": np.sin(t)[:, None], "qm": np.cos(t)[None, :]})
    d = ident.load_mat(p, inputs=["vir"], outputs=["qm"], time="t")
    assert d.n_samples == 40 and d.dt == pytest.approx(1e-3)
    with pytest.raises(ValueError, match=r"d\.mat: column 'qg' not found"):
        ident.load_mat(p, inputs=["vir"], outputs=["qg"], time="t")
    scipy.io.savemat(p, {"t": t[:, None], "vir": np.ones((40, 2)), "qm": t})
    with pytest.raises(ValueError, match=r"d\.mat: column 'vir' must be a vector"):
        ident.load_mat(p, inputs=["vir"], outputs=["qm"], time="t")
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(ValueError, match=r"bad\.mat: not a readable MATLAB file"):
        ident.load_mat(bad, inputs=["vir"], outputs=["qm"], time="t")


def test_iodata_checks_and_split():
    with pytest.raises(ValueError, match="same number of samples"):
        ident.IOData(np.zeros(10), np.zeros(9), 1.0)
    with pytest.raises(ValueError, match="`dt` must be a positive"):
        ident.IOData(np.zeros(10), np.zeros(10), -1.0)
    with pytest.raises(ValueError, match="column 'y' has a non-finite value"):
        ident.IOData(np.zeros(10), np.full(10, np.nan), 1.0, output_names=["y"])
    d = ident.IOData(np.arange(100.0), np.arange(100.0) * 2, 0.1)
    a, b, c = ident.split(d)
    assert (a.n_samples, b.n_samples, c.n_samples) == (70, 15, 15)
    assert float(b.u[0, 0]) == 70.0 and float(c.u[-1, 0]) == 99.0  # time order, no shuffle
    with pytest.raises(ValueError, match="fractions"):
        ident.split(d, (0.5, 0.6))
    with pytest.raises(ValueError, match="same `dt`"):
        ident.merge(d, ident.IOData(np.arange(10.0), np.arange(10.0), 0.2))


def test_shipped_records():
    tanks = ident.load_cascaded_tanks()
    assert tanks.n_samples == 1024 and tanks.dt == 4.0
    emps = ident.load_emps()
    assert emps.data.n_samples == 24841 and emps.data.dt == pytest.approx(1e-3, rel=1e-4)
    assert emps.gtau == pytest.approx(35.15, abs=0.01)


def test_signals():
    key = jr.key(0)
    s = np.asarray(ident.prbs(127 * 3, key=key, n_u=2, clock=3, order=7))
    assert set(np.unique(s)) == {-1.0, 1.0}
    bits = s[::3, 0]
    # a maximum-length sequence of order 7: 64 ones, 63 zeros per period, and its
    # periodic autocorrelation is -1/127 off the peak
    assert np.sum(bits > 0) == 64
    b = bits
    ac = np.array([np.dot(b, np.roll(b, k)) for k in range(1, 127)]) / 127
    np.testing.assert_allclose(ac, -1 / 127, atol=1e-12)
    m = np.asarray(ident.multisine(1000, key=key, dt=0.01, band=(1.0, 5.0), amplitude=2.0))
    assert np.max(np.abs(m)) == pytest.approx(2.0)
    spec = np.abs(np.fft.rfft(m[:, 0]))
    f = np.fft.rfftfreq(1000, 0.01)
    assert np.all(spec[(f < 0.9) | (f > 5.1)] < 1e-9 * spec.max())
    r = np.asarray(ident.random_steps(500, key=key, min_hold=10, max_hold=20, low=2, high=3))
    assert r.min() >= 2 and r.max() <= 3
    runs = np.diff(np.flatnonzero(np.diff(r[:, 0]) != 0))
    assert runs.min() >= 10 and runs.max() <= 20
    c = np.asarray(ident.chirp(1000, dt=1e-3, f0=1.0, f1=20.0))
    assert c.shape == (1000, 1) and np.max(np.abs(c)) <= 1.0
    with pytest.raises(ValueError, match="band"):
        ident.multisine(100, key=key, dt=0.01, band=(10.0, 80.0))
    with pytest.raises(ValueError, match="clock"):
        ident.prbs(100, key=key, clock=0)
    np.testing.assert_array_equal(
        np.asarray(ident.prbs(50, key=key)), np.asarray(ident.prbs(50, key=key))
    )
