# Stubs of the Rust extension `sempose._geom` (checked by mypy.stubtest in `make test`).
# One section per binding module of crates/sempose-py/src; keep each section to its owner.
from typing import TypeAlias

import numpy as np
import numpy.typing as npt

_F64: TypeAlias = npt.NDArray[np.float64]

__version__: str

class InvalidInputError(ValueError): ...

# Limits of every size and count argument (crates/sempose-py/src/convert.rs), checked before
# anything is allocated; beyond them, or negative, a binding raises InvalidInputError naming the
# argument: image and map sides (height, width, stride, seed step) 1..32768 px; at most 2**28
# elements in one created array (anchor points x 2, height x width); num_threads 0..1024 (0: the
# global pool); short_edge 2..4096; blur_ksize / ksize 1..1023 (odd); passes 0..1000;
# small_box_area 0..2**28, k_area 1..2**28.

# --- py_geometry.rs: rotation and translation coding, the rotation rule ----------------------
DEFAULT_FOCAL_REF: float
ROTATION_TOL: float
EVAL_ROTATION_TOL: float
MAX_ROTATION_TOL: float

def rot6d_to_matrix(r6d: _F64) -> _F64: ...
def matrix_to_rot6d(R: _F64) -> _F64: ...
def quaternion_to_matrix(q: _F64) -> _F64: ...
def matrix_to_quaternion(R: _F64, tol: float = ...) -> _F64: ...
def geodesic_angle(R_a: _F64, R_b: _F64) -> _F64: ...
def encode_translation(t: _F64, anchors: _F64, strides: _F64, K: _F64, focal_ref: float = ...) -> _F64: ...
def decode_translation(
    codes: _F64, anchors: _F64, strides: _F64, K: _F64, focal_ref: float = ...
) -> _F64: ...
def anchor_points(height: int, width: int, stride: int) -> _F64: ...
def first_non_rotation(R: _F64, tol: float) -> tuple[int, str] | None: ...

# --- py_metrics.rs: pose errors, symmetries, recall and AUC ---------------------------------
from typing import final  # noqa: E402

_I64: TypeAlias = npt.NDArray[np.int64]

def add(pts: _F64, R_est: _F64, t_est: _F64, R_gt: _F64, t_gt: _F64) -> _F64: ...
def add_s(pts: _F64, R_est: _F64, t_est: _F64, R_gt: _F64, t_gt: _F64) -> _F64: ...
def mssd(
    pts: _F64, R_est: _F64, t_est: _F64, R_gt: _F64, t_gt: _F64, symmetries: _F64 | None = None
) -> _F64: ...
def mspd(
    pts: _F64,
    R_est: _F64,
    t_est: _F64,
    R_gt: _F64,
    t_gt: _F64,
    K: _F64,
    symmetries: _F64 | None = None,
) -> _F64: ...
def reprojection_error(pts: _F64, R_est: _F64, t_est: _F64, R_gt: _F64, t_gt: _F64, K: _F64) -> _F64: ...
def rotation_error(R_est: _F64, R_gt: _F64, rot_tol: float | None = None) -> _F64: ...
def translation_error(t_est: _F64, t_gt: _F64) -> _F64: ...
def symmetry_transforms(
    discrete: _F64, continuous_axes: _F64, continuous_offsets: _F64, max_sym_disc_step: float = 0.01
) -> _F64: ...
def recall(errors: _F64, thresholds: _F64) -> _F64: ...
def auc_vocap(errors: _F64, max_error: float = 100.0) -> float: ...
def auc_mean_recall(errors: _F64, thresholds: _F64) -> float: ...

@final
class ModelSet:
    def __new__(cls, points: list[_F64], symmetries: list[_F64 | None] | None = None) -> ModelSet: ...
    def __len__(self) -> int: ...
    @property
    def num_points(self) -> list[int]: ...
    @property
    def num_symmetries(self) -> list[int]: ...
    def add(
        self,
        model_index: _I64,
        R_est: _F64,
        t_est: _F64,
        R_gt: _F64,
        t_gt: _F64,
        rot_tol: float | None = None,
    ) -> _F64: ...
    def add_s(
        self,
        model_index: _I64,
        R_est: _F64,
        t_est: _F64,
        R_gt: _F64,
        t_gt: _F64,
        rot_tol: float | None = None,
    ) -> _F64: ...
    def mssd(
        self,
        model_index: _I64,
        R_est: _F64,
        t_est: _F64,
        R_gt: _F64,
        t_gt: _F64,
        rot_tol: float | None = None,
    ) -> _F64: ...
    def mspd(
        self,
        model_index: _I64,
        R_est: _F64,
        t_est: _F64,
        R_gt: _F64,
        t_gt: _F64,
        K: _F64,
        rot_tol: float | None = None,
    ) -> _F64: ...
    def reprojection_error(
        self,
        model_index: _I64,
        R_est: _F64,
        t_est: _F64,
        R_gt: _F64,
        t_gt: _F64,
        K: _F64,
        rot_tol: float | None = None,
    ) -> _F64: ...

# --- py_render.rs: CPU z-buffer renderer ----------------------------------------------------
from typing import final as _final  # noqa: E402

_Ids: TypeAlias = npt.NDArray[np.int64]

