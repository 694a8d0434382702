"""Bad inputs to `seajax.ident` (loaders, `IOData`, `identify`, scores): one table of cases.

Every row is (name, callable taking `tmp_path`, expected exception or warning class,
message fragment). An exception row passes only if that exception is raised with the
fragment in its message; a warning row only if a warning of that category carrying the
fragment is issued (and nothing is raised). Records are small, in float64, and only
the cheap families (`arx`, small-order `ss`) are fitted.

After the table: records that must load (byte-order mark), JSON-safe scores in every
case, and what the `identify` table shows (n_scored, undefined scores, excitation).
"""

import json
import re
import warnings

import jax.random as jr
import numpy as np
import pytest
import scipy.io
import scipy.signal

from seajax import ident

KEY = jr.key(0)
ARX = dict(key=KEY, models=["arx"], orders=(1, 2))


# ----------------------------------------------------------------------------- records


def _system(n, *, seed=0, u=None):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n) if u is None else np.asarray(u, float)
    y = scipy.signal.lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u, axis=0)
    y = y + 0.01 * rng.standard_normal(y.shape)
    return u, y


def _record(n=300, *, seed=0, u=None, y=None, dt=0.1):
    uu, yy = _system(n, seed=seed, u=u if u is not None and np.ndim(u) == 1 else None)
    if u is not None:
        uu = np.asarray(u, float)
        if uu.ndim == 2:
            yy = _system(n, seed=seed, u=uu.sum(1))[1]
    if y is not None:
        yy = np.asarray(y, float)
    return ident.IOData(uu, yy, dt, source="rec")


def _csv(path, text, encoding="utf-8"):
    path.write_bytes(text.encode(encoding))
    return path


def _good_csv_text(n=40, header="t,u,y"):
    t = np.arange(n) * 0.1
    u, y = _system(n)
    return header + "\n" + "\n".join(f"{a:.6g},{b:.10g},{c:.10g}" for a, b, c in zip(t, u, y))


def _load(p, **kw):
    kw.setdefault("inputs", ["u"])
    kw.setdefault("outputs", ["y"])
    if "dt" not in kw:
        kw.setdefault("time", "t")
    return ident.load_csv(p, **kw)


# ----------------------------------------------------------------------------- loaders


def csv_duplicate_header(tmp):
    p = _csv(tmp / "dup.csv", "t,u,y,u\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n")
    return _load(p)


def csv_binary(tmp):
    p = tmp / "bin.csv"
    np.savez(tmp / "x.npz", u=np.arange(10.0))
    p.write_bytes((tmp / "x.npz").read_bytes())
    return _load(p)


def csv_nul_bytes(tmp):
    p = tmp / "nul.csv"
    p.write_bytes(b"t,u,y\n0,1,2\n\x00\x00\x00\x01\x02")
    return _load(p)


def csv_matlab_file(tmp):
    scipy.io.savemat(tmp / "m.mat", {"u": np.arange(10.0)})
    p = tmp / "mat.csv"
    p.write_bytes((tmp / "m.mat").read_bytes())
    return _load(p)


def csv_not_utf8(tmp):
    p = _csv(tmp / "latin.csv", "t,u,y \xb0C\n0,1,2\n0.1,1,2\n", encoding="latin-1")
    return _load(p, outputs=["y \xb0C"])


def csv_missing_column_close_match(tmp):
    p = _csv(tmp / "miss.csv", _good_csv_text(header="t,u,y_meas"))
    return _load(p, outputs=["y_mes"])


def csv_missing_column_lists_available(tmp):
    p = _csv(tmp / "miss2.csv", _good_csv_text())
    return _load(p, inputs=["pump"])


def csv_wrong_delimiter(tmp):
    p = _csv(tmp / "semi.csv", _good_csv_text().replace(",", ";"))
    return _load(p)


def csv_nan(tmp):
    text = _good_csv_text().splitlines()
    f = text[8].split(",")
    f[2] = "nan"
    text[8] = ",".join(f)  # data row 7, line 9 of the file
    return _load(_csv(tmp / "nan.csv", "\n".join(text)))


