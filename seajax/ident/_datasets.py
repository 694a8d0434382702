"""The two measured records shipped with seajax (see `seajax/data/README.md` for sources).

Read with `importlib.resources`, so they work from an installed wheel.
"""

from __future__ import annotations

import importlib.resources as ir

import numpy as np
import scipy.io

from ._data import IOData
from ._loaders import load_csv, load_mat

__all__ = ["load_emps", "load_cascaded_tanks", "EMPSRecord"]


def load_cascaded_tanks() -> IOData:
    """Cascaded tanks (Schoukens et al. 2016): pump voltage `u` (V) -> lower-tank level `y` (V).

    1024 samples at `dt = 4` s (the benchmark's estimation record).
    """
    ref = ir.files("seajax.data").joinpath("cascaded_tanks_estimation.csv")
    with ir.as_file(ref) as path:
        d = load_csv(
            path, inputs=["u"], outputs=["y"], dt=4.0, input_units=["V"], output_units=["V"]
        )
    return _shipped(d, "cascaded_tanks_estimation.csv")


def _shipped(d: IOData, source: str) -> IOData:
    """`d` with `source` the shipped file's name (not the temporary path it was read from)."""
    return IOData(
        d.u,
        d.y,
        d.dt,
        input_names=d.input_names,
        output_names=d.output_names,
        input_units=d.input_units,
        output_units=d.output_units,
        source=source,
    )


class EMPSRecord:
    """The EMPS record: `data` (input `vir` V -> output `qm` m), the reference `qg` (m),
    and the constants `gtau` (N/V), `kp`, `kv` of the position controller
    `vir = kv (kp (qg - qm) - dqm/dt)` (this form matches the record to 0.1 V RMS of a 1.5 V
    RMS signal; the benchmark's own README names the gains but not their arrangement)."""

    def __init__(self, data: IOData, qg: np.ndarray, gtau: float, kp: float, kv: float):
        self.data, self.qg, self.gtau, self.kp, self.kv = data, qg, gtau, kp, kv


def load_emps() -> EMPSRecord:
    """EMPS ball-screw positioning drive (Janot, Gautier, Brunot 2019), 24841 samples at 1 ms."""
    ref = ir.files("seajax.data").joinpath("DATA_EMPS.mat")
    with ir.as_file(ref) as path:
        raw = scipy.io.loadmat(path)
        d = load_mat(
            path, inputs=["vir"], outputs=["qm"], time="t", input_units=["V"], output_units=["m"]
        )
    return EMPSRecord(
        _shipped(d, "DATA_EMPS.mat"),
        np.asarray(raw["qg"], float).ravel(),
        float(raw["gtau"].item()),
        float(raw["kp"].item()),
        float(raw["kv"].item()),
    )
