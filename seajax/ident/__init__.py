"""`seajax.ident`: system identification of the SEA and of measured records.

Data (`IOData`, loaders, `split`, excitation signals, `sea_dataset`), linear
identifiers (`n4sid` subspace state space with noise gain, `arx`, `armax`,
`select_order`), the neural identifiers (`nn`: static 2-15-2 or NARX, trained by
Levenberg-Marquardt or Adam; `nss`: a two-tank neural state space with monotone
outflow networks), evaluation (`compare`, metrics), identified models saved and
loaded (`save_models`, `load_model`: NPZ, no pickle) and the paper's model comparison
(`paper_table6`, `plot_comparison`); checks of what a record can identify
(`excitation_order` and the `IdentificationWarning` categories that `identify` issues).
Linear algebra that runs once per data set (QR/SVD/least squares of N4SID and ARX) is
NumPy/SciPy; everything that is differentiated or iterated (ARMAX prediction-error
fit, networks, simulation and prediction of every model) is JAX.
"""

from ._arx import OrderSearch as OrderSearch
from ._arx import PolyModel as PolyModel
from ._arx import armax as armax
from ._arx import arx as arx
from ._arx import select_order as select_order
from ._checks import MIN_SCORED as MIN_SCORED
from ._checks import PE_RTOL as PE_RTOL
from ._checks import SAMPLES_PER_PARAMETER as SAMPLES_PER_PARAMETER
from ._checks import ConstantOutputWarning as ConstantOutputWarning
from ._checks import ExcitationWarning as ExcitationWarning
from ._checks import IdentificationWarning as IdentificationWarning
from ._checks import ShortRecordWarning as ShortRecordWarning
from ._checks import UndefinedScoreWarning as UndefinedScoreWarning
from ._checks import excitation_order as excitation_order
from ._compare import Comparison as Comparison
from ._compare import Scores as Scores
from ._compare import compare as compare
from ._compare import format_scores as format_scores
from ._compare import score as score
from ._data import IOData as IOData
from ._data import experiments as experiments
from ._data import merge as merge
from ._data import split as split
from ._datasets import load_cascaded_tanks as load_cascaded_tanks
from ._datasets import load_emps as load_emps
from ._ensemble import MedianEnsemble as MedianEnsemble
from ._generate import elbow_load as elbow_load
from ._generate import sea_dataset as sea_dataset
from ._identify import FAMILIES as FAMILIES
from ._identify import MODEL_FAMILIES as MODEL_FAMILIES
from ._identify import IdentifyResult as IdentifyResult
from ._identify import identify as identify
from ._loaders import load_csv as load_csv
from ._loaders import load_mat as load_mat
from ._loaders import load_npz as load_npz
from ._loaders import write_csv as write_csv
from ._measured import cascaded_tanks_study as cascaded_tanks_study
from ._measured import closed_loop_pd as closed_loop_pd
from ._measured import emps_study as emps_study
from ._metrics import average_ranks as average_ranks
from ._metrics import fit_percent as fit_percent
from ._metrics import mae as mae
from ._metrics import nrmse as nrmse
from ._metrics import pearson as pearson
from ._metrics import rmse as rmse
from ._metrics import spearman as spearman
from ._network import NNModel as NNModel
from ._neural_ss import NeuralSSFit as NeuralSSFit
from ._neural_ss import NeuralSSModel as NeuralSSModel
from ._neural_ss import NeuralSSParams as NeuralSSParams
from ._neural_ss import neural_ss as neural_ss
from ._nn import NNFit as NNFit
from ._nn import nn as nn
from ._nss import NSSFit as NSSFit
from ._nss import NSSModel as NSSModel
from ._nss import nss as nss
from ._paper import PAPER_SS_FIT as PAPER_SS_FIT
from ._paper import PAPER_TABLE6 as PAPER_TABLE6
from ._paper import Table6Result as Table6Result
from ._paper import paper_figures as paper_figures
from ._paper import paper_table6 as paper_table6
from ._paper import plot_comparison as plot_comparison
from ._saved import MODEL_FILE_FORMAT as MODEL_FILE_FORMAT
from ._saved import ModelFileError as ModelFileError
from ._saved import SavedModels as SavedModels
from ._saved import load_model as load_model
from ._saved import load_models as load_models
from ._saved import save_models as save_models
from ._signals import chirp as chirp
from ._signals import multisine as multisine
from ._signals import prbs as prbs
from ._signals import random_steps as random_steps
from ._statespace import StateSpaceModel as StateSpaceModel
from ._subspace import n4sid as n4sid