def csv_inf(tmp):
    text = _good_csv_text().splitlines()
    f = text[4].split(",")
    f[1] = "-inf"
    text[4] = ",".join(f)
    return _load(_csv(tmp / "inf.csv", "\n".join(text)))


def csv_empty_field(tmp):
    return _load(_csv(tmp / "hole.csv", "t,u,y\n0,1,2\n0.1,,2\n0.2,1,2\n"))


def csv_non_numeric(tmp):
    return _load(_csv(tmp / "txt.csv", "t,u,y\n0,1,2\n0.1,1,abc\n0.2,1,2\n"))


def csv_ragged_row(tmp):
    return _load(_csv(tmp / "ragged.csv", "t,u,y\n0,1,2\n0.1,1\n0.2,1,2\n"))


def csv_empty(tmp):
    return _load(_csv(tmp / "empty.csv", ""))


def csv_header_only(tmp):
    return _load(_csv(tmp / "head.csv", "t,u,y\n"))


def csv_nonuniform_time(tmp):
    text = "t,u,y\n" + "\n".join(
        f"{t:.3f},{i % 3},{i % 5}"
        for i, t in enumerate(np.r_[np.arange(10) * 0.1, 1.05 + np.arange(10) * 0.1])
    )
    return _load(_csv(tmp / "jitter.csv", text))


def csv_time_decreasing(tmp):
    text = "t,u,y\n" + "\n".join(f"{-0.1 * i:.3f},{i % 3},{i % 5}" for i in range(20))
    return _load(_csv(tmp / "back.csv", text))


def csv_repeated_time(tmp):
    t = np.arange(20) * 0.1
    t[6] = t[5]
    text = "t,u,y\n" + "\n".join(f"{a:.3f},{i % 3},{i % 5}" for i, a in enumerate(t))
    return _load(_csv(tmp / "rep.csv", text))


def csv_dt_disagrees(tmp):
    return _load(_csv(tmp / "dt.csv", _good_csv_text()), time="t", dt=0.2)


def csv_no_sampling(tmp):
    return ident.load_csv(_csv(tmp / "nodt.csv", _good_csv_text()), inputs=["u"], outputs=["y"])


def csv_input_is_output(tmp):
    return _load(_csv(tmp / "same.csv", _good_csv_text()), inputs=["u"], outputs=["u"])


def csv_input_listed_twice(tmp):
    return _load(_csv(tmp / "twice.csv", _good_csv_text()), inputs=["u", "u"])


def csv_time_as_input(tmp):
    return _load(_csv(tmp / "tin.csv", _good_csv_text()), inputs=["t"])


def csv_inputs_as_string(tmp):
    return _load(_csv(tmp / "str.csv", _good_csv_text()), inputs="u")


def csv_negative_dt(tmp):
    return _load(_csv(tmp / "neg.csv", _good_csv_text()), dt=-0.1)


def csv_unknown_encoding(tmp):
    return _load(_csv(tmp / "enc.csv", _good_csv_text()), encoding="no-such-codec")


def csv_column_name_not_str(tmp):
    return _load(_csv(tmp / "int.csv", _good_csv_text()), inputs=[1])


def npz_text_file(tmp):
    p = _csv(tmp / "text.npz", _good_csv_text())
    return ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.1)


def npz_single_npy(tmp):
    p = tmp / "one.npz"
    with open(p, "wb") as fh:
        np.save(fh, np.arange(10.0))
    return ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.1)


def npz_complex(tmp):
    p = tmp / "cplx.npz"
    np.savez(p, u=np.arange(10.0) + 1j, y=np.arange(10.0))
    return ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.1)


def npz_missing_close_match(tmp):
    p = tmp / "m.npz"
    np.savez(p, voltage=np.arange(10.0), y=np.arange(10.0))
    return ident.load_npz(p, inputs=["Voltage"], outputs=["y"], dt=0.1)


