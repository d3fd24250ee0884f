from os import PathLike
from typing import Any, Dict, Iterable, List, Literal, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from . import errors as errors
from .errors import (
    DivergenceError as DivergenceError,
    ModelError as ModelError,
    NotConvergedError as NotConvergedError,
    ParasdmError as ParasdmError,
    SettingsError as SettingsError,
    UsageError as UsageError,
)

__version__: str

HardMethod = Literal["policy_iteration", "pi", "value_iteration", "vi",
                     "modified_policy_iteration", "mpi", "soft"]

class DPSolveResult(Dict[str, Any]):
    v: npt.NDArray[np.float64]
    sigma: npt.NDArray[np.int64]
    num_iter: int
    residual: float
    method: str
    epsilon: Optional[float]
    max_iter: int
    P_sigma: sp.csr_matrix
    mc: Any
    policy: npt.NDArray[np.float64]
    inverse_temperature: float
    free_energy: float
    reward_gradient: npt.NDArray[np.float64]

class DiscreteMDP:
    num_states: int
    num_actions: int
    beta: float
    s_indices: npt.NDArray[np.int64]
    a_indices: npt.NDArray[np.int64]
    R: npt.NDArray[np.float64]
    Q: sp.csr_matrix
    def __init__(self, R: npt.ArrayLike, Q: Union[npt.ArrayLike, sp.spmatrix, sp.sparray], beta: float,
                 s_indices: Optional[npt.ArrayLike] = ..., a_indices: Optional[npt.ArrayLike] = ...,
                 weights: Optional[npt.ArrayLike] = ...) -> None: ...
    @property
    def num_sa_pairs(self) -> int: ...
    def solve(self, method: HardMethod = ..., v_init: Optional[npt.ArrayLike] = ...,
              epsilon: Optional[float] = ..., max_iter: Optional[int] = ..., k: int = ...,
              inverse_temperature: Optional[float] = ..., tolerance: Optional[float] = ...,
              parallel: bool = ...) -> DPSolveResult: ...
    def policy_matrix(self, sigma: npt.ArrayLike) -> sp.csr_matrix: ...

class SolveResult:
    model: Optional[str]
    beta: float
    free_energy: float
    states: List[str]
    value: npt.NDArray[np.float64]
    policy: Dict[str, Dict[str, float]]
    gradient: Dict[str, npt.NDArray[np.float64]]
    parameters: Dict[str, npt.NDArray[np.float64]]
    hard_cost: Optional[float]
    hard_policy: Dict[str, Optional[str]]
    iterations: int
    residual: float
    warnings: List[str]
    def to_dict(self) -> Dict[str, Any]: ...

class SimulationResult:
    model: Optional[str]
    stop: Any
    t: npt.NDArray[np.float64]
    free_energy: npt.NDArray[np.float64]
    frames: List[Dict[str, Any]]
    def steps(self, field: str) -> npt.NDArray[np.float64]: ...
    def to_dict(self) -> Dict[str, Any]: ...

class Model:
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Model": ...
    @classmethod
    def from_json(cls, text: str) -> "Model": ...
    def to_dict(self) -> Dict[str, Any]: ...
    def to_json(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def name(self) -> Optional[str]: ...
    def validate(self) -> str: ...
    def solve(self, beta: Optional[float] = ..., method: Optional[str] = ...,
              tolerance: Optional[float] = ..., max_iterations: Optional[int] = ...,
              route: Optional[str] = ...) -> SolveResult: ...
    def anneal(self, method: Optional[str] = ..., tolerance: Optional[float] = ...,
               max_iterations: Optional[int] = ..., route: Optional[str] = ...) -> SolveResult: ...
    def simulate(self, horizon: Optional[float] = ..., beta: Optional[float] = ...) -> SimulationResult: ...
    def parameters(self) -> npt.NDArray[np.float64]: ...
    def gradient(self, beta: Optional[float] = ...) -> npt.NDArray[np.float64]: ...

def load(path: Union[str, PathLike[str]]) -> Model: ...

def sweep(model: Model, grid: Union[Mapping[str, Sequence[Any]], Iterable[Mapping[str, Any]]],
          executor: Any = ..., run: Literal["solve", "simulate"] = ...,
          workers: Optional[int] = ...) -> List[Tuple[Dict[str, Any], Union[SolveResult, SimulationResult]]]: ...