@_final
class MeshSet:
    def __new__(
        cls,
        vertices: list[_F64],
        faces: list[_Ids],
        colors: list[_F64],
        normals: list[_F64],
        uvs: list[_F64 | None] | None = None,
        textures: list[npt.NDArray[np.uint8] | None] | None = None,
        double_sided: list[bool] | None = None,
    ) -> MeshSet: ...
    def __len__(self) -> int: ...
    @property
    def num_faces(self) -> list[int]: ...
    @property
    def num_vertices(self) -> list[int]: ...
    def render(
        self,
        K: _F64,
        width: int,
        height: int,
        mesh_ids: _Ids,
        R: _F64,
        t: _F64,
        light_dir: _F64 | None = None,
        ambient: float = 0.3,
        cull_backfaces: bool = True,
        near: float = 1.0,
        light_color: _F64 | None = None,
        materials: _F64 | None = None,
        shade: bool = True,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32], npt.NDArray[np.uint8]]: ...
    def silhouettes(
        self,
        K: _F64,
        width: int,
        height: int,
        mesh_ids: _Ids,
        R: _F64,
        t: _F64,
        pad: int = 0,
        cull_backfaces: bool = True,
        near: float = 1.0,
    ) -> tuple[npt.NDArray[np.uint8], _Ids]: ...

# --- py_collision.rs: exact overlap tests of posed convex hulls (parry3d) ---------------------
@_final
class HullSet:
    def __new__(cls, points: list[_F64]) -> HullSet: ...
    def __len__(self) -> int: ...
    @property
    def num_vertices(self) -> list[int]: ...
    def intersecting_pairs(self, mesh_ids: _Ids, R: _F64, t: _F64, only: int | None = None) -> _Ids: ...

# --- py_visibility.rs: minimum-barrier visibility maps and label assignment -----------------
_U8: TypeAlias = npt.NDArray[np.uint8]
_F32: TypeAlias = npt.NDArray[np.float32]
_VI64: TypeAlias = npt.NDArray[np.int64]
_BoxMapT: TypeAlias = tuple[int, int, _F32]

VISIBILITY_DEFAULTS: dict[str, float]
LABEL_STRIDES: list[int]
LABEL_REGRESS_RANGES: list[tuple[float, float]]
LABEL_THRESHOLD: float
LABEL_CENTER_RADIUS: float

def visibility_maps(
    image: _U8,
    boxes: _F64,
    *,
    small_box_area: int = ...,
    margin: float = ...,
    short_edge: int = ...,
    blur_ksize: int = ...,
    blur_sigma: float = ...,
    seed_step: int = ...,
    passes: int = ...,
    alpha: float = ...,
    k_base: float = ...,
    k_area: int = ...,
    fill_seed: int = ...,
    num_threads: int = ...,
) -> list[_BoxMapT]: ...
def visibility_maps_batch(
    images: list[_U8],
    boxes: list[_F64],
    *,
    small_box_area: int = ...,
    margin: float = ...,
    short_edge: int = ...,
    blur_ksize: int = ...,
    blur_sigma: float = ...,
    seed_step: int = ...,
    passes: int = ...,
    alpha: float = ...,
    k_base: float = ...,
    k_area: int = ...,
    fill_seed: int = ...,
    num_threads: int = ...,
) -> list[list[_BoxMapT]]: ...
def assign_targets(
    height: int,
    width: int,
    boxes: _F64,
    labels: _VI64,
    R: _F64,
    t: _F64,
    K: _F64,
    strategy: str = ...,
    visibility: list[_BoxMapT] | None = ...,
    strides: list[int] = ...,
    regress_ranges: list[tuple[float, float]] = ...,
    threshold: float = ...,
    center_radius: float = ...,
    focal_ref: float = ...,
) -> dict[str, npt.NDArray[np.generic]]: ...
def assign_targets_batch(
    heights: list[int],
    widths: list[int],
    boxes: list[_F64],
    labels: list[_VI64],
    R: list[_F64],
    t: list[_F64],
    K: list[_F64],
    strategy: str = ...,
    visibility: list[list[_BoxMapT]] | None = ...,
    strides: list[int] = ...,
    regress_ranges: list[tuple[float, float]] = ...,
    threshold: float = ...,
    center_radius: float = ...,
    focal_ref: float = ...,
    num_threads: int = ...,
) -> list[dict[str, npt.NDArray[np.generic]]]: ...

# --- py_testing.rs: test and benchmark scaffolding (only in a `--features testing` build) ---
# At run time `_testing` is a submodule (`from sempose._geom import _testing`, or
# `import sempose._geom._testing`); a one-file stub cannot declare a submodule, so its
# functions are typed as the static methods of a stand-in class (stubtest checks neither).
@_final
class _TestingModule:
    @staticmethod
    def visibility_maps_baseline(
        image: _U8,
        boxes: _F64,
        *,
        small_box_area: int = ...,
        margin: float = ...,
        short_edge: int = ...,
        blur_ksize: int = ...,
        blur_sigma: float = ...,
        seed_step: int = ...,
        passes: int = ...,
        alpha: float = ...,
        k_base: float = ...,
        k_area: int = ...,
        fill_seed: int = ...,
        num_threads: int = ...,
    ) -> list[_BoxMapT]: ...
    @staticmethod
    def mbd_resize_u8(image: _U8, height: int, width: int) -> _U8: ...
    @staticmethod
    def mbd_resize_f32(map: _F32, height: int, width: int) -> _F32: ...
    @staticmethod
    def mbd_gaussian_blur(image: _U8, ksize: int = ..., sigma: float = ...) -> _U8: ...
    @staticmethod
    def mbd_gaussian_kernel(ksize: int = ..., sigma: float = ...) -> _F64: ...
    @staticmethod
    def mbd_border_seeds(height: int, width: int, step: int = ...) -> _VI64: ...
    @staticmethod
    def mbd_distance(image: _U8, seeds: _VI64, factor: float, passes: int = ...) -> _F64: ...

_testing: _TestingModule