def npz_nan(tmp):
    y = np.arange(10.0)
    y[4] = np.nan
    p = tmp / "nan.npz"
    np.savez(p, u=np.arange(10.0), y=y)
    return ident.load_npz(p, inputs=["u"], outputs=["y"], dt=0.1)


def mat_v73(tmp):
    p = tmp / "v73.mat"
    p.write_bytes(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(512, b" ") + b"\x89HDF\r\n\x1a\n")
    return ident.load_mat(p, inputs=["u"], outputs=["y"], dt=0.1)


def mat_garbage(tmp):
    p = tmp / "junk.mat"
    p.write_bytes(b"not a mat file at all" * 10)
    return ident.load_mat(p, inputs=["u"], outputs=["y"], dt=0.1)


def mat_complex(tmp):
    p = tmp / "c.mat"
    scipy.io.savemat(p, {"u": np.arange(10.0) + 2j, "y": np.arange(10.0)})
    return ident.load_mat(p, inputs=["u"], outputs=["y"], dt=0.1)


def mat_text_variable(tmp):
    p = tmp / "s.mat"
    scipy.io.savemat(p, {"u": "hello", "y": np.arange(10.0)})
    return ident.load_mat(p, inputs=["u"], outputs=["y"], dt=0.1)


# ----------------------------------------------------------------------------- IOData


def iodata_nan(tmp):
    return ident.IOData(np.zeros(10), np.r_[np.zeros(9), np.nan], 1.0, output_names=["pos"])


def iodata_bad_dt(tmp):
    return ident.IOData(np.zeros(10), np.zeros(10), float("nan"))


def iodata_length_mismatch(tmp):
    return ident.IOData(np.zeros(10), np.zeros(9), 1.0)


# ----------------------------------------------------------------------------- identify


def id_zero_input(tmp):
    return ident.identify(_record(u=np.zeros(300)), **ARX)


def id_constant_input(tmp):
    return ident.identify(_record(u=np.full(300, 2.5)), **ARX)


def id_constant_input_in_estimation_block(tmp):
    u = np.r_[np.ones(220), np.random.default_rng(1).standard_normal(80)]
    return ident.identify(_record(u=u), **ARX)


def id_one_constant_input_of_two(tmp):
    u = np.stack([np.random.default_rng(1).standard_normal(300), np.zeros(300)], 1)
    d = ident.IOData(u, _system(300)[1], 0.1, input_names=["pump", "valve"])
    return ident.identify(d, **ARX)


def id_sine_input(tmp):  # a zero-mean sine is persistently exciting of order 2 only
    u = np.sin(2 * np.pi * np.arange(400) / 20)  # whole periods in every block
    return ident.identify(_record(400, u=u), key=KEY, models=["arx"], orders=(3,))


def id_sine_input_ss(tmp):
    u = np.sin(2 * np.pi * np.arange(400) / 20)
    return ident.identify(_record(400, u=u), key=KEY, models=["ss"], max_order=3)


def id_collinear_inputs(tmp):
    w = np.random.default_rng(1).standard_normal(300)
    d = ident.IOData(np.stack([w, -2 * w], 1), _system(300, u=w)[1], 0.1)
    return ident.identify(d, key=KEY, models=["arx"], orders=(2,))


def id_one_constant_output_of_two(tmp):
    u, y = _system(300)
    d = ident.IOData(u, np.stack([y, np.full(300, -1.5)], 1), 0.1, output_names=["pos", "temp"])
    return ident.identify(d, **ARX)


def id_empty_record(tmp):
    return ident.identify(ident.IOData(np.zeros(0), np.zeros(0), 0.1, source="none"), **ARX)


def id_models_as_string(tmp):
    return ident.identify(_record(), key=KEY, models="arx")


def id_detrend_not_bool(tmp):
    return ident.identify(_record(), key=KEY, models=["arx"], detrend="yes")


def compare_record_too_short(tmp):
    m = ident.arx(_record(), na=2, nb=2)
    return ident.compare(m, _record(8), init_samples=7)


