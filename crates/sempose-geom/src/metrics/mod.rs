//! Pose metrics with bop_toolkit semantics ("Metrics and protocols" in docs/design.md), batched
//! over pose pairs.
//!
//! - [`pose_errors`]: ADD, ADD-S, MSSD, MSPD, 2D reprojection, rotation and translation
//!   errors. Poses map model to camera coordinates, `x_cam = R x + t`; millimetres.
//! - [`model_set`]: [`ModelSet`], models built once (k-d tree in the model frame,
//!   symmetry set) and scored for many pose pairs in parallel.
//! - [`symmetry`]: symmetry transformations from `models_info.json` fields.
//! - [`recall`]: recall at thresholds and the two AUC variants (VOCap and mean recall).
//!
//! Buffers are flat and row-major: rotations `B×9`, translations `B×3`, points `P×3`,
//! symmetry transforms `S×16` (4×4, translation in mm in the last column).

pub mod model_set;
pub mod near;
mod nn_tree;
pub mod pose_errors;
pub mod recall;
pub mod symmetry;

pub use model_set::{Model, ModelSet};
pub use pose_errors::{
    rotation_error_batch, rotation_error_batch_within, translation_error_batch, PosePairs,
};
pub use recall::{auc_mean_recall, auc_vocap, recall};
pub use symmetry::{symmetry_transforms, Symmetry};

// The rotation rule and its tolerances live with the rotations (one place for every check).
pub use crate::rotation::{EVAL_ROTATION_TOL, ROTATION_TOL};
