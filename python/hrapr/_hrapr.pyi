"""Type stubs of the compiled module (see ``hrapr/__init__.py`` for the conventions)."""

import os
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

PathLike = Union[str, "os.PathLike[str]"]
FloatArray = npt.NDArray[np.floating[Any]]
Poses = Tuple[List[str], FloatArray, FloatArray]
PoseSet = Union[PathLike, Poses]
Scores = Union[PathLike, Tuple[List[str], FloatArray]]

class HraprError(Exception):
    """A file hrapr could not read or a result it could not compute; the message names the file, line and field."""

class FeatureDb:
    """The database of training poses and embeddings that S retrieves from."""

    @staticmethod
    def build(
        positions: FloatArray,
        quaternions: FloatArray,
        embeddings: FloatArray,
        names: Optional[List[str]] = None,
        dtype: str = "f32",
        scene: str = "unknown",
        extractor: str = "unknown",
    ) -> "FeatureDb": ...
    @staticmethod
    def load(path: PathLike) -> "FeatureDb": ...
    def save(self, path: PathLike) -> None: ...
    def __len__(self) -> int: ...
    @property
    def dim(self) -> int: ...
    @property
    def dtype(self) -> str: ...
    @property
    def names(self) -> List[str]: ...
    @property
    def positions(self) -> npt.NDArray[np.float64]: ...
    def score(
        self, positions: FloatArray, embeddings: FloatArray, dth: float = 0.2
    ) -> npt.NDArray[np.float32]:
        """S per query: max cosine similarity with the entries within dth of its position, 0 where none is."""

def evaluate(
    gt: PoseSet,
    predictions: PoseSet,
    similarity: Optional[Scores] = None,
    gamma: Optional[float] = None,
    refined: Optional[Mapping[int, PoseSet]] = None,
    hs_steps: Optional[int] = None,
    ls_steps: Optional[int] = None,
) -> Dict[str, Any]:
    """The report of ``hrapr eval --json``, with exactly its keys."""

def read_poses(path: PathLike, format: str = "hrapr") -> Tuple[List[str], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def read_confidence(path: PathLike, format: str) -> Tuple[List[str], npt.NDArray[np.float64]]: ...
def write_poses(
    path: PathLike,
    names: List[str],
    positions: FloatArray,
    quaternions: FloatArray,
    format: str = "hrapr",
    confidence: Optional[FloatArray] = None,
    scene: Optional[str] = None,
    image_size: Optional[Tuple[int, int]] = None,
    intrinsics: Optional[Tuple[float, float, float, float]] = None,
) -> None: ...
def read_similarity(path: PathLike) -> Tuple[List[str], npt.NDArray[np.float64]]: ...
def write_similarity(path: PathLike, names: List[str], scores: FloatArray) -> None: ...
def formats() -> List[str]: ...