def id_constant_output(tmp):
    return ident.identify(_record(y=np.ones(300)), **ARX)


def id_constant_output_ss(tmp):  # n4sid used to raise a raw LinAlgError
    return ident.identify(_record(y=np.ones(300)), key=KEY, models=["ss"], max_order=2)


def id_constant_output_undefined_fit(tmp):
    return ident.identify(_record(y=np.ones(300)), **ARX)


def id_constant_validation_output(tmp):
    va = ident.IOData(np.random.default_rng(2).standard_normal(100), np.full(100, 3.0), 0.1)
    return ident.identify(_record(), va, **ARX)


def id_20_samples(tmp):
    return ident.identify(_record(20), **ARX)


def id_few_samples_per_parameter(tmp):
    return ident.identify(_record(60), key=KEY, models=["arx"], orders=(4,))


def id_too_short(tmp):
    return ident.identify(_record(8), **ARX)


def id_too_short_for_ss(tmp):
    return ident.identify(_record(40), key=KEY, models=["ss"], max_order=8)


def id_validation_too_short(tmp):
    return ident.identify(_record(), _record(2), **ARX)


def id_validation_other_dt(tmp):
    return ident.identify(_record(), _record(100, dt=0.2), **ARX)


def id_validation_other_shape(tmp):
    va = ident.IOData(np.zeros((50, 2)), np.zeros(50), 0.1)
    return ident.identify(_record(), va, **ARX)


def id_unknown_family(tmp):
    return ident.identify(_record(), key=KEY, models=["gp"])


def id_orders_empty(tmp):
    return ident.identify(_record(), key=KEY, models=["arx"], orders=())


def id_orders_zero(tmp):
    return ident.identify(_record(), key=KEY, models=["arx"], orders=(0, 1))


def id_max_order_zero(tmp):
    return ident.identify(_record(), key=KEY, models=["ss"], max_order=0)


def id_epochs_zero(tmp):
    return ident.identify(_record(), key=KEY, models=["nn"], nn_epochs=0)


def id_not_iodata(tmp):
    return ident.identify(np.zeros((100, 2)), key=KEY, models=["arx"])


# ----------------------------------------------------------------------------- scores


def score_constant_output(tmp):
    return ident.score(np.ones(20), np.ones(20) + 0.1, horizon="free-run", initial="x0 = 0")


def score_diverged_model(tmp):
    yh = np.r_[np.zeros(10), np.inf, np.zeros(9)]
    return ident.score(np.arange(20.0), yh, horizon="free-run", initial="x0 = 0")


def score_constant_model_output(tmp):
    return ident.score(np.arange(20.0), np.zeros(20), horizon="1-step", initial="x0 = 0")


CASES = [
    # loaders
    (
        "csv duplicated header",
        csv_duplicate_header,
        ValueError,
        "dup.csv: duplicated column name 'u' in the header (fields 2 and 4)",
    ),
    ("csv binary (npz bytes)", csv_binary, ValueError, "bin.csv: not a text CSV"),
    ("csv NUL bytes", csv_nul_bytes, ValueError, "nul.csv: not a text CSV"),
    ("csv holding a MAT file", csv_matlab_file, ValueError, "looks like a MATLAB .mat file"),
    ("csv not UTF-8", csv_not_utf8, ValueError, "latin.csv: not UTF-8 text"),
    (
        "csv missing column, close match",
        csv_missing_column_close_match,
        ValueError,
        "miss.csv: column 'y_mes' not found; did you mean 'y_meas'? (available columns: "
        "['t', 'u', 'y_meas'])",
    ),
    (
        "csv missing column, available listed",
        csv_missing_column_lists_available,
        ValueError,
        "miss2.csv: column 'pump' not found; available columns: ['t', 'u', 'y']",
    ),
    ("csv wrong delimiter", csv_wrong_delimiter, ValueError, "delimiter=';'"),
    (
        "csv NaN",
        csv_nan,
        ValueError,
        "nan.csv: column 'y' has a non-finite value (nan) at row 7 (line 9)",
    ),
    (
        "csv inf",
        csv_inf,
        ValueError,
        "inf.csv: column 'u' has a non-finite value (-inf) at row 3 (line 5)",
    ),
    (
        "csv empty field",
        csv_empty_field,
        ValueError,
        "hole.csv: column 'u' has an empty value at row 1 (line 3)",
    ),
    (
        "csv non-numeric",
        csv_non_numeric,
        ValueError,
        "txt.csv: column 'y' has a non-numeric value 'abc' at row 1 (line 3)",
    ),
    (
        "csv ragged row",
        csv_ragged_row,
        ValueError,
        "ragged.csv: row 1 (line 3) has 2 fields but the header has 3",
    ),
    ("csv empty file", csv_empty, ValueError, "empty.csv: empty file"),
    ("csv header only", csv_header_only, ValueError, "head.csv: need at least 2 samples; got 0"),
    (
        "csv non-uniform time",
        csv_nonuniform_time,
        ValueError,
        "jitter.csv: column 't' is not uniformly sampled",
    ),
    (
        "csv decreasing time",
        csv_time_decreasing,
        ValueError,
        "back.csv: column 't' is not increasing",
    ),
    (
        "csv repeated time stamp",
        csv_repeated_time,
        ValueError,
        "rep.csv: column 't' is not uniformly sampled: step 0 s at row 6",
    ),
    ("csv dt disagrees with time", csv_dt_disagrees, ValueError, "dt.csv: `dt`=0.2 disagrees"),
    ("csv no sampling given", csv_no_sampling, ValueError, "nodt.csv: give `dt`"),
    (
        "csv input is also output",
        csv_input_is_output,
        ValueError,
        "same.csv: column 'u' is both an input and an output",
    ),
    (
        "csv input listed twice",
        csv_input_listed_twice,
        ValueError,
        "twice.csv: column 'u' is listed twice in `inputs`",
    ),
    (
        "csv time column as input",
        csv_time_as_input,
        ValueError,
        "tin.csv: column 't' is the time column and an input",
    ),
    (
        "csv inputs given as a string",
        csv_inputs_as_string,
        ValueError,
        "`inputs` and `outputs` must be sequences of column names; got 'u'",
    ),
    (
        "csv negative dt",
        csv_negative_dt,
        ValueError,
        "neg.csv: `dt` must be a positive finite number of seconds; got -0.1",
    ),
    (
        "csv unknown encoding",
        csv_unknown_encoding,
        ValueError,
        "`encoding` 'no-such-codec' is not a known text encoding",
    ),
    (
        "csv column name not a str",
        csv_column_name_not_str,
        ValueError,
        "`inputs` must hold column names (str); got 1",
    ),
    ("npz holding text", npz_text_file, ValueError, "text.npz: not a NumPy .npz archive"),
    (
        "npz holding one .npy array",
        npz_single_npy,
        ValueError,
        "one.npz: a single .npy array, not an .npz archive",
    ),
    ("npz complex column", npz_complex, ValueError, "cplx.npz: column 'u' is complex"),
    (
        "npz missing column, close match",
        npz_missing_close_match,
        ValueError,
        "m.npz: column 'Voltage' not found; did you mean 'voltage'?",
    ),
    ("npz NaN", npz_nan, ValueError, "nan.npz: column 'y' has a non-finite value (nan) at row 4"),
    ("mat v7.3 (HDF5)", mat_v73, ValueError, "v73.mat: a MATLAB v7.3 (HDF5) file"),
    ("mat garbage", mat_garbage, ValueError, "junk.mat: not a readable MATLAB file"),
    ("mat complex variable", mat_complex, ValueError, "c.mat: column 'u' is complex"),
    ("mat text variable", mat_text_variable, ValueError, "s.mat: column 'u' is not numeric"),
    # IOData
    ("IOData NaN", iodata_nan, ValueError, "column 'pos' has a non-finite value (nan) at row 9"),
    ("IOData NaN dt", iodata_bad_dt, ValueError, "`dt` must be a positive finite number"),
    ("IOData length mismatch", iodata_length_mismatch, ValueError, "same number of samples"),
    # identify: excitation
    (
        "zero input",
        id_zero_input,
        ValueError,
        "rec: input column 'u1' is constant (0) over all 300 samples",
    ),
    (
        "constant input",
        id_constant_input,
        ValueError,
        "rec: input column 'u1' is constant (2.5) over all 300 samples",
    ),
    (
        "input constant in the estimation block",
        id_constant_input_in_estimation_block,
        ValueError,
        "input column 'u1' is constant (1) over the estimation block (samples 0:210",
    ),
    (
        "one of two inputs constant",
        id_one_constant_input_of_two,
        ValueError,
        "input column 'valve' is constant (0)",
    ),
    (
        "sine input, arx nb=3",
        id_sine_input,
        ident.ExcitationWarning,
        "input column 'u1' is not persistently exciting of order 3",
    ),
    (
        "sine input, ss",
        id_sine_input_ss,
        ident.ExcitationWarning,
        "input column 'u1' is not persistently exciting of order",
    ),
    (
        "collinear inputs",
        id_collinear_inputs,
        ident.ExcitationWarning,
        "inputs ('u1', 'u2') jointly are not persistently exciting of order 2: on the estimation "
        "block (samples 0:210 of 300) they are jointly of order 0",
    ),
    # identify: constant output
    (
        "constant output",
        id_constant_output,
        ident.ConstantOutputWarning,
        "output column 'y1' is constant (1) over the estimation block",
    ),
    (
        "constant output, ss",
        id_constant_output_ss,
        ident.ConstantOutputWarning,
        "output column 'y1' is constant (1)",
    ),
    (
        "constant output: fit undefined",
        id_constant_output_undefined_fit,
        ident.UndefinedScoreWarning,
        "fit, nrmse_range, nrmse_std, pearson, spearman undefined",
    ),
    (
        "one of two outputs constant",
        id_one_constant_output_of_two,
        ident.ConstantOutputWarning,
        "output column 'temp' is constant (-1.5) over the estimation block",
    ),
    (
        "constant validation output",
        id_constant_validation_output,
        ident.UndefinedScoreWarning,
        "the measured output 'y1' is constant (3) over the 90 scored samples",
    ),
    # identify: record length
    (
        "20-sample record",
        id_20_samples,
        ident.ShortRecordWarning,
        "scores are computed on 2 samples",
    ),
    (
        "few samples per parameter",
        id_few_samples_per_parameter,
        ident.ShortRecordWarning,
        "arx (8 parameters) is fitted on 42 estimation samples",
    ),
    (
        "record too short",
        id_too_short,
        ValueError,
        "rec: the record has 8 samples; identify needs at least 17",
    ),
    (
        "record too short for ss",
        id_too_short_for_ss,
        ValueError,
        "ss needs 42 estimation samples (n4sid, max_order=8",
    ),
    (
        "empty record",
        id_empty_record,
        ValueError,
        "none: the record has 0 samples; identify needs at least 17",
    ),
    (
        "compare on a record too short to score",
        compare_record_too_short,
        ValueError,
        "`data` (rec) has 8 samples; scoring needs at least 9",
    ),
    (
        "validation too short",
        id_validation_too_short,
        ValueError,
        "`validation` (rec) has 2 samples; scoring needs at least 3",
    ),
    (
        "validation other dt",
        id_validation_other_dt,
        ValueError,
        "`validation` must have the sample time of `data` (dt=0.1 s); got dt=0.2 s",
    ),
    (
        "validation other shape",
        id_validation_other_shape,
        ValueError,
        "`validation` must have n_u=1, n_y=1; got 2, 1",
    ),
    # identify: arguments
    ("unknown family", id_unknown_family, ValueError, "`models` must be a non-empty subset"),
    (
        "models as a string",
        id_models_as_string,
        ValueError,
        "`models` must be a sequence of family names",
    ),
    (
        "detrend not a bool",
        id_detrend_not_bool,
        ValueError,
        "`detrend` must be True or False; got 'yes'",
    ),
    (
        "orders empty",
        id_orders_empty,
        ValueError,
        "`orders` must be a non-empty sequence of ints >= 1; got ()",
    ),
    (
        "orders with 0",
        id_orders_zero,
        ValueError,
        "`orders` must be a non-empty sequence of ints >= 1; got (0, 1)",
    ),
    ("max_order 0", id_max_order_zero, ValueError, "`max_order` must be an int >= 1; got 0"),
    ("nn_epochs 0", id_epochs_zero, ValueError, "`nn_epochs` must be an int >= 1; got 0"),
    ("data not IOData", id_not_iodata, ValueError, "`data` must be an IOData; got ndarray"),
    (
        "tanks study with zero epochs",
        lambda tmp: ident.cascaded_tanks_study(key=jr.PRNGKey(0), epochs=0),
        ValueError,
        "`epochs` must be an int >= 1; got 0",
    ),
    # scores
    (
        "score of a constant output",
        score_constant_output,
        ident.UndefinedScoreWarning,
        "the measured output 'y1' is constant (1) over the 20 scored samples",
    ),
    (
        "score of a diverged model",
        score_diverged_model,
        ident.UndefinedScoreWarning,
        "the model output is not finite (inf at sample 10)",
    ),
    (
        "score of a constant model output",
        score_constant_model_output,
        ident.UndefinedScoreWarning,
        "the model output is constant (0)",
    ),
]


@pytest.mark.parametrize(("name", "fn", "expected", "fragment"), CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, name, fn, expected, fragment):
    if issubclass(expected, Warning):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fn(tmp_path)
        got = [(w.category.__name__, str(w.message)) for w in caught]
        assert any(
            issubclass(w.category, expected) and fragment in str(w.message) for w in caught
        ), f"no {expected.__name__} containing {fragment!r}; got {got}"
    else:
        with pytest.raises(expected, match=re.escape(fragment)):
            fn(tmp_path)


def test_case_table_is_complete():
    names = [c[0] for c in CASES]
    assert len(names) == len(set(names)) and len(CASES) >= 60


# ----------------------------------------------------------------------------- loads fine


def test_csv_with_byte_order_mark_loads(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + _good_csv_text().encode())
    d = ident.load_csv(p, inputs=["u"], outputs=["y"], time="t")
    assert d.n_samples == 40 and d.dt == pytest.approx(0.1)
    # and with CRLF line ends (Excel's "CSV UTF-8")
    p.write_bytes(b"\xef\xbb\xbf" + _good_csv_text().replace("\n", "\r\n").encode())
    assert ident.load_csv(p, inputs=["u"], outputs=["y"], time="t").n_samples == 40
    # UTF-16 with its byte-order mark (Excel's "Unicode text", with commas)
    p.write_bytes(_good_csv_text().encode("utf-16"))
    assert ident.load_csv(p, inputs=["u"], outputs=["y"], time="t").n_samples == 40


def test_csv_other_encoding_by_argument(tmp_path):
    p = _csv(tmp_path / "latin.csv", "t,u,y \xb0C\n0,1,2\n0.1,1,3\n", encoding="latin-1")
    d = ident.load_csv(p, inputs=["u"], outputs=["y \xb0C"], time="t", encoding="latin-1")
    assert d.output_names == ("y \xb0C",) and d.n_samples == 2


# ----------------------------------------------------------------------------- JSON, table

JSON_CASES = [
    id_constant_output,
    id_constant_validation_output,
    id_20_samples,
    id_sine_input,
    id_collinear_inputs,
]


@pytest.mark.parametrize("fn", JSON_CASES, ids=[f.__name__ for f in JSON_CASES])
def test_scores_are_json_safe(tmp_path, fn):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ident.IdentificationWarning)
        res = fn(tmp_path)
    text = json.dumps(res.scores(), allow_nan=False)
    back = json.loads(text)
    for fam, s in back.items():
        assert s["free-run"]["n_scored"] >= 2
        for h in ("free-run", "1-step"):
            for out in s[h]["outputs"].values():
                for k, v in out.items():
                    if k != "undefined":
                        assert v is None or np.isfinite(v)
                for k in out["undefined"]:
                    assert out[k] is None


def test_constant_output_scores_none_with_reason(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ident.IdentificationWarning)
        res = id_constant_validation_output(tmp_path)
    out = res.scores()["arx"]["free-run"]["outputs"]["y1"]
    assert out["fit"] is None and "constant" in out["undefined"]["fit"]
    assert out["rmse"] is not None and np.isfinite(out["rmse"])  # RMSE stays defined
    assert out["mae"] is not None
    table = res.table()
    assert "n/a" in table and re.search(r"\bfit\b[^\n]*undefined", table)
    assert "nan" not in table.lower()
    assert any("constant" in w for w in res.warnings)


def test_table_shows_n_scored_and_warnings(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ident.IdentificationWarning)
        res = id_20_samples(tmp_path)
    table = res.table()
    assert "n_scored" in table.splitlines()[0]
    row = next(ln for ln in table.splitlines() if ln.startswith("arx"))
    assert re.search(r"\s2\s", row)
    assert res.scores()["arx"]["free-run"]["n_scored"] == 2
    assert "ShortRecordWarning" in table and "2 samples" in table
    assert any("2 samples" in w for w in res.scores()["arx"]["warnings"])


def test_table_and_result_record_excitation(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ident.IdentificationWarning)
        res = id_sine_input(tmp_path)
    assert res.excitation["inputs"]["u1"] == 2
    assert res.excitation["needed"]["arx"] == 3
    s = res.scores()["arx"]["excitation"]
    assert s == {"needed": 3, "found": 2, "ok": False}
    table = res.table()
    assert "persistently exciting of order 2" in table and "ExcitationWarning" in table


@pytest.mark.slow
def test_good_record_gives_no_identification_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ident.IdentificationWarning)
        res = ident.identify(_record(600), key=KEY, models=["ss", "arx"], max_order=3, orders=(2,))
    assert res.warnings == ()
    assert all(v["ok"] for v in (res.scores()[f]["excitation"] for f in ("ss", "arx")))
    json.dumps(res.scores(), allow_nan=False)


def test_excitation_order():
    rng = np.random.default_rng(0)
    w = 2 * np.pi * np.arange(500) / 25  # 20 whole periods: zero mean
    u = np.stack([np.sin(w), rng.standard_normal(500), np.sin(w + 1.0)], 1)
    d = ident.IOData(u, np.zeros(500), 1.0, input_names=["s", "w", "s2"])
    e = ident.excitation_order(d, max_order=6)
    assert e["inputs"] == {"s": 2, "w": 6, "s2": 2}
    assert e["joint"] == 1 and e["checked_up_to"] == 6  # s2(t) is in the span of s(t), s(t-1)
    e = ident.excitation_order(ident.IOData(u[:, :2], np.zeros(500), 1.0), max_order=6)
    assert e["joint"] == 2
    # a sine with an offset spans sin, cos and 1: order 3 without detrending
    e = ident.excitation_order(
        ident.IOData(u[:, 0] + 1.0, np.zeros(500), 1.0), max_order=6, detrend=False
    )
    assert e["inputs"] == {"u1": 3}
    e = ident.excitation_order(ident.IOData(np.ones(50), np.zeros(50), 1.0), max_order=6)
    assert e["inputs"] == {"u1": 0} and e["joint"] == 0
    with pytest.raises(ValueError, match="`max_order` must be an int >= 1"):
        ident.excitation_order(d, max_order=0)


def test_fit_percent_of_constant_output_is_nan_not_inf():
    f = np.asarray(ident.fit_percent(np.ones(10), np.ones(10) + 1.0))
    assert np.isnan(f).all()
